"""The side-by-side table of `locoman bench graph --compare` (pure: figures in, verdicts out), the bench's e2e
criterion over a window of diags, and the remote viewer stand-in it uses, against a real viser server."""

from __future__ import annotations

import math

import numpy as np
import viser
from graphs import wait_for

from locoman.bench.graph_bench import FIGURES, Viewers, bare_hop, compare_table, criteria
from locoman.schemas.graph import LOCKSTEP_PARTICIPANTS
from locoman.schemas.messages import Diag, latency_stats


def _fig(**kw) -> dict[str, float]:
    base = {k: 1.0 for k, _, _ in FIGURES}
    base.update(kw)
    return base


def _verdicts(lines: list[str]) -> dict[str, str]:
    out = {}
    for (key, label, _), line in zip(FIGURES, lines[1:], strict=True):
        assert line.strip().startswith(label)
        out[key] = line.rsplit("   ", 1)[-1].strip()
    return out


def test_a_change_larger_than_the_spread_between_like_windows_is_flagged():
    w = [(False, _fig(late_pct=10.0, rate_hz=1000.0)), (True, _fig(late_pct=20.0, rate_hz=999.0)),
         (False, _fig(late_pct=11.0, rate_hz=1001.0)), (True, _fig(late_pct=21.0, rate_hz=1000.0))]
    v = _verdicts(compare_table(w))
    assert v["late_pct"] == "CHANGED"  # +10 against a spread of 1
    assert v["rate_hz"] == "within noise"  # -1 against a spread of 1 (unwatched) / 1 (watched)
    assert v["panel_cpu"] == ""  # the panel's own CPU is what watching costs: no verdict
    line = compare_table(w)[1 + [k for k, _, _ in FIGURES].index("late_pct")]
    assert "+10.00" in line and "   1.00" in line


def test_noise_is_the_larger_spread_and_missing_figures_give_no_verdict():
    w = [(False, _fig(e2e_p50_ms=3.0)), (True, _fig(e2e_p50_ms=3.2)), (False, _fig(e2e_p50_ms=3.1)),
         (True, _fig(e2e_p50_ms=3.9))]
    v = _verdicts(compare_table(w))
    assert v["e2e_p50_ms"] == "within noise"  # change +0.5, watched windows differ by 0.7, unwatched by 0.1
    w[1], w[3] = (True, _fig(e2e_p50_ms=3.6)), (True, _fig(e2e_p50_ms=3.8))
    assert _verdicts(compare_table(w))["e2e_p50_ms"] == "CHANGED"  # change +0.65, spreads 0.2 and 0.1
    w = [(False, _fig(e2e_p50_ms=3.0)), (True, _fig(e2e_p50_ms=math.nan))]
    assert _verdicts(compare_table(w))["e2e_p50_ms"] == ""  # one window each: no noise estimate, no verdict


def test_viewers_take_the_stream_like_browsers():
    """The stand-in counts as a connected client (it sends its camera, as a browser does) and receives what the
    server sends; after it leaves, the server has no client."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        node = server.scene.add_frame("/x", show_axes=False)
        with Viewers(f"http://127.0.0.1:{server.get_port()}/", 2, idle=False) as vw:
            wait_for(lambda: len(server.get_clients()) == 2, 20, "two clients")
            before = vw.received()
            for k in range(20):
                node.position = (0.01 * k, 0.0, 0.0)
            wait_for(lambda: all(m1 > m0 for (m1, _), (m0, _) in zip(vw.received(), before, strict=True)), 20,
                     "both viewers receive the updates")
            assert vw.cpu_s() >= 0.0
        wait_for(lambda: not server.get_clients(), 20, "no client after they left")
        assert np.allclose(node.position, (0.19, 0.0, 0.0))
    finally:
        server.stop()


def test_the_bare_pair_reports_every_message_and_its_loop_s_late_share_on_the_sim_s_schedule():
    """The bench's bare Zenoh pair (two real processes on loopback): every message of its 1 kHz loop arrives (less
    the first 100 it leaves out as warm-up), with a latency, and its publisher's late share on the sim's schedule
    is a share of the ticks (the loop runs `pace` in its own process: an import that failed there fails here)."""
    h = bare_hop(400)
    assert h.lat_us.size == 300 and (h.lat_us > 0).all(), h.lat_us.size
    assert 0.0 <= h.late_pct <= 100.0 and h.pub_us > 0 and h.sub_us > 0, h


def _diag(service: str, k: int, **kw) -> Diag:
    return Diag(service=service, t_pub_ns=k * 1_000_000_000, seq=k, uptime_s=float(k), rates_hz={}, ages_ms={},
                received=kw.pop("received", {}), rejected={}, published={}, latency=kw.pop("latency", {}),
                counters=kw.pop("counters", {}))


def test_the_e2e_criterion_is_the_p99_of_the_whole_window_not_its_worst_second():
    """20 s at 1 kHz, every tick on time and commanded; e2e 1-3 ms, except one second with a 9 ms burst of 10
    samples. The window's p99 (under 3.1 ms) meets the 4 ms bound, so the rate holds; the worst second's p99 (9 ms),
    the bench's figure before, is printed beside it. A burst in most seconds fails it."""
    rng = np.random.default_rng(5)

    def run(burst_seconds: int) -> list:
        diags: dict[str, list[Diag]] = {}
        for k in range(21):
            a = rng.uniform(1000, 3000, 300)
            if 0 < k <= burst_seconds:
                a[:10] = 9000.0
            lat = {"e2e": latency_stats((1e3 * a).astype(np.int64))} if k else {}
            diags.setdefault("sim", []).append(_diag(
                "sim", k, received={"cmd/arm": 1000 * k, "cmd/base": 1000 * k}, latency=lat,
                counters={"ticks": 1000.0 * k, "late_ticks": 0.0, "timestep_us": 1000.0}))
            for svc in (n for n in LOCKSTEP_PARTICIPANTS if n != "sim"):
                diags.setdefault(svc, []).append(_diag(svc, k, counters={"operator_stale": 0.0}))
        return criteria(diags, 1000.0)

    e2e = {c.name: c for c in run(1)}["e2e p99 <= 2 periods + 2 ms (4.0 ms)"]
    assert e2e.ok and "(worst 1 s: 9.0)" in e2e.figure, e2e
    assert float(e2e.figure.split(" ms")[0]) < 3.1
    assert all(c.ok for c in run(1))
    e2e = {c.name: c for c in run(15)}["e2e p99 <= 2 periods + 2 ms (4.0 ms)"]  # 150 of 6000 samples: 2.5 % at 9 ms
    assert not e2e.ok and e2e.figure.startswith("9.0 ms"), e2e
