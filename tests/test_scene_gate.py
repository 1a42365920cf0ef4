"""The ingest's scene gate (services/ingest/scene_gate.py): in lockstep, a tick's operator model sees the scene
of its tick whichever of the two streams arrives first; no Zenoh."""

from types import SimpleNamespace as M

from locoman.ingest.scene_gate import SceneGate
from locoman.schemas.config import load_graph

G = load_graph(None, {"clock": "lockstep"})
K = G.dt_ns * G.scene_every  # a scene tick's stamp


def test_a_scene_tick_state_waits_for_its_scene_and_is_released_by_it():
    g = SceneGate(G.scene_tick_ns, lockstep=True)
    assert g.on_scene(M(stamp_ns=0)) is None
    assert g.on_state(M(stamp_ns=G.dt_ns)).stamp_ns == G.dt_ns  # between scene ticks: the scene of tick 0 is in
    s = M(stamp_ns=K)
    assert g.on_state(s) is None, "tick K's scene is not in: it waits (it took the scene of tick 0)"
    assert g.on_scene(M(stamp_ns=K)) is s and g.scene.stamp_ns == K
    assert g.pending is None


def test_a_scene_that_came_first_lets_its_tick_through_at_once():
    g = SceneGate(G.scene_tick_ns, lockstep=True)
    g.on_scene(M(stamp_ns=K))
    s = M(stamp_ns=K)
    assert g.on_state(s) is s
    assert g.on_state(M(stamp_ns=K + G.dt_ns)) is not None


def test_real_time_takes_the_newest_scene_without_waiting():
    g = SceneGate(G.scene_tick_ns, lockstep=False)
    assert g.on_state(M(stamp_ns=K)) is not None  # no scene at all yet
    assert g.on_scene(M(stamp_ns=0)) is None


def test_a_new_clock_drops_the_old_clocks_scene_and_the_waiting_state():
    g = SceneGate(G.scene_tick_ns, lockstep=True)
    g.on_scene(M(stamp_ns=5 * K))
    g.on_state(M(stamp_ns=6 * K))
    g.new_clock(0)
    assert g.scene is None and g.pending is None
    assert g.on_state(M(stamp_ns=0)) is None  # it waits for the new clock's scene of tick 0
