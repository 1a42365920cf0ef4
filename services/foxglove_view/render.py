"""One frame of a Foxglove export drawn with matplotlib, read back from the file with the official protobuf
schemas (`foxglove-schemas-protobuf`), not from the code that wrote it: a check of the exported geometry
without a Foxglove app (`locoman export ... --render PNG`).

The frame: the `foxglove/transforms` message nearest `at_s` seconds after the first (default: the middle
one), the newest `foxglove/geometry` at or before it and the `foxglove/overlays` of the same log time.
Every frame-locked entity is placed by composing the transforms from `world` down to its frame. Drawn:
cubes, spheres (ellipsoids) and cylinders as shaded meshes in their colours and alpha, arrows as lines
with a dot at the tip, in two oblique views: the whole scene, and a close-up around the arrows (the
hands). The floor (a cube larger than FLOOR_M) is left out, so the axes fit the robot and its scene.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from locoman.core.frames import quat_to_rotation

from .entities import GEOMETRY, OVERLAYS, TRANSFORMS, WORLD

FLOOR_M = 5.0  # [m] a cube wider than this is the floor plane
CLOSE_UP_M = 0.45  # [m] half width of the close-up around the arrows' origins (the hands, the pelvis)


def official_class(schema_name: str):
    """The protobuf class of a Foxglove schema name (`foxglove.SceneUpdate`) in foxglove-schemas-protobuf."""
    short = schema_name.removeprefix("foxglove.")
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


def read_topics(path: Path) -> dict[str, list[tuple[int, object]]]:
    """{topic: [(log time, decoded message)]} of the three exported topics, in log time order."""
    out: dict[str, list] = {TRANSFORMS: [], GEOMETRY: [], OVERLAYS: []}
    with open(path, "rb") as f:
        for sch, ch, m in make_reader(f).iter_messages(topics=list(out), log_time_order=True):
            msg = official_class(sch.name)()
            msg.ParseFromString(m.data)
            out[ch.topic].append((m.log_time, msg))
    return out


def world_poses(tf) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """frame -> (position (3,), rotation (3, 3)) in world, from one FrameTransforms message."""
    par = {t.child_frame_id: t for t in tf.transforms}
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {WORLD: (np.zeros(3), np.eye(3))}

    def get(f: str):
        if f not in out:
            t = par[f]
            p, R = get(t.parent_frame_id)
            q = t.rotation
            out[f] = (p + R @ np.array([t.translation.x, t.translation.y, t.translation.z]),
                      R @ quat_to_rotation((q.w, q.x, q.y, q.z)))
        return out[f]

    for f in par:
        get(f)
    return out


def _pose(p) -> tuple[np.ndarray, np.ndarray]:
    q = p.orientation
    return np.array([p.position.x, p.position.y, p.position.z]), quat_to_rotation((q.w, q.x, q.y, q.z))


def _unit_mesh(kind: str, n: int = 12) -> list[np.ndarray]:
    """Faces (each (k, 3)) of a unit cube / sphere (diameter 1) / cylinder (diameter 1, height 1), centred."""
    if kind == "cube":
        c = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
        idx = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
        return [c[list(f)] for f in idx]
    a = np.linspace(0, 2 * np.pi, n + 1)
    ring = 0.5 * np.stack([np.cos(a), np.sin(a)], axis=1)  # (n + 1, 2)
    if kind == "cylinder":
        return [np.array([[*ring[i], -0.5], [*ring[i + 1], -0.5], [*ring[i + 1], 0.5], [*ring[i], 0.5]])
                for i in range(n)]
    e = np.linspace(-np.pi / 2, np.pi / 2, n // 2 + 1)

    def pt(i: int, j: int) -> np.ndarray:
        return 0.5 * np.array([np.cos(e[j]) * np.cos(a[i]), np.cos(e[j]) * np.sin(a[i]), np.sin(e[j])])

    return [np.array([pt(i, j), pt(i + 1, j), pt(i + 1, j + 1), pt(i, j + 1)])
            for i in range(n) for j in range(len(e) - 1)]


def primitives(geometry, overlays, poses) -> tuple[list, list, int]:
    """(meshes [(faces, rgba, from the overlays)], arrows [(start, end, rgba)], entities drawn) in world."""
    meshes, arrows, n = [], [], 0
    for upd, overlay in ((geometry, False), (overlays, True)):
        if upd is None:
            continue
        for e in upd.entities:
            if e.frame_id not in poses:
                continue
            n += 1
            P, R = poses[e.frame_id]
            for kind, prims in (("cube", e.cubes), ("sphere", e.spheres), ("cylinder", e.cylinders)):
                for pr in prims:
                    s = np.array([pr.size.x, pr.size.y, pr.size.z])
                    if kind == "cube" and max(s[0], s[1]) > FLOOR_M:
                        continue
                    p, r = _pose(pr.pose)
                    Rw, pw = R @ r, P + R @ p
                    rgba = (pr.color.r, pr.color.g, pr.color.b, pr.color.a)
                    meshes.append(([pw + (Rw @ (f * s).T).T for f in _unit_mesh(kind)], rgba, overlay))
            for a in e.arrows:
                p, r = _pose(a.pose)
                start = P + R @ p
                end = start + (R @ r)[:, 0] * (a.shaft_length + a.head_length)
                arrows.append((start, end, (a.color.r, a.color.g, a.color.b, a.color.a)))
    return meshes, arrows, n


def render(path: Path, png: Path, at_s: float | None = None) -> float:
    """Draw one frame of an export into `png`; returns its time [s] after the first frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    topics = read_topics(Path(path))
    tfs = topics[TRANSFORMS]
    if not tfs:
        raise ValueError(f"{path}: no {TRANSFORMS} messages (not a locoman Foxglove export?)")
    t0 = tfs[0][0]
    logs = np.array([t for t, _ in tfs])
    k = len(tfs) // 2 if at_s is None else int(np.argmin(np.abs(logs - (t0 + at_s * 1e9))))
    log, tf = tfs[k]
    geo = [m for t, m in topics[GEOMETRY] if t <= log]
    ovl = [m for t, m in topics[OVERLAYS] if t == log]
    poses = world_poses(tf)
    meshes, arrows, n = primitives(geo[-1] if geo else None, ovl[0] if ovl else None, poses)
    pts = np.concatenate([np.concatenate(f) for f, _, _ in meshes]) if meshes else np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2 + 0.05
    hands = np.array([a[0] for a in arrows]) if arrows else pts
    near = (hands.min(axis=0) + hands.max(axis=0)) / 2
    views = ((22, -60, c, half, None, "the scene"), (25, -140, near, CLOSE_UP_M, 0.3, "close-up at the hands"))
    fig = plt.figure(figsize=(14, 7))
    for i, (elev, azim, ctr, h, alpha, title) in enumerate(views):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        shown = 0
        for faces, rgba, overlay in meshes:
            mid = np.concatenate(faces).mean(axis=0)
            if alpha is not None and np.max(np.abs(mid - ctr)) > h:  # a close-up draws what is inside it
                continue
            a = rgba[3] if overlay or alpha is None else min(rgba[3], alpha)
            ax.add_collection3d(Poly3DCollection(faces, facecolor=rgba[:3], alpha=max(a, 0.15),
                                                 edgecolor=(0, 0, 0, 0.08), linewidths=0.2))
            shown += 1
        for s, e, rgba in arrows:
            ax.plot(*np.stack([s, e]).T, color=rgba[:3], linewidth=2.5, zorder=10)
            ax.scatter(*e, color=rgba[:3], s=18, depthshade=False, zorder=10)
        ax.set(xlim=(ctr[0] - h, ctr[0] + h), ylim=(ctr[1] - h, ctr[1] + h), zlim=(ctr[2] - h, ctr[2] + h),
               xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", box_aspect=(1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(f"{title}: {shown} shapes, {len(arrows)} arrows")
    fig.suptitle(f"{Path(path).name}: frame {k + 1} of {len(tfs)}, {(log - t0) / 1e9:.3f} s "
                 f"({len(tf.transforms)} transforms, {n} entities)")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return (log - t0) / 1e9
