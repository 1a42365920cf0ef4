"""The robot, its scene and the panel's overlays as Foxglove messages (the SDK's well-known schemas), from the
MuJoCo model and locoman's messages. No Zenoh, no server, no file: shared by `locoman export --foxglove` and
the live `foxglove` service.

Three topics (outside `locoman/<robot>/`, so they never mix with the graph's streams):

- `foxglove/transforms` (`foxglove.FrameTransforms`): every drawn body of the model (robot links, box, wall,
  buttons, table) posed in its parent body's frame: MuJoCo's body tree, one tree rooted at `world`.
- `foxglove/geometry` (`foxglove.SceneUpdate`): one entity per body (`body/<name>`, frame-locked to that
  body's frame) holding its visible MJCF geoms: box -> cube, sphere and ellipsoid -> sphere, cylinder ->
  cylinder, capsule -> cylinder plus two end spheres, plane -> a 1 mm thick cube; a pressed button in the
  panel's green. Sent on the first frame, when a button changes, and every GEOMETRY_PERIOD_NS.
- `foxglove/overlays` (`foxglove.SceneUpdate`), in `world`: per arm (`<arm>/...`) the manipulability
  ellipsoid (Eq. 1), the VTR arrows (Eq. 4) along torso_2's x, y, z in red, green, blue, spheres at
  d - Delta, d, d + Delta per axis coloured by the axis's region of Eq. 5, the operator's command arrow
  (Eq. 9 f); `base/velocity`, the commanded base velocity on the floor.

The overlay geometry is the panel's (`locoman.panel.overlays`: the same pure functions and the same
`panel` scales of the graph config), so Foxglove and the panel draw the same thing. Colours and sizes of
what the panel leaves to viser (arrow shafts, marker sizes) are set here.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from foxglove import messages as fm

from locoman.core.frames import quat_to_rotation
from locoman.core.world import WorldKinematics
from locoman.panel import overlays as ov
from locoman.panel.scene import GeomPrim, SceneModel
from locoman.schemas.config import PanelConfig
from locoman.schemas.messages import ArmStateView, BaseCommand, JointState, OperatorForce, SceneState

TRANSFORMS = "foxglove/transforms"
GEOMETRY = "foxglove/geometry"
OVERLAYS = "foxglove/overlays"
SCHEMA_OF = {TRANSFORMS: fm.FrameTransforms, GEOMETRY: fm.SceneUpdate, OVERLAYS: fm.SceneUpdate}
WORLD = "world"  # MuJoCo's body 0
GEOMETRY_PERIOD_NS = 1_000_000_000  # the geometry is re-sent this often [ns] (a viewer that seeks or joins late)
PLANE_THICKNESS_M = 1e-3
PRESSED_RGBA = (40 / 255, 220 / 255, 60 / 255, 1.0)  # the panel's pressed-button green
ELLIPSOID_ALPHA = 0.35  # as the panel
VTR_ARROW = (0.016, 0.036, 0.035)  # shaft diameter, head diameter, head length [m] (the panel's radii x 2)
FORCE_ARROW = (0.024, 0.056, 0.05)
BASE_ARROW = (0.03, 0.08, 0.07)
MARKER_DIAMETERS = (0.020, 0.032, 0.020)  # [m] spheres at d - Delta, d, d + Delta (the panel's radii x 2)


def timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=int(ns) // 1_000_000_000, nsec=int(ns) % 1_000_000_000)


def vec3(p) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def quat(wxyz) -> fm.Quaternion:
    """A Foxglove quaternion (x, y, z, w fields) from a MuJoCo (w, x, y, z) one."""
    w, x, y, z = (float(c) for c in wxyz)
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def pose(pos, wxyz) -> fm.Pose:
    """A Foxglove pose from a position [m] and a MuJoCo (w, x, y, z) quaternion."""
    return fm.Pose(position=vec3(pos), orientation=quat(wxyz))


def color(rgba) -> fm.Color:
    """From 0..1 floats (r, g, b[, a]) or 0..255 ints (r, g, b)."""
    c = [float(x) for x in rgba]
    if any(x > 1.0 for x in c[:3]):
        c = [x / 255.0 for x in c[:3]] + c[3:]
    return fm.Color(r=c[0], g=c[1], b=c[2], a=c[3] if len(c) > 3 else 1.0)


def x_to(u) -> np.ndarray:
    """wxyz of a rotation that takes +x to the unit vector u (a Foxglove arrow points along its +x)."""
    u = np.asarray(u, dtype=float)
    a = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    v = np.cross(a, u)
    v /= np.linalg.norm(v)
    return ov.rotation_to_wxyz(np.stack([u, v, np.cross(u, v)], axis=1))


def arrow(start, end, rgb, dims: tuple[float, float, float]) -> fm.ArrowPrimitive | None:
    """An arrow from `start` to `end` [m] (world); its head no longer than the arrow. None if ~0 long."""
    s, e = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    n = float(np.linalg.norm(e - s))
    if n < 1e-9:
        return None
    shaft_d, head_d, head_len = dims
    head = min(head_len, n)
    return fm.ArrowPrimitive(pose=pose(s, x_to((e - s) / n)), shaft_length=n - head, shaft_diameter=shaft_d,
                             head_length=head, head_diameter=head_d, color=color(rgb))


def geom_shapes(p: GeomPrim, rgba) -> dict[str, list]:
    """The Foxglove primitives of one MJCF geom, in its body's frame: {"cubes": [...], "spheres": [...],
    "cylinders": [...]}. Capsules are a cylinder between two spheres (MuJoCo: radius, half length along z)."""
    sx, sy, sz = p.size
    c = color(rgba)
    out: dict[str, list] = {"cubes": [], "spheres": [], "cylinders": []}
    at = pose(p.pos, p.wxyz)
    V = fm.Vector3
    if p.kind == "box":
        out["cubes"].append(fm.CubePrimitive(pose=at, size=V(x=2 * sx, y=2 * sy, z=2 * sz), color=c))
    elif p.kind == "plane":
        from locoman.panel.scene import INFINITE_PLANE_M
        w, h = (2 * sx if sx > 0 else INFINITE_PLANE_M), (2 * sy if sy > 0 else INFINITE_PLANE_M)
        out["cubes"].append(fm.CubePrimitive(pose=at, size=V(x=w, y=h, z=PLANE_THICKNESS_M), color=c))
    elif p.kind == "sphere":
        out["spheres"].append(fm.SpherePrimitive(pose=at, size=V(x=2 * sx, y=2 * sx, z=2 * sx), color=c))
    elif p.kind == "ellipsoid":
        out["spheres"].append(fm.SpherePrimitive(pose=at, size=V(x=2 * sx, y=2 * sy, z=2 * sz), color=c))
    elif p.kind == "cylinder":
        out["cylinders"].append(fm.CylinderPrimitive(pose=at, size=V(x=2 * sx, y=2 * sx, z=2 * sy),
                                                     bottom_scale=1.0, top_scale=1.0, color=c))
    elif p.kind == "capsule":
        out["cylinders"].append(fm.CylinderPrimitive(pose=at, size=V(x=2 * sx, y=2 * sx, z=2 * sy),
                                                     bottom_scale=1.0, top_scale=1.0, color=c))
        axis = quat_to_rotation(p.wxyz)[:, 2]
        for s in (-1.0, 1.0):
            end = np.asarray(p.pos) + s * sy * axis
            out["spheres"].append(fm.SpherePrimitive(pose=pose(end, p.wxyz), size=V(x=2 * sx, y=2 * sx, z=2 * sx),
                                                     color=c))
    return out


@dataclass
class Inputs:
    """What one frame shows: the newest message of each stream (None: none yet)."""

    joints: JointState
    scene: SceneState | None = None
    vtr: dict[str, ArmStateView | None] | None = None  # per arm
    force: dict[str, OperatorForce | None] | None = None  # per arm
    base: BaseCommand | None = None


class FoxScene:
    """The model's bodies and geoms, and the messages of one frame (`frame`).

    `wk`: world kinematics of the model the session ran (the sim's scene file: wheels or ideal base);
    `cfg`: the panel's scales (`graph.panel`)."""

    def __init__(self, wk: WorldKinematics, cfg: PanelConfig, arms: tuple[str, ...]) -> None:
        self.wk, self.cfg, self.arms = wk, cfg, arms
        self.model = sm = SceneModel(wk.m)
        self.frames = [b for b in sm.bodies if b > 0]  # body ids with a frame (parents first)
        self.name = {b: wk.m.body(b).name or f"b{b}" for b in range(wk.m.nbody)}
        self.name[0] = WORLD
        self.buttons = sorted(p.name for p in sm.prims if p.name.startswith("button_"))  # the sim's order
        self._box = next((b for b in self.frames if sm.kind[b] == "free" and self.name[b] == "box"
                          and sm.parent[b] == 0), None)
        self._pressed: list[bool] | None = None
        self._geometry_ns: int | None = None

    # ---- transforms ---------------------------------------------------------------------------------
    def transforms(self, ns: int, scene: SceneState | None) -> fm.FrameTransforms:
        """Every frame in its parent's, from the state last given to `wk`; the box from `scene`."""
        pos, wxyz = self.model.local_poses(self.wk.d, self.frames)
        t = timestamp(ns)
        out = []
        for k, b in enumerate(self.frames):
            p, q = pos[k], wxyz[k]
            if b == self._box and scene is not None:
                p, q = scene.box_pos, scene.box_quat
            out.append(fm.FrameTransform(timestamp=t, parent_frame_id=self.name[self.model.parent[b]],
                                         child_frame_id=self.name[b], translation=vec3(p), rotation=quat(q)))
        return fm.FrameTransforms(transforms=out)

    # ---- geometry -----------------------------------------------------------------------------------
    def geometry(self, ns: int, pressed: list[bool]) -> fm.SceneUpdate:
        """One frame-locked entity per body with its geoms; buttons in `pressed` (sim order) are green."""
        t = timestamp(ns)
        lit = {n for n, on in zip(self.buttons, pressed, strict=False) if on}
        by_body: dict[str, dict[str, list]] = {}
        for p in self.model.prims:
            rgba = PRESSED_RGBA if p.name in lit else p.rgba
            shapes = geom_shapes(p, rgba)
            acc = by_body.setdefault(p.body, {"cubes": [], "spheres": [], "cylinders": []})
            for k, v in shapes.items():
                acc[k] += v
        ents = [fm.SceneEntity(timestamp=t, frame_id=body, id=f"body/{body}",
                               frame_locked=True, **shapes) for body, shapes in by_body.items()]
        return fm.SceneUpdate(entities=ents)

    def geometry_due(self, ns: int, pressed: list[bool]) -> bool:
        """Is the geometry to be (re-)sent at `ns`: the first frame, a button changed, or its period passed?"""
        due = (self._geometry_ns is None or pressed != self._pressed or ns - self._geometry_ns >= GEOMETRY_PERIOD_NS
               or ns < self._geometry_ns)
        if due:
            self._geometry_ns, self._pressed = ns, list(pressed)
        return due

    # ---- overlays -----------------------------------------------------------------------------------
    def arm_entities(self, arm: str, t: fm.Timestamp, vtr: ArmStateView | None,
                     force: OperatorForce | None) -> list[fm.SceneEntity]:
        """`<arm>/ellipsoid`, `<arm>/vtr`, `<arm>/thresholds`, `<arm>/operator` (empty when there is nothing to
        show: no VTR yet, no tracked command)."""
        cfg, wk = self.cfg, self.wk
        p, R = wk.ee_pos(arm), wk.R_world_torso()
        ell, arrows, marks, cmd = [], [], [], []
        if vtr is not None:
            scale, wxyz = ov.ellipsoid_pose(vtr.radii, vtr.axes, R, cfg.vtr_scale)
            ell.append(fm.SpherePrimitive(pose=pose(p, wxyz), size=fm.Vector3(x=2 * scale[0], y=2 * scale[1],
                                                                               z=2 * scale[2]),
                                          color=color((*[c / 255 for c in ov.ELLIPSOID_RGB], ELLIPSOID_ALPHA))))
            for i, (s, e) in enumerate(ov.vtr_arrows(p, R, vtr.beta_used, cfg.vtr_scale)):
                a = arrow(s, e, ov.AXIS_RGB[i], VTR_ARROW)
                if a is not None:
                    arrows.append(a)
            pts = ov.threshold_markers(p, R, vtr.d, vtr.delta, cfg.vtr_scale)
            cols = ov.marker_colors(ov.axis_states(vtr.beta_used, vtr.d, vtr.delta))
            for k in range(9):
                dia = MARKER_DIAMETERS[k % 3]
                marks.append(fm.SpherePrimitive(pose=pose(pts[k], (1.0, 0.0, 0.0, 0.0)),
                                                size=fm.Vector3(x=dia, y=dia, z=dia), color=color(cols[k])))
        if force is not None and force.tracking:
            f = ov.force_arrow(p, R, force.f, cfg.force_scale, cfg.arrow_max_m)
            a = None if f is None else arrow(f[0, 0], f[0, 1], ov.FORCE_RGB, FORCE_ARROW)
            if a is not None:
                cmd.append(a)

        def ent(name: str, **prims) -> fm.SceneEntity:
            return fm.SceneEntity(timestamp=t, frame_id=WORLD, id=f"{arm}/{name}", **prims)

        return [ent("ellipsoid", spheres=ell), ent("vtr", arrows=arrows), ent("thresholds", spheres=marks),
                ent("operator", arrows=cmd)]

    def overlays(self, ns: int, inp: Inputs) -> fm.SceneUpdate:
        t = timestamp(ns)
        ents = []
        for a in self.arms:
            ents += self.arm_entities(a, t, (inp.vtr or {}).get(a), (inp.force or {}).get(a))
        js, b = inp.joints, inp.base
        base = []
        if b is not None and not b.estop:
            pts = ov.base_arrow(js.pelvis_pos, js.pelvis_quat, b.v, self.cfg.base_vel_scale)
            a = None if pts is None else arrow(pts[0, 0], pts[0, 1], ov.BASE_RGB, BASE_ARROW)
            if a is not None:
                base.append(a)
        ents.append(fm.SceneEntity(timestamp=t, frame_id=WORLD, id="base/velocity", arrows=base))
        return fm.SceneUpdate(entities=ents)

    # ---- one frame ----------------------------------------------------------------------------------
    def frame(self, ns: int, inp: Inputs) -> list[tuple[str, object]]:
        """The messages (topic, message) of one displayed frame at time `ns` [ns] (their timestamps): the
        transforms, the overlays, and the geometry when it is due."""
        js = inp.joints
        self.wk.set_state(js.names, js.q, js.pelvis_pos, js.pelvis_quat)
        out: list[tuple[str, object]] = [(TRANSFORMS, self.transforms(ns, inp.scene))]
        pressed = [bool(x) for x in inp.scene.buttons] if inp.scene is not None else []
        pressed = (pressed + [False] * len(self.buttons))[: len(self.buttons)]
        if self.geometry_due(ns, pressed):
            out.append((GEOMETRY, self.geometry(ns, pressed)))
        out.append((OVERLAYS, self.overlays(ns, inp)))
        return out


def world_kinematics(sim_scene: str, sim_base: str) -> WorldKinematics:
    """World kinematics on the scene file a graph's sim ran (`sim.scene`, else the one of `sim.base`)."""
    from locoman.robot_models import scene_xml
    return WorldKinematics(mujoco.MjModel.from_xml_path(sim_scene or str(scene_xml(sim_base))))
