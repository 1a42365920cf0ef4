"""The robot and its scene as viser primitives, read from the MuJoCo model (no Zenoh, no server).

Every visible geom (groups 0-2, as MuJoCo's viewer shows by default; group 3 holds the collision copies) maps
to one viser primitive, attached to a frame per body so that a pose update moves a body, not each geom:

| MuJoCo geom | size (MuJoCo)              | viser                                         |
|-------------|----------------------------|-----------------------------------------------|
| box         | half extents (x, y, z)     | `add_box(dimensions=2 * size)`                |
| sphere      | radius                     | `add_icosphere(radius)`                       |
| ellipsoid   | radii (x, y, z)            | `add_icosphere(radius=1, scale=radii)`        |
| cylinder    | radius, half height (z)    | `add_cylinder(radius, height=2 * half)` (z)   |
| capsule     | radius, half length (z)    | `add_mesh_simple` of a lathed capsule         |
| plane       | half x, half y (0: infinite) | `add_grid` with an opaque plane (the floor) |

Meshes, height fields and SDFs are not drawn (they are listed in `SceneModel.skipped`).
Colours: the geom's material rgba (or its own rgba), a textured material tinted by its texture's mean colour.
Poses: scene paths `/<root>/<body>` carry the body's world pose (MuJoCo `xpos`, `xquat`; wxyz like viser),
and each geom's pose in its body (`geom_pos`, `geom_quat`) is fixed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Literal

import mujoco
import numpy as np

from locoman.core.errors import InvalidParameter

VISIBLE_GROUPS = (0, 1, 2)  # MuJoCo's default visible geom groups; group 3 = collision geoms
BodyKind = Literal["static", "robot", "free"]
PrimKind = Literal["box", "sphere", "ellipsoid", "cylinder", "capsule", "plane"]
_KINDS: dict[int, PrimKind] = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
}
INFINITE_PLANE_M = 20.0  # [m] drawn size of a plane whose MuJoCo size is 0 (infinite)


@dataclass(frozen=True)
class GeomPrim:
    """One visible geom, in the frame of its body."""

    geom: int  # geom id
    name: str  # geom name, or "g<id>" when unnamed
    body: str  # body name
    kind: PrimKind
    size: tuple[float, float, float]  # MuJoCo geom_size [m] (meaning per kind: see the module table)
    pos: tuple[float, float, float]  # [m] in the body frame
    wxyz: tuple[float, float, float, float]  # in the body frame
    rgba: tuple[float, float, float, float]  # 0..1


@dataclass(frozen=True)
class Primitive:
    """A viser scene call: `scene.add_<method>(name, **kwargs)`."""

    method: Literal["box", "icosphere", "cylinder", "mesh_simple", "grid"]
    name: str  # scene path
    kwargs: dict[str, Any] = field(default_factory=dict)

    def add_to(self, scene) -> Any:
        """Create it on a viser `SceneApi` (server.scene); returns the handle."""
        return getattr(scene, f"add_{self.method}")(self.name, **self.kwargs)


def _node(name: str) -> str:
    """A scene-path-safe chunk (viser paths are '/'-separated)."""
    return re.sub(r"[^A-Za-z0-9_\-]", "_", name) or "_"


def body_kinds(m: mujoco.MjModel) -> list[BodyKind]:
    """Per body: "static" (no joint between it and the world), "robot" (in the tree of the first body
    with joints below the world; for CENTAURO the pelvis), or "free" (another moving tree: the box)."""
    moving = np.zeros(m.nbody, dtype=bool)
    for b in range(1, m.nbody):  # parents come before children in MuJoCo's body order
        moving[b] = m.body_jntnum[b] > 0 or moving[m.body_parentid[b]] or bool(m.body_mocapid[b] >= 0)
    roots = [m.body_rootid[b] for b in range(1, m.nbody) if moving[b]]
    robot_root = roots[0] if roots else -1
    return ["static" if not moving[b] else "robot" if m.body_rootid[b] == robot_root else "free"
            for b in range(m.nbody)]


def geom_rgba(m: mujoco.MjModel, g: int) -> tuple[float, float, float, float]:
    """Display colour of geom g: its material's rgba (tinted by the mean colour of the material's RGB
    texture, if any), else its own rgba."""
    mat = int(m.geom_matid[g])
    if mat < 0:
        return tuple(float(x) for x in m.geom_rgba[g])
    rgba = np.array(m.mat_rgba[mat], dtype=float)
    tex = int(m.mat_texid[mat, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
    if tex >= 0:
        n = int(m.tex_width[tex] * m.tex_height[tex] * m.tex_nchannel[tex])
        data = m.tex_data[m.tex_adr[tex]: m.tex_adr[tex] + n].reshape(-1, m.tex_nchannel[tex])
        rgba[:3] *= data[:, :3].mean(axis=0) / 255.0
    return tuple(float(x) for x in rgba)


def geom_prims(m: mujoco.MjModel, groups: tuple[int, ...] = VISIBLE_GROUPS) -> tuple[list[GeomPrim], list[str]]:
    """(drawable geoms of the given groups, names of the visible geoms of unsupported types)."""
    prims, skipped = [], []
    for g in range(m.ngeom):
        if int(m.geom_group[g]) not in groups:
            continue
        name = m.geom(g).name or f"g{g}"
        kind = _KINDS.get(int(m.geom_type[g]))
        if kind is None:
            skipped.append(name)
            continue
        prims.append(GeomPrim(
            geom=g, name=name, body=m.body(int(m.geom_bodyid[g])).name, kind=kind,
            size=tuple(float(x) for x in m.geom_size[g]), pos=tuple(float(x) for x in m.geom_pos[g]),
            wxyz=tuple(float(x) for x in m.geom_quat[g]), rgba=geom_rgba(m, g)))
    return prims, skipped


def rgb255(rgba) -> tuple[int, int, int]:
    return tuple(int(round(255 * min(max(float(c), 0.0), 1.0))) for c in rgba[:3])


def lathe(profile: np.ndarray, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about z of a profile of (r, z) points [m] running from the top (r = 0) down to
    the bottom (r = 0); points with r = 0 become single pole vertices. Faces wind counter-clockwise seen
    from outside (outward normals). Returns (vertices (V, 3) float32, faces (F, 3) uint32)."""
    profile = np.asarray(profile, dtype=float)  # (P, 2)
    if len(profile) and abs(profile[0, 0]) < 1e-12 and abs(profile[-1, 0]) < 1e-12:
        profile = profile.copy()
        profile[[0, -1], 0] = 0.0  # sin(pi) is 1e-16, not 0
    if profile.ndim != 2 or profile.shape[1] != 2 or len(profile) < 3:
        raise InvalidParameter(f"profile must be (P >= 3, 2) (r, z) points, got shape {profile.shape}")
    if profile[0, 0] != 0 or profile[-1, 0] != 0 or np.any(profile[1:-1, 0] <= 0):
        raise InvalidParameter("profile must start and end on the axis (r = 0) and stay off it in between")
    a = 2 * np.pi * np.arange(segments) / segments  # (S,)
    ca, sa = np.cos(a), np.sin(a)
    verts = [np.array([[0.0, 0.0, profile[0, 1]]])]
    for r, z in profile[1:-1]:
        verts.append(np.stack([r * ca, r * sa, np.full(segments, z)], axis=1))  # (S, 3)
    verts.append(np.array([[0.0, 0.0, profile[-1, 1]]]))
    V = np.concatenate(verts).astype(np.float32)
    n_rings = len(profile) - 2
    top, bottom = 0, len(V) - 1
    ring = lambda i: 1 + i * segments + (np.arange(segments) % segments)  # noqa: E731 - vertex ids of ring i
    nxt = lambda ids: np.roll(ids, -1)  # noqa: E731 - the next vertex around a ring
    F = []
    r0 = ring(0)
    F.append(np.stack([np.full(segments, top), r0, nxt(r0)], axis=1))
    for i in range(n_rings - 1):
        u, w = ring(i), ring(i + 1)
        F.append(np.stack([u, w, nxt(w)], axis=1))
        F.append(np.stack([u, nxt(w), nxt(u)], axis=1))
    rl = ring(n_rings - 1)
    F.append(np.stack([np.full(segments, bottom), nxt(rl), rl], axis=1))
    return V, np.concatenate(F).astype(np.uint32)


def capsule_mesh(radius: float, half_length: float, segments: int = 24,
                 rings: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along z (MuJoCo's convention): a cylinder of `radius` [m] and half length `half_length` [m]
    between two hemispherical caps. `rings` latitude rings per cap."""
    if radius <= 0 or half_length < 0:
        raise InvalidParameter(f"capsule needs radius > 0 and half_length >= 0, got {radius}, {half_length}")
    phi = np.linspace(0.0, np.pi / 2, rings + 1)  # from the pole to the equator
    top = np.stack([radius * np.sin(phi), half_length + radius * np.cos(phi)], axis=1)  # (rings+1, 2)
    bottom = top[::-1] * np.array([1.0, -1.0])
    return lathe(np.concatenate([top, bottom]), segments)


def sphere_mesh(radius: float, segments: int = 16, rings: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere of `radius` [m] (`rings` latitude bands)."""
    if radius <= 0:
        raise InvalidParameter(f"sphere needs radius > 0, got {radius}")
    phi = np.linspace(0.0, np.pi, rings + 1)
    return lathe(np.stack([radius * np.sin(phi), radius * np.cos(phi)], axis=1), segments)


def to_primitive(p: GeomPrim, parent: str) -> Primitive:
    """The viser call that draws geom `p` under the scene node `parent` (its body's frame)."""
    rgb = rgb255(p.rgba)
    alpha = float(p.rgba[3])
    common: dict[str, Any] = {"position": p.pos, "wxyz": p.wxyz}
    name = f"{parent}/{_node(p.name)}"
    sx, sy, sz = p.size
    if p.kind == "plane":
        w = 2 * sx if sx > 0 else INFINITE_PLANE_M
        h = 2 * sy if sy > 0 else INFINITE_PLANE_M
        cell = tuple(min(255, c + 60) for c in rgb)
        return Primitive("grid", name, dict(common, width=w, height=h, plane="xy", plane_color=rgb,
                                            plane_opacity=alpha, cell_color=cell, section_color=cell,
                                            cell_size=0.5, section_size=1.0, shadow_opacity=0.2))
    common.update(color=rgb, opacity=None if alpha >= 1.0 else alpha, cast_shadow=False, receive_shadow=False)
    if p.kind == "box":
        return Primitive("box", name, dict(common, dimensions=(2 * sx, 2 * sy, 2 * sz)))
    if p.kind == "sphere":
        return Primitive("icosphere", name, dict(common, radius=sx, subdivisions=2))
    if p.kind == "ellipsoid":
        return Primitive("icosphere", name, dict(common, radius=1.0, scale=(sx, sy, sz), subdivisions=3))
    if p.kind == "cylinder":
        return Primitive("cylinder", name, dict(common, radius=sx, height=2 * sy, radial_segments=24))
    if p.kind == "capsule":
        V, F = capsule_mesh(sx, sy)
        return Primitive("mesh_simple", name, dict(common, vertices=V, faces=F))
    raise InvalidParameter(f"unknown primitive kind {p.kind!r}; kinds: {', '.join(_KINDS.values())}")


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions, row-wise: (N, 4) x (N, 4) -> (N, 4)."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=1)


class SceneModel:
    """Which bodies to draw, with what, and where they are.

    The scene nodes follow MuJoCo's body tree (`/scene/pelvis/torso_2/arm1_1/...`), each body's frame posed in
    its parent's: a pose update is needed only where a joint moved (the whole robot driving = the pelvis alone).

    `bodies`: the drawn bodies and their ancestors (ids, parents first), `parent[b]` (0: the world),
    `node[b]` their scene path, `kind[b]` static / robot / free, `moving` the non-static ones, `primitives`
    every viser call (body frames are created by the caller as `node[b]`, in `bodies` order)."""

    def __init__(self, m: mujoco.MjModel, root: str = "/scene", groups: tuple[int, ...] = VISIBLE_GROUPS) -> None:
        self.m = m
        self.root = root
        prims, self.skipped = geom_prims(m, groups)
        kinds = body_kinds(m)
        drawn = {int(m.geom_bodyid[p.geom]) for p in prims}
        need = {0} & drawn
        for b in drawn:
            while b > 0 and b not in need:
                need.add(b)
                b = int(m.body_parentid[b])
        ids = sorted(need)  # MuJoCo numbers parents before children
        self.bodies: list[int] = ids
        self.parent: dict[int, int] = {b: int(m.body_parentid[b]) for b in ids}
        self.kind: dict[int, BodyKind] = {b: kinds[b] for b in ids}
        self.node: dict[int, str] = {}
        for b in ids:
            up = self.node[self.parent[b]] if b > 0 and self.parent[b] > 0 else root
            self.node[b] = f"{up}/{_node(m.body(b).name or f'b{b}')}"
        self.prims = prims
        self.primitives: list[Primitive] = [
            to_primitive(p, self.node[int(m.geom_bodyid[p.geom])]) for p in prims]
        self.moving: list[int] = [b for b in ids if self.kind[b] != "static"]

    def body_poses(self, d: mujoco.MjData, bodies: list[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World (positions (B, 3) [m], wxyz (B, 4)) of `bodies` (default: all of `self.bodies`) after FK."""
        ids = self.bodies if bodies is None else bodies
        return d.xpos[ids].copy(), d.xquat[ids].copy()

    def local_poses(self, d: mujoco.MjData, bodies: list[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(positions (B, 3) [m], wxyz (B, 4)) of `bodies` in their parent body's frame (the world's for the
        world's children): p = R_parent^T (x - x_parent), q = conj(q_parent) q."""
        ids = np.asarray(self.bodies if bodies is None else bodies, dtype=int)
        par = np.array([self.parent[b] if b > 0 else 0 for b in ids], dtype=int)
        R = d.xmat[par].reshape(-1, 3, 3)  # (B, 3, 3); the world's is the identity
        pos = np.einsum("bji,bj->bi", R, d.xpos[ids] - d.xpos[par])  # (B, 3)
        qp = d.xquat[par] * np.array([1.0, -1.0, -1.0, -1.0])
        return pos, quat_mul(qp, d.xquat[ids])
