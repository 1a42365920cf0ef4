"""The 3D view on a viser server (no Zenoh): the robot and scene from the MuJoCo model, the per-arm VTR
overlays and the base velocity arrow. Called from the panel's render thread inside `server.atomic()`; every
update sends only what changed (a still robot costs no traffic)."""

from __future__ import annotations

import numpy as np
import viser
from viser import _messages

from locoman.core.world import WorldKinematics
from locoman.schemas.config import PanelConfig
from locoman.schemas.messages import ArmStateView, OperatorForce, SceneState

from . import overlays as ov
from .scene import SceneModel, sphere_mesh

POS_TOL = 2e-4  # [m] (and quaternion units) a pose change below this is not re-sent
PRESSED_RGB = (40, 220, 60)
_SPHERE = sphere_mesh(1.0, segments=12, rings=6)  # unit sphere for the threshold markers
_POSE_MESSAGES = hasattr(_messages, "SetPositionMessage") and hasattr(_messages, "SetOrientationMessage")


def set_pose(handle, position: np.ndarray, wxyz: np.ndarray) -> None:
    """Pose a viser scene node (position (3,) [m], wxyz (4,) in its parent) with one message each, like its
    `position` and `wxyz` setters but without their `np.allclose` against the last value (~20 us each, most of
    the panel's render time): the callers send only what moved by more than POS_TOL. Through viser's own
    queue, so ordering, coalescing and the node's state (`handle.position`) stay as with the setters; falls
    back to the setters on a viser without that path."""
    impl = getattr(handle, "_impl", None)
    queue = getattr(getattr(impl, "api", None), "_queue_scene_message", None)
    if queue is None or not _POSE_MESSAGES:
        handle.position, handle.wxyz = position, wxyz
        return
    p, q = tuple(float(x) for x in position), tuple(float(x) for x in wxyz)
    impl.position[:] = p
    impl.wxyz[:] = q
    queue(_messages.SetPositionMessage(impl.name, p))
    queue(_messages.SetOrientationMessage(impl.name, q))


class RobotView:
    """Body frames in MuJoCo's tree (`/scene/pelvis/torso_2/...`) with their geoms; the robot follows
    `WorldKinematics`, the box `state/scene`; pressed buttons turn green."""

    def __init__(self, server: viser.ViserServer, wk: WorldKinematics) -> None:
        self.wk = wk
        self.model = sm = SceneModel(wk.m)
        pos, quat = sm.local_poses(wk.d)
        self.frames = {b: server.scene.add_frame(sm.node[b], show_axes=False, position=pos[k], wxyz=quat[k])
                       for k, b in enumerate(sm.bodies)}
        self.geoms = {p.name: prim.add_to(server.scene) for p, prim in zip(sm.prims, sm.primitives, strict=True)}
        # Buttons in the sim's order (`state/scene` buttons: sorted button geom names).
        self.buttons = sorted(n for n in self.geoms if n.startswith("button_"))
        self._button_rgb = {n: tuple(self.geoms[n].color) for n in self.buttons}
        self._pressed: list[bool] = [False] * len(self.buttons)
        self._robot = [b for b in sm.moving if sm.kind[b] == "robot"]
        self._box = next((b for b in sm.moving if sm.kind[b] == "free" and wk.m.body(b).name == "box"), None)
        idx = {b: k for k, b in enumerate(sm.bodies)}
        rows = [idx[b] for b in self._robot]
        self._sent = np.concatenate([pos[rows], quat[rows]], axis=1)  # (R, 7) robot local poses in the browser
        self._box_sent = np.concatenate([pos[idx[self._box]], quat[idx[self._box]]]) if self._box else None
        self.sent = 0  # pose updates sent (for diag)

    def _send(self, b: int, pose: np.ndarray) -> None:
        set_pose(self.frames[b], pose[:3], pose[3:])
        self.sent += 1

    def update(self, scene: SceneState | None) -> None:
        """Move the robot to the state last given to `wk` (`set_state`), and the box to `scene`. Body frames
        are posed in their parent's frame, so only bodies whose joint moved are sent."""
        pos, quat = self.model.local_poses(self.wk.d, self._robot)
        pose = np.concatenate([pos, quat], axis=1)  # (R, 7)
        moved = np.flatnonzero(np.max(np.abs(pose - self._sent), axis=1) > POS_TOL)
        for k in moved:
            self._send(self._robot[k], pose[k])
        self._sent[moved] = pose[moved]
        if scene is None:
            return
        if self._box is not None:  # a child of the world: its local pose is its world pose
            box = np.concatenate([scene.box_pos, scene.box_quat])
            if np.max(np.abs(box - self._box_sent)) > POS_TOL:
                self._send(self._box, box)
                self._box_sent = box
        pressed = [bool(x) for x in scene.buttons[: len(self.buttons)]]
        pressed += [False] * (len(self.buttons) - len(pressed))
        for n, was, now in zip(self.buttons, self._pressed, pressed, strict=True):
            if was != now:
                self.geoms[n].color = PRESSED_RGB if now else self._button_rgb[n]
        self._pressed = pressed


class ArmOverlay:
    """Ellipsoid, VTR arrows, threshold markers and the operator force arrow of one arm (module doc of
    `overlays`)."""

    def __init__(self, server: viser.ViserServer, arm: str, cfg: PanelConfig) -> None:
        self.cfg = cfg
        root = f"/overlay/{arm}"
        self.ellipsoid = server.scene.add_icosphere(f"{root}/ellipsoid", radius=1.0, color=ov.ELLIPSOID_RGB,
                                                    opacity=0.35, subdivisions=3, cast_shadow=False,
                                                    receive_shadow=False, visible=False)
        z = np.zeros((3, 2, 3))
        z[:, 1, 2] = 1e-3
        self.vtr = server.scene.add_arrows(f"{root}/vtr", points=z, colors=ov.AXIS_RGB, shaft_radius=0.008,
                                           head_radius=0.018, head_length=0.035, visible=False)
        V, F = _SPHERE
        scales = np.tile([0.010, 0.016, 0.010], 3).astype(np.float32)  # d markers bigger than d +- Delta
        self.markers = server.scene.add_batched_meshes_simple(
            f"{root}/thresholds", V, F, batched_wxyzs=np.tile([1.0, 0, 0, 0], (9, 1)),
            batched_positions=np.zeros((9, 3)), batched_scales=scales,
            batched_colors=np.zeros((9, 3), np.uint8), cast_shadow=False, receive_shadow=False, visible=False)
        self.force = server.scene.add_arrows(f"{root}/operator", points=np.zeros((1, 2, 3)) + [0, 0, 1e-3],
                                             colors=ov.FORCE_RGB, shaft_radius=0.012, head_radius=0.028,
                                             head_length=0.05, visible=False)
        self.states: list[str] = []
        self._sent: dict[str, np.ndarray] = {}

    def update(self, p_ee: np.ndarray, R_wt: np.ndarray, vtr: ArmStateView | None, force: OperatorForce | None) -> None:
        cfg, dirty = self.cfg, self._dirty
        if vtr is not None:
            scale, wxyz = ov.ellipsoid_pose(vtr.radii, vtr.axes, R_wt, cfg.vtr_scale)
            e = self.ellipsoid
            if dirty("ellipsoid", np.concatenate([p_ee, wxyz, scale])):
                set_pose(e, p_ee, wxyz)
                e.scale = tuple(scale.tolist())
            pts = ov.vtr_arrows(p_ee, R_wt, vtr.beta_used, cfg.vtr_scale)
            if dirty("vtr", pts):
                self.vtr.points = pts.astype(np.float32)
            mk = ov.threshold_markers(p_ee, R_wt, vtr.d, vtr.delta, cfg.vtr_scale)
            if dirty("markers", mk):
                self.markers.batched_positions = mk.astype(np.float32)
            states = ov.axis_states(vtr.beta_used, vtr.d, vtr.delta)
            if states != self.states:
                self.markers.batched_colors = ov.marker_colors(states)
                self.states = states
            for h in (e, self.vtr, self.markers):
                if not h.visible:
                    h.visible = True
        pts = None
        if force is not None and force.tracking:
            pts = ov.force_arrow(p_ee, R_wt, force.f, cfg.force_scale, cfg.arrow_max_m)
        if pts is not None and dirty("force", pts):
            self.force.points = pts.astype(np.float32)
        if self.force.visible != (pts is not None):
            self.force.visible = pts is not None

    def _dirty(self, key: str, x: np.ndarray) -> bool:
        """Has `x` moved by more than POS_TOL since it was last sent? (Then it is recorded as sent.)"""
        last = self._sent.get(key)
        if last is not None and last.shape == x.shape and np.max(np.abs(last - x)) <= POS_TOL:
            return False
        self._sent[key] = np.array(x, dtype=float)
        return True


class BaseArrow:
    """The commanded base velocity (`cmd/base` v, pelvis frame) as an arrow on the floor."""

    def __init__(self, server: viser.ViserServer, cfg: PanelConfig) -> None:
        self.cfg = cfg
        self.arrow = server.scene.add_arrows("/overlay/base_velocity", points=np.zeros((1, 2, 3)) + [0, 0, 1e-3],
                                             colors=ov.BASE_RGB, shaft_radius=0.015, head_radius=0.04,
                                             head_length=0.07, visible=False)
        self._last: np.ndarray | None = None

    def update(self, pelvis_pos, pelvis_wxyz, v_pelvis) -> None:
        pts = None if v_pelvis is None else ov.base_arrow(pelvis_pos, pelvis_wxyz, v_pelvis, self.cfg.base_vel_scale)
        if pts is not None and (self._last is None or np.max(np.abs(pts - self._last)) > POS_TOL):
            self.arrow.points = pts.astype(np.float32)
            self._last = pts
        if self.arrow.visible != (pts is not None):
            self.arrow.visible = pts is not None
