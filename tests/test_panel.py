"""The panel in a real browser: Debian's chromium driven headless by Playwright (software WebGL), against a
real graph (sim, vtr, arms, base, ingest, panel) on loopback. Nothing is mocked.

What each test exercises in the page:
* load + render: the page loads, the 3D view draws the robot where the camera sees it (screenshot kept as
  artifacts/panel.png);
* tuning: a threshold slider moved with the keyboard in the page reaches `vtr/left` (d) within a second; a
  change the service rejects (Delta > d) puts the slider back and shows the error;
* drag handle: a real mouse drag of the left hand's transform controls (pointer events on the WebGL canvas,
  aimed by projecting the hand through the panel's camera) makes the panel publish `operator/left/raw` at a
  bounded rate, the ingest turns it into `operator/left/force`, and letting go sends tracking=False;
* e-stop: the page's E-STOP button stops a moving base (cmd/base v == 0, estop flag), Clear releases it;
* two browsers watch at once.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from graphs import Graph, wait_for
from playwright.sync_api import Page, sync_playwright

from locoman.bench.graph_bench import CHROMIUM, CHROMIUM_ARGS  # the browser the bench drives, too
from locoman.schemas.messages import ArmStateView, BaseCommand, Diag, EStop, OperatorForce, OperatorRaw, SceneState

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
W, H = 960, 600  # [px] viewport
FOV = np.deg2rad(75.0)  # viser's default vertical field of view
CAMERA = np.array([-0.6, -1.3, 1.75])  # [m] world; the panel puts every new client's camera here
LOOK_AT = np.array([0.45, 0.1, 1.0])
HANDLE_SCALE = 0.2  # [m]
SLOW = 180_000  # [ms] page actions: the shared 2-core machine renders WebGL in software, slowly
TORSO_GEOM = np.array([0.2, 0.0, 1.067])  # [m] torso_2 at home (its capsule is drawn around it)
SHELL = np.array([209, 209, 204])  # material "shell" 0.82 0.82 0.8


def project(p_world) -> tuple[float, float]:
    """Pixel (x, y) of a world point in the panel's view (pinhole, +z up, vertical FOV)."""
    f = LOOK_AT - CAMERA
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(p_world, dtype=float) - CAMERA
    x, y, z = d @ r, d @ u, d @ f
    t = np.tan(FOV / 2)
    return (x / (z * t * W / H) + 1) / 2 * W, (1 - y / (z * t)) / 2 * H


@pytest.fixture(scope="module")
def graph():
    overrides = {
        # 100 Hz ticks: the panel renders at 30 Hz either way, and a tenth of the messages leaves the shared
        # 2-core machine to the software-rendering browser (at 250 Hz its first frames took minutes on a busy day)
        "rate_hz": 100.0,
        # The operator is a device on operator/<arm>/raw (the panel's handle or this test); no script.
        "ingest": {"source": "zenoh", "arms": ["left"]},
        "panel": {"camera_position": CAMERA.tolist(), "camera_look_at": LOOK_AT.tolist(),
                  "handle_scale": HANDLE_SCALE,
                  # lowered a little (the renice is under test) but not enough for the browser on this same
                  # machine (Chromium's threads at nice -8) to starve it
                  "nice": 1},
    }
    with Graph(overrides, enable=("panel",), disable=("recorder",)) as g:
        yield g


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def page(graph, browser) -> Page:
    pg = browser.new_page(viewport={"width": W, "height": H})
    pg.set_default_timeout(SLOW)
    pg.goto(f"http://127.0.0.1:{graph.graph.panel.port}/")
    pg.get_by_role("button", name="E-STOP", exact=True).wait_for()
    yield pg
    pg.close()


@pytest.fixture
def collect(graph):
    """graph.collect(...) for one test: the subscriptions end with the test (a 1 kHz stream kept for the
    whole module would cost the test process CPU and memory)."""
    made = []

    def make(stream: str, tp: type):
        c = graph.collect(stream, tp)
        made.append(c)
        return c

    yield make
    for c in made:
        c.sub.undeclare()


def slider_thumb(page: Page, label: str):
    sid = page.locator("label", has_text=label).first.get_attribute("for")
    return page.locator(f"[id='{sid}'] [role=slider]")


def _shell_like(px: np.ndarray) -> np.ndarray:
    """Lit or shaded robot shell: neutral grey, neither white background nor dark floor."""
    px = px.astype(int)
    return (px.min(axis=-1) > 90) & (px.max(axis=-1) < 248) & (px.max(axis=-1) - px.min(axis=-1) < 14)


def _screenshot(page: Page, path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    return (mpimg.imread(str(path))[..., :3] * 255).round().astype(np.uint8)  # (H, W, 3)


def test_page_loads_and_renders_the_robot(graph, page, collect):
    """The 3D view draws the scene: the screenshot is not uniform, the floor is there, and the torso is drawn
    in the shell colour where the camera projects it."""
    sc = collect("state/scene", SceneState)
    wait_for(lambda: len(sc) > 0, 10, "state/scene")
    x, y = (int(round(v)) for v in project(TORSO_GEOM))
    assert 0 <= x < W and 0 <= y < H

    view = (slice(None), slice(0, int(0.6 * W)))  # the 3D view, left of the control column

    def floor(img: np.ndarray) -> bool:  # the blue checker
        v = img[view]
        return bool(((v[..., 2].astype(int) > v[..., 0] + 15) & (v[..., 2] < 200)).mean() >= 0.05)

    checks = {  # what the view must show, each waited for on its own screenshots
        "a page that is not (nearly) uniform": lambda img: img.std() >= 20,
        "the floor (blue checker) in view": floor,
        f"the torso at ({x}, {y}) in the shell colour": lambda img: _shell_like(img[y - 6: y + 7, x - 6: x + 7])
        .mean() >= 0.8,
        "enough robot in view": lambda img: _shell_like(img[view]).mean() >= 0.01,
    }
    # The first frames take a while in software, under load much longer, and the scene fades in: each check is
    # polled on fresh screenshots until it holds (the generous deadline only ends a wait that would not).
    last: list[np.ndarray] = []

    def shot() -> np.ndarray:
        last[:] = [_screenshot(page, ARTIFACTS / "panel.png")]
        return last[0]

    for what, ok in checks.items():
        wait_for(lambda ok=ok: ok(shot()), SLOW / 1000, what, poll=0.1)
    assert last[0].shape == (H, W, 3)


def test_threshold_slider_reaches_vtr_and_rejections_revert(graph, page, collect):
    """ArrowRight x4 on 'left d_x' (step 0.005) makes vtr/left publish d_x + 0.02 within a second; End on
    'left Δ_x' (0.5 > d) is rejected by vtr: the slider returns to its value and the page shows the error."""
    vtr = collect("vtr/left", ArmStateView)
    wait_for(lambda: len(vtr) > 0, 10, "vtr/left")
    th0 = graph.params("vtr")["thresholds"]["left"]
    d0, dl0 = th0["d"][0], th0["delta"][0]
    assert (vtr.last().d[0], vtr.last().delta[0]) == pytest.approx((d0, dl0))
    page.get_by_role("tab", name="Tuning").click()
    d_x = slider_thumb(page, "left d_x")
    assert float(d_x.get_attribute("aria-valuenow")) == pytest.approx(d0)
    d_x.focus()
    for _ in range(4):
        d_x.press("ArrowRight")
    t0 = time.monotonic()
    wait_for(lambda: abs(vtr.last().d[0] - (d0 + 0.02)) < 1e-9, 1.0, "vtr/left d_x + 0.02 within 1 s")
    took = time.monotonic() - t0
    assert vtr.last().d[1:] == pytest.approx(th0["d"][1:])
    assert graph.params("vtr")["thresholds"]["left"]["d"][0] == pytest.approx(d0 + 0.02)
    page.get_by_text("✓ vtr: applied").wait_for()
    print(f"slider -> vtr/left d: {took * 1e3:.0f} ms after the last key press returned")

    dl_x = slider_thumb(page, "left Δ_x")
    dl_x.focus()
    dl_x.press("End")
    page.get_by_text("vtr rejected the change").wait_for()  # a notification to the operator who moved it
    page.get_by_text("✗ error vtr: rejected").wait_for()  # and the params line of the Tuning tab
    wait_for(lambda: float(dl_x.get_attribute("aria-valuenow")) == pytest.approx(dl0), 60, "Δ_x reverted")
    assert graph.params("vtr")["thresholds"]["left"]["delta"][0] == pytest.approx(dl0)
    assert vtr.last().delta[0] == pytest.approx(dl0)
    graph.params("vtr", {"thresholds": {"left": th0}})  # restored from outside: the slider follows
    wait_for(lambda: float(d_x.get_attribute("aria-valuenow")) == pytest.approx(d0), 60, "slider follows CLI")


def test_mouse_drag_of_the_hand_handle_drives_the_operator_force(graph, page, collect):
    """A real mouse drag upward on the z arrow of the left handle: operator/left/raw from the panel with
    tracking and r_z > 0 at <= handle_rate_hz, then operator/left/force with f_z > 0; on release one
    tracking=False message with r = 0."""
    sc = collect("state/scene", SceneState)
    raw = collect("operator/left/raw", OperatorRaw)
    force = collect("operator/left/force", OperatorForce)
    wait_for(lambda: sc.last() is not None and force.last() is not None, 10, "scene and force")
    assert not force.last().tracking
    hand = np.array(sc.last().ee_pos["left"])
    xp, yp = project(hand + [0.0, 0.0, 0.6 * HANDLE_SCALE])  # on the z arrow of the transform controls
    # The pointer tries the projected pixel and then points around it (the arrow is a few pixels wide, and a
    # clean-clone run did not find it at the projection after four minutes of the module's graph), each one twice,
    # a pixel apart: the controls test what is under the pointer on its moves.
    spots = itertools.cycle([(xp + dx + j, yp + dy) for dx, dy in
                             sorted(((dx, dy) for dx in range(-24, 25, 6) for dy in range(-24, 25, 6)),
                                    key=lambda d: d[0] ** 2 + d[1] ** 2) for j in (0, 1)])
    at = [xp, yp]

    def hovered() -> bool:
        """The z arrow drawn in its hover colour (yellow, where it is blue) under the pointer. A pointer move each
        poll: a press before the controls have found the arrow drags the view instead (the likely cause of one
        clean-clone CI failure: no raw within 60 s)."""
        at[:] = next(spots)
        page.mouse.move(*at)
        r, g, b = (int(v) for v in _screenshot(page, ARTIFACTS / "panel_hover.png")[int(round(at[1])),
                                                                                    int(round(at[0]))])
        return r > 180 and g > 180 and b < 180

    wait_for(hovered, SLOW / 1000, f"the z arrow highlighted under the pointer within 24 px of ({xp:.0f}, {yp:.0f}): "
             f"{ARTIFACTS / 'panel_hover.png'}", poll=0.1)
    x0, y0 = at
    page.mouse.down()
    for k in range(1, 9):
        page.mouse.move(x0, y0 - 7 * k)
    try:
        wait_for(lambda: any(m.tracking and m.r[2] > 0.01 for m in raw.snapshot()), 60, "raw from the handle")
        first = next(i for i, m in enumerate(raw.snapshot()) if m.tracking)
        wait_for(lambda: (f := force.last()).tracking and f.f[2] > 1.0, 5, "operator force f_z > 0")
        n0, t0 = len(raw), time.monotonic()
        wait_for(lambda: time.monotonic() - t0 > 1.0, 2, "1 s of holding")
        rate = (len(raw) - n0) / (time.monotonic() - t0)
    finally:
        page.mouse.up()
    assert 10 < rate <= 40 * 1.25, f"raw rate {rate:.1f} Hz while dragging"
    up = next(m for m in raw.snapshot()[first:] if m.tracking and m.r[2] > 0.01)
    assert up.r[2] > 2 * max(abs(up.r[0]), abs(up.r[1])), f"an upward drag displaces along +z: r = {up.r}"
    wait_for(lambda: not raw.last().tracking, 60, "tracking=False on release")
    assert raw.last().r == [0.0, 0.0, 0.0]
    wait_for(lambda: not force.last().tracking and force.last().f == [0.0, 0.0, 0.0], 5, "zero force")


def test_estop_button_stops_the_base(graph, page, collect):
    """With w = 0 on every axis (d high) an operator displacement drives the base; E-STOP in the page makes
    cmd/base report estop with v == 0, Clear releases it."""
    th0 = graph.params("vtr")["thresholds"]["left"]
    graph.params("vtr", {"thresholds": {"left": {"d": [0.8, 0.8, 0.8]}}})
    base = collect("cmd/base", BaseCommand)
    estop = collect("estop/operator", EStop)  # (the panel is the operator's: it sends on the operator's key)
    stop = threading.Event()

    def device() -> None:  # an operator device pushing the hand forward (r = 10 cm along world x), 50 Hz
        k = 0
        while not stop.wait(0.02):
            graph.put("operator/left/raw", OperatorRaw(stamp_ns=0, seq=k, r=[0.1, 0.0, 0.0]))
            k += 1

    th = threading.Thread(target=device, daemon=True)
    th.start()
    try:
        wait_for(lambda: (b := base.last()) is not None and b.v[0] > 0.02, 20, "the base moving forward")
        page.get_by_role("button", name="E-STOP", exact=True).click()
        t0 = time.monotonic()
        wait_for(lambda: (b := base.last()).estop and b.v == [0.0, 0.0, 0.0], 2.0, "cmd/base stopped within 2 s")
        print(f"E-STOP click -> cmd/base estop, v = 0: {(time.monotonic() - t0) * 1e3:.0f} ms")
        wait_for(lambda: any(e.engaged and e.source == "panel" for e in estop.snapshot()), 10, "estop message")
        base.clear()
        wait_for(lambda: len(base) > 200, 10, "more base commands")
        assert all(b.estop and b.v == [0.0, 0.0, 0.0] for b in base.snapshot()), "latched"
        page.get_by_text("E-STOP ENGAGED").wait_for()
        page.get_by_role("button", name="Clear e-stop").click()
        wait_for(lambda: any(not e.engaged and e.source == "panel" for e in estop.snapshot()), 10, "clear message")
        wait_for(lambda: (b := base.last()) is not None and not b.estop and b.v[0] > 0.02, 20, "moving again")
    finally:
        stop.set()
        th.join(2)
        graph.params("vtr", {"thresholds": {"left": th0}})


def test_two_browsers_watch_at_once(graph, page, browser, collect):
    """A second browser connects while the first stays: the panel serves both (its diag counts 2 clients),
    and the first keeps working (its status line counts 2 viewers)."""
    diag = collect("diag/panel", Diag)
    second = browser.new_page(viewport={"width": 320, "height": 240})
    try:
        second.goto(f"http://127.0.0.1:{graph.graph.panel.port}/", timeout=SLOW)
        wait_for(lambda: (d := diag.last()) is not None and d.counters.get("clients") == 2, SLOW / 1000,
                 "two clients")
        page.get_by_text("2 viewer(s)").wait_for()
    finally:
        second.close()


def test_the_panel_runs_below_the_control_loop(graph, collect):
    """Every thread of the panel (its Zenoh threads and viser's included) runs at panel.nice, and so does its
    session's group; the controllers at their normal priority."""
    diag = collect("diag/panel", Diag)
    wait_for(lambda: diag.last() is not None, 10, "diag/panel")
    nice = graph.graph.panel.nice
    assert nice > 0 and diag.last().counters["nice"] == nice
    pid = graph.proc("panel").pid
    nices = set()
    for t in Path(f"/proc/{pid}/task").iterdir():
        try:
            nices.add(os.getpriority(os.PRIO_PROCESS, int(t.name)))
        except ProcessLookupError:  # a thread that ended meanwhile
            pass
    assert len(list(Path(f"/proc/{pid}/task").iterdir())) > 5  # main, viser's, Zenoh's
    assert nices == {nice}
    if Path("/proc/self/autogroup").exists():  # its session's group too (autogroup scheduling)
        assert Path(f"/proc/{pid}/autogroup").read_text().split()[-1] == str(nice)
    assert os.getpriority(os.PRIO_PROCESS, graph.proc("vtr").pid) == 0
