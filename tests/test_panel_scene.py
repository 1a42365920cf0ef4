"""The panel's pure parts (no Zenoh, no browser): MuJoCo geoms -> viser primitives (locoman.panel.scene),
the overlay geometry (overlays), the plot history, the drag-handle displacement and the params binding."""

from __future__ import annotations

import threading
from collections import Counter

import mujoco
import numpy as np
import pytest
import viser

from locoman.core import model as rm
from locoman.core.frames import quat_to_rotation
from locoman.core.world import WorldKinematics
from locoman.panel import overlays as ov
from locoman.panel.handle import displacement
from locoman.panel.history import History
from locoman.panel.params import ParamGroup, ParamsError, ParamsLink
from locoman.panel.scene import (
    SceneModel,
    body_kinds,
    capsule_mesh,
    geom_prims,
    geom_rgba,
    rgb255,
    sphere_mesh,
    to_primitive,
)
from locoman.panel.view import ArmOverlay, RobotView, set_pose
from locoman.schemas.config import PanelConfig
from locoman.schemas.messages import SceneState

RNG = np.random.default_rng(20240611)
METHOD = {"box": "box", "sphere": "icosphere", "ellipsoid": "icosphere", "cylinder": "cylinder",
          "capsule": "mesh_simple", "plane": "grid"}


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return rm.load_mujoco(scene=True)


def random_state(wk: WorldKinematics) -> None:
    """A random joint state inside the limits and a random planar pelvis pose."""
    names = [n for n in rm.POSITION_JOINTS]
    lo, hi, _ = rm.joint_limits(names)
    q = RNG.uniform(lo, hi)
    yaw = RNG.uniform(-np.pi, np.pi)
    wk.set_state(names, q, [RNG.uniform(-1, 1), RNG.uniform(-1, 1), 0.8], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])


# ---- geoms -> primitives ---------------------------------------------------------------------------
def test_every_visible_geom_maps_to_one_primitive_of_its_kind(model):
    """Groups 0-2 are drawn (group 3 is the collision copy), one primitive per geom, with the method of the
    module's table, and every scene path is unique."""
    sm = SceneModel(model)
    visible = [g for g in range(model.ngeom) if model.geom_group[g] <= 2]
    assert [p.geom for p in sm.prims] == visible
    assert not sm.skipped
    for p, prim in zip(sm.prims, sm.primitives, strict=True):
        assert prim.method == METHOD[p.kind]
        assert model.geom_group[p.geom] != 3
    names = [prim.name for prim in sm.primitives] + list(sm.node.values())
    assert len(names) == len(set(names))
    kinds = Counter(p.kind for p in sm.prims)
    # boxes: wall, 3 buttons, table top + 4 legs, the stand, the box, 4 wheel spokes
    assert kinds == {"capsule": 35, "sphere": 2, "cylinder": 4, "box": 15, "plane": 1}


def test_primitive_sizes_follow_mujoco_conventions(model):
    """box: full extents = 2 * half sizes; sphere: radius; cylinder: height = 2 * half height; capsule mesh
    spans radius across and half length + radius along z; infinite plane: INFINITE_PLANE_M."""
    prims, _ = geom_prims(model)
    seen = set()
    for p in prims:
        prim = to_primitive(p, "/x")
        kw = prim.kwargs
        assert kw["position"] == p.pos and kw["wxyz"] == p.wxyz
        sx, sy, sz = p.size
        if p.kind == "box":
            assert kw["dimensions"] == (2 * sx, 2 * sy, 2 * sz)
        elif p.kind == "sphere":
            assert kw["radius"] == sx
        elif p.kind == "cylinder":
            assert (kw["radius"], kw["height"]) == (sx, 2 * sy)
        elif p.kind == "capsule":
            V = kw["vertices"]
            np.testing.assert_allclose(V.min(axis=0), [-sx, -sx, -(sy + sx)], atol=1e-3 * sx + 1e-6)
            np.testing.assert_allclose(V.max(axis=0), [sx, sx, sy + sx], atol=1e-3 * sx + 1e-6)
        elif p.kind == "plane":
            assert kw["width"] == kw["height"] == 20.0  # the floor is infinite (size 0)
        seen.add(p.kind)
    assert seen == {"box", "sphere", "cylinder", "capsule", "plane"}


def _closed_and_outward(V: np.ndarray, F: np.ndarray) -> None:
    edges = Counter()
    for a, b, c in F:
        for e in ((a, b), (b, c), (c, a)):
            edges[tuple(sorted(e))] += 1
    assert set(edges.values()) == {2}, "every edge is shared by exactly two faces (a closed surface)"
    tri = V[F]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1)
    assert np.all(area > 1e-12), "no degenerate faces"
    assert np.all(np.einsum("ij,ij->i", n, tri.mean(axis=1)) > 0), "normals point away from the centre"


@pytest.mark.parametrize("mesh", [capsule_mesh(0.05, 0.1), capsule_mesh(0.2, 0.0 + 1e-3), sphere_mesh(0.3)])
def test_lathed_meshes_are_closed_with_outward_normals(mesh):
    V, F = mesh
    assert V.dtype == np.float32 and F.dtype == np.uint32
    _closed_and_outward(V.astype(float), F)


def test_primitive_poses_compose_to_mujoco_geom_poses(model):
    """The scene tree (each body posed in its parent's frame, each geom in its body's) composes to MuJoCo's
    geom poses in world, for random joint states: what the panel draws is where MuJoCo has it."""
    wk = WorldKinematics(model)
    sm = SceneModel(model)
    assert all(sm.node[b].startswith(sm.node[sm.parent[b]] + "/") for b in sm.bodies if sm.parent.get(b, 0) > 0)
    for _ in range(3):
        random_state(wk)
        pos, quat = sm.local_poses(wk.d)
        local = {b: (pos[k], quat_to_rotation(quat[k])) for k, b in enumerate(sm.bodies)}
        world: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for b in sm.bodies:  # parents first
            p_l, R_l = local[b]
            if b == 0 or sm.parent[b] == 0:
                world[b] = (p_l, R_l)
            else:
                p_p, R_p = world[sm.parent[b]]
                world[b] = (p_p + R_p @ p_l, R_p @ R_l)
        for p in sm.prims:
            p_b, R_b = world[int(model.geom_bodyid[p.geom])]
            np.testing.assert_allclose(p_b + R_b @ np.array(p.pos), wk.d.geom_xpos[p.geom], atol=1e-9)
            np.testing.assert_allclose(R_b @ quat_to_rotation(p.wxyz), wk.d.geom_xmat[p.geom].reshape(3, 3),
                                       atol=1e-9)


def test_body_kinds(model):
    kinds = body_kinds(model)
    by = {model.body(b).name: kinds[b] for b in range(model.nbody)}
    assert by["pelvis"] == by["torso_2"] == by["ball1"] == by["wheel_3"] == "robot"
    assert by["wall"] == by["button_2"] == by["table"] == by["world"] == "static"
    assert by["box"] == "free"


def test_colours_come_from_materials(model):
    """Materials win over the geom rgba; a textured material is tinted by its texture's mean colour."""
    g = model.geom("button_1").id
    np.testing.assert_allclose(geom_rgba(model, g), (0.9, 0.15, 0.1, 1.0), atol=1e-6)  # material "button"
    shell = next(p for p in geom_prims(model)[0] if p.body == "pelvis")
    np.testing.assert_allclose(shell.rgba, (0.82, 0.82, 0.8, 1.0), atol=1e-6)  # material "shell", not rgba
    floor = rgb255(geom_rgba(model, model.geom("floor").id))  # checker 0.2 0.3 0.4 / 0.1 0.2 0.3 + marks
    assert 20 < floor[0] < floor[1] < floor[2] < 120


def test_unsupported_geoms_are_listed_and_other_kinds_map():
    m = mujoco.MjModel.from_xml_string("""
    <mujoco><asset><mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>
      <worldbody><geom type="plane" size="2 3 0.1"/><geom name="m" type="mesh" mesh="tet"/>
        <body><freejoint/><geom name="e" type="ellipsoid" size="0.1 0.2 0.3" rgba="0 1 0 0.5"/></body>
      </worldbody></mujoco>""")
    sm = SceneModel(m)
    assert sm.skipped == ["m"]
    plane, ell = sm.primitives
    assert (plane.method, plane.kwargs["width"], plane.kwargs["height"]) == ("grid", 4.0, 6.0)
    assert ell.method == "icosphere" and ell.kwargs["scale"] == (0.1, 0.2, 0.3)
    assert ell.kwargs["color"] == (0, 255, 0) and ell.kwargs["opacity"] == 0.5
    assert sm.moving == [1] and sm.kind[1] == "robot" and sm.node[1] == "/scene/b1"  # unnamed body


def test_robot_view_sends_only_changed_poses(model):
    """On a real viser server (no browser): building the view creates every node; an unchanged state sends
    no pose, driving the base sends one (the pelvis), one arm joint one (its body), the box and a pressed
    button follow `state/scene`."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        wk = WorldKinematics(model)
        view = RobotView(server, wk)
        assert len(view.geoms) == len(view.model.prims)
        assert view.buttons == ["button_1", "button_2", "button_3"]
        home = rm.home_q()
        names = list(home)
        q = np.array([home[n] for n in names])
        wk.set_state(names, q, [0.0, 0.0, rm.home_pelvis_height()], [1, 0, 0, 0])
        view.update(None)
        assert view.sent == 0
        wk.set_state(names, q, [0.3, -0.2, rm.home_pelvis_height()], [np.cos(0.2), 0, 0, np.sin(0.2)])
        view.update(None)
        assert view.sent == 1  # the pelvis frame carries the whole robot
        q[names.index("j_arm1_3")] += 0.2
        wk.set_state(names, q, [0.3, -0.2, rm.home_pelvis_height()], [np.cos(0.2), 0, 0, np.sin(0.2)])
        view.update(None)
        view.update(None)
        assert view.sent == 2  # arm1_3's frame, once
        random_state(wk)
        view.update(None)
        assert 2 < view.sent <= 2 + len(view._robot)
        n = view.sent
        sc = SceneState(stamp_ns=0, seq=0, box_pos=[1.0, -2.6, 1.2], box_quat=[1, 0, 0, 0],
                        buttons=[False, True, False], button_force=[0.0, 5.0, 0.0])
        view.update(sc)
        assert view.sent == n + 1  # the box
        assert tuple(view.geoms["button_2"].color) == (40, 220, 60)
        assert tuple(view.geoms["button_1"].color) == rgb255(geom_rgba(model, model.geom("button_1").id))
        ArmOverlay(server, "left", PanelConfig())  # builds on a real server
    finally:
        server.stop()


def test_set_pose_queues_what_the_setters_queue():
    """`set_pose` (the panel's pose path without viser's per-setter allclose) leaves the node's state and the
    queued messages exactly as the public `position` / `wxyz` setters do, on a real viser server."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        a = server.scene.add_frame("/a", show_axes=False)
        b = server.scene.add_frame("/b", show_axes=False)
        rec = server.get_scene_serializer()
        p, q = np.array([0.1, -0.2, 0.3]), np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])
        set_pose(a, p, q)
        b.position, b.wxyz = p, q
        assert np.allclose(a.position, p) and np.allclose(a.wxyz, q)
        got: dict[str, list[dict]] = {"/a": [], "/b": []}
        for _, m in rec._messages:  # as a browser gets them: dicts with type, name, value, owner
            if m.get("name") in got:
                got[m["name"]].append({k: v for k, v in m.items() if k != "name"})
        assert got["/a"] == got["/b"]
        assert [m["type"] for m in got["/a"][-2:]] == ["SetPositionMessage", "SetOrientationMessage"]
        assert np.allclose(got["/a"][-2]["position"], p) and np.allclose(got["/a"][-1]["wxyz"], q)
    finally:
        server.stop()


# ---- overlays ----------------------------------------------------------------------------------------
def _rot(rng) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def test_quaternion_round_trip():
    for _ in range(50):
        R = _rot(RNG)
        np.testing.assert_allclose(quat_to_rotation(ov.rotation_to_wxyz(R)), R, atol=1e-12)


def test_ellipsoid_pose_reproduces_the_ellipsoid_in_world():
    """A unit sphere scaled by `scale` and rotated by `wxyz` is the ellipsoid R A diag(s r)^2 A^T R^T, also
    when the axes come left-handed."""
    for flip in (1.0, -1.0):
        A = _rot(RNG) * np.array([1.0, 1.0, flip])
        R_wt = _rot(RNG)
        radii = np.array([0.46, 0.3, 0.2])
        s, q = ov.ellipsoid_pose(radii, A, R_wt, 0.5)
        M = quat_to_rotation(q) @ np.diag(s)
        np.testing.assert_allclose(M @ M.T, R_wt @ A @ np.diag((0.5 * radii) ** 2) @ A.T @ R_wt.T, atol=1e-12)


def test_vtr_arrows_and_markers_lie_on_torso_axes():
    R_wt, p = _rot(RNG), np.array([0.5, 0.2, 1.1])
    beta, d, delta = np.array([0.24, 0.27, 0.38]), np.array([0.18, 0.28, 0.1]), np.array([0.05, 0.02, 0.0])
    pts = ov.vtr_arrows(p, R_wt, beta, 0.5)
    assert pts.shape == (3, 2, 3)
    for i in range(3):
        np.testing.assert_allclose(pts[i, 0], p)
        np.testing.assert_allclose(pts[i, 1] - p, 0.5 * beta[i] * R_wt[:, i], atol=1e-12)
    mk = ov.threshold_markers(p, R_wt, d, delta, 0.5)
    for i in range(3):
        for k, s in enumerate((-1, 0, 1)):
            np.testing.assert_allclose(mk[3 * i + k] - p, 0.5 * (d[i] + s * delta[i]) * R_wt[:, i], atol=1e-12)
    assert ov.axis_states(beta, d, delta) == ["arm", "shared", "arm"]
    assert ov.axis_states([0.1, 0.2, 0.0], [0.18, 0.18, 0.0], [0.05, 0.05, 0.0]) == ["base", "shared", "arm"]
    cols = ov.marker_colors(["arm", "shared", "base"])
    assert cols.shape == (9, 3) and (cols[3:6] == ov.STATE_RGB["shared"]).all()


def test_force_and_base_arrows():
    R_wt, p = _rot(RNG), np.zeros(3)
    f = np.array([10.0, 0.0, 0.0])  # [N] torso_2
    a = ov.force_arrow(p, R_wt, f, 0.005, 0.5)
    np.testing.assert_allclose(a[0, 1], 0.05 * R_wt[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ov.force_arrow(p, R_wt, 1000 * f, 0.005, 0.5)[0, 1]), 0.5)
    assert ov.force_arrow(p, R_wt, [0, 0, 0], 0.005, 0.5) is None
    yaw = 0.7
    b = ov.base_arrow([1.0, 2.0, 0.8], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], [0.2, 0.0, 0.05], 1.5)
    np.testing.assert_allclose(b[0, 0], [1.0, 2.0, 0.02])
    np.testing.assert_allclose(b[0, 1] - b[0, 0], 0.3 * np.array([np.cos(yaw), np.sin(yaw), 0.0]), atol=1e-12)
    assert ov.base_arrow([0, 0, 0], [1, 0, 0, 0], [0, 0, 0.1], 1.0) is None  # squat only: nothing on the floor


# ---- history, handle, params -------------------------------------------------------------------------
def test_history_keeps_the_window_and_restarts_on_time_going_back():
    h = History(2.0)
    for k in range(100):
        h.add(0.05 * k, [0.2, 0.3, 0.4], [1, 1, 0.5], [0.18] * 3, [0.05] * 3)
    t, b, lo, d, hi = h.beta_series(0)
    assert t[-1] == 0.0 and t[0] >= -2.0 - 1e-9 and len(t) == 41
    np.testing.assert_allclose([b[0], lo[0], d[0], hi[0]], [0.2, 0.13, 0.18, 0.23])
    assert h.w_series()[3][0] == 0.5
    h.add(0.0, [0.2] * 3, [1] * 3, [0.18] * 3, [0.05] * 3)
    assert len(h) == 1
    for window, n, kept in ((100.0, 3000, 3000), (1.0, 5000, 101)):  # grows, or reuses its buffer
        h = History(window, capacity=64)
        for k in range(n):
            h.add(0.01 * k, [k, 0, 0], [1, 1, 1], [0.2] * 3, [0.05] * 3)
        t, b, *_ = h.beta_series(0)
        assert len(t) == kept
        np.testing.assert_allclose(b, np.arange(n - kept, n))
        np.testing.assert_allclose(t, 0.01 * np.arange(-kept + 1, 1), atol=1e-9)


def test_handle_displacement_gain_and_clip():
    np.testing.assert_allclose(displacement([1.1, 0, 1], [1.0, 0, 1], 2.0, 0.3), [0.2, 0, 0], atol=1e-12)
    r = displacement([2.0, 1.0, 1], [1.0, 0, 1], 1.0, 0.3)
    np.testing.assert_allclose(np.linalg.norm(r), 0.3)
    np.testing.assert_allclose(r / 0.3, [2 ** -0.5, 2 ** -0.5, 0])


class _Input:
    """A GUI input as the binding sees it: `.value` and `.on_update` (a stand-in for a viser handle)."""

    def __init__(self, v: float) -> None:
        self.value = v
        self.cb = None

    def on_update(self, cb) -> None:
        self.cb = cb

    def move(self, v: float, client: int = 7) -> None:  # the operator moves it in a browser
        self.value = v
        self.cb(type("Ev", (), {"client_id": client})())


def test_params_binding_shows_only_what_the_service_applied():
    """A change is sent; the input shows the applied value (here the 'service' rounds it); a rejected change
    reverts to the last applied value and is reported."""
    applied = {"K_nu": [0.01, 0.01, 0.005]}
    done = threading.Event()
    reports = []

    def request(service, change):
        assert service == "base"
        if change is None:
            return applied
        if change["K_nu"][0] > 0.04:
            raise ParamsError("K_nu too large")
        applied["K_nu"] = [round(x, 2) for x in change["K_nu"]]
        return dict(applied)

    def report(service, text, ok, client):
        reports.append((ok, text, client))
        done.set()

    link = ParamsLink(request, report)
    try:
        hs = [_Input(v) for v in applied["K_nu"]]
        link.bind(ParamGroup("base", hs, read=lambda p: p["K_nu"], change=lambda v: {"K_nu": v}))
        hs[0].move(0.0312)
        assert done.wait(2.0)
        assert reports[-1][0] and reports[-1][2] == 7
        assert [h.value for h in hs] == [0.03, 0.01, 0.01]  # what the service applied, not what was typed
        done.clear()
        hs[0].move(0.05)
        assert done.wait(2.0)
        assert not reports[-1][0] and "K_nu too large" in reports[-1][1]
        assert hs[0].value == 0.03  # reverted
        link.on_applied("base", {"K_nu": [0.02, 0.02, 0.02]})  # a change from elsewhere (CLI)
        assert [h.value for h in hs] == [0.02, 0.02, 0.02]
        link.on_applied("vtr", {"thresholds": {}})  # another service's params: not this group's
        assert [h.value for h in hs] == [0.02, 0.02, 0.02]
    finally:
        link.close()



def _stress(ev_factory, waiters: int, seconds: float) -> tuple[int, int, BaseException | None]:
    """`waiters` tasks in an event loop thread wait on one event with short timeouts (adding and removing
    themselves all the time, as viser's per-browser producers do) while this thread sets it as fast as it can.
    Returns (sets, wake-ups, the error raised by set())."""
    import asyncio
    import sys
    import time

    loop = asyncio.new_event_loop()
    box: dict = {}
    ready, done, woke = threading.Event(), threading.Event(), [0]

    def run() -> None:
        asyncio.set_event_loop(loop)
        ev = box["ev"] = ev_factory(loop)

        async def waiter() -> None:
            while not done.is_set():
                try:
                    await asyncio.wait_for(ev.wait(), 0.0005)
                    woke[0] += 1
                except TimeoutError:
                    pass
                ev.clear()
                await asyncio.sleep(0)

        async def main() -> None:
            tasks = [asyncio.create_task(waiter()) for _ in range(waiters)]
            ready.set()
            await asyncio.gather(*tasks)

        loop.run_until_complete(main())
        loop.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    assert ready.wait(10)
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: the race needs a switch inside set()
    n, err, t_end = 0, None, time.monotonic() + seconds
    try:
        while time.monotonic() < t_end:
            try:
                box["ev"].set()
            except RuntimeError as e:  # "deque mutated during iteration"
                err = e
                break
            n += 1
    finally:
        sys.setswitchinterval(old)
        done.set()
        th.join(10)
    assert not th.is_alive(), "the event loop did not finish: a backlog of wake-ups?"
    return n, woke[0], err


def test_viser_buffers_wake_their_browsers_thread_safely():
    """A LoopEvent set from another thread while 50 waiters come and go never raises and still wakes them
    (a plain asyncio.Event raised "deque mutated during iteration" within 0.2 s under this load, and killed
    the panel's render thread with three viewers); install() gives viser's message buffers one."""
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    from locoman.panel.loop_event import LoopEvent, install

    n, woke, err = _stress(LoopEvent, waiters=50, seconds=2.0)
    assert err is None and n > 1000 and woke > 0, (n, woke, err)
    install()
    install()  # idempotent
    import asyncio
    loop = asyncio.new_event_loop()
    try:
        assert type(AsyncMessageBuffer(loop, persistent_messages=True).message_event) is LoopEvent
    finally:
        loop.close()
