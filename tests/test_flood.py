"""A bounded flood of random and adversarial payloads on every key a service subscribes to (schemas/graph.py
NODES), every key in turn (issue 12): no service crashes (liveliness tokens stay), nothing moves (base commands
zero, arm references still), and every invalid payload is counted as a reject exactly once, at arrival, by each
service that subscribes to its key. Real processes, real Zenoh on loopback, the real MuJoCo model."""

from __future__ import annotations

import json
import random
import time

from graphs import Graph, wait_for

from locoman.schemas.graph import COMMON_INPUTS, NODES
from locoman.schemas.messages import ArmCommand, BaseCommand, Diag

FLOOD_N = 50  # payloads per key
Q_TOL = 1e-3  # [rad] an arm reference that moved less did not move
HUGE = 5000  # elements of a huge array (above every schema's max_length, MAX_JOINTS = 64)


def subscribed(services: list[str]) -> dict[str, list[str]]:
    """Every stream a running service subscribes to (schemas/graph.py, with the common e-stop inputs) -> its
    subscribers."""
    out: dict[str, list[str]] = {}
    for n in NODES:
        if n.name in services:
            for s in (*(i.stream for i in n.inputs), *(i.stream for i in COMMON_INPUTS)):
                if "*" not in s and "{" not in s:
                    out.setdefault(s, []).append(n.name)
    return out


def bad_payloads(template: dict, rng: random.Random, n: int) -> list[bytes]:
    """n payloads that no decoder may accept, cycling through: random bytes, wrong types, NaN as strings, huge
    arrays, forged (negative) stamps and seqs, a NaN literal, the wrong JSON root; the templated ones are a valid
    message of the key with one thing broken."""
    lists = [k for k, v in template.items() if isinstance(v, list)]
    first = next(iter(template))

    def put(**ch) -> bytes:
        return json.dumps({**template, **ch}).encode()

    kinds = [
        lambda: b"\xff" + rng.randbytes(rng.randint(1, 200)),  # random bytes (0xff: never JSON)
        lambda: put(**{first: {"nested": [1, 2]}}),  # wrong type
        lambda: put(**({k: ["NaN"] * max(len(template[k]), 1) for k in lists} or {first: "NaN"})),  # NaN as strings
        lambda: put(**({k: [0.0] * HUGE for k in lists} or {"q": [0.0] * HUGE})),  # huge arrays (or unknown field)
        lambda: put(stamp_ns=-1, seq=rng.randint(0, 10**9)),  # forged stamp
        lambda: put(seq=-rng.randint(1, 10**9)),  # forged seq
        lambda: json.dumps(template).replace(json.dumps(template[first]), "NaN", 1).encode(),  # NaN literal
        lambda: json.dumps(list(template.values())).encode(),  # the wrong root
    ]
    return [kinds[i % len(kinds)]() for i in range(n)]


def test_a_flood_of_bad_payloads_on_every_subscribed_key_crashes_nothing_moves_nothing_and_is_counted_exactly():
    from test_fuzz import VALID  # (a valid message of each type, for the keys nothing publishes here)

    from locoman.schemas.messages import message_type

    ov = {"clock": "lockstep", "ingest": {"source": "none"}, "sim": {"duration_s": 3600.0}}
    with Graph(ov) as g:
        keys = subscribed(g.services)
        raw = {k: g.collect(k, None) for k in keys}
        diag = g.collect("diag/*", Diag)
        base = g.collect("cmd/base", BaseCommand)
        arms = {a: g.collect(f"cmd/arm/{a}", ArmCommand) for a in ("left", "right")}
        wait_for(lambda: (a := arms["left"].last()) is not None and a.stamp_ns > 500_000_000, 60, "0.5 s of sim")
        t0 = time.monotonic_ns()

        def diags(after: int) -> dict[str, Diag]:
            return {d.service: d for d in diag.snapshot() if d.t_pub_ns > after}

        before = wait_for(lambda: (d := diags(t0)) and all(s in d for s in g.services) and d, 30, "every diag")
        t_flood = time.monotonic_ns()
        for c in (base, *arms.values()):
            c.clear()
        rng = random.Random(12)
        sent = {}
        for k in keys:
            seen = raw[k].last()
            raw[k].sub.undeclare()
            template = json.loads(seen) if seen else dict(VALID[message_type(k).__name__])
            ps = bad_payloads(template, rng, FLOOD_N)
            for p in ps:
                g.put(k, p)
            sent[k] = len(ps)
        alive = set(g.launcher.alive)

        def counted():
            d = diags(time.monotonic_ns() - 900_000_000)
            return all(s in d for s in g.services) and all(
                d[s].rejected.get(k, 0) - before[s].rejected.get(k, 0) >= n for k, n in sent.items()
                for s in keys[k] if k in d[s].rejected) and d

        wait_for(counted, 60, "the subscribers to count the rejects")
        t_end = time.monotonic_ns()
        after = wait_for(lambda: (d := diags(t_end + 100_000_000)) and all(s in d for s in g.services) and d, 30,
                         "diags after the flood")
        for s in g.services:
            assert g.proc(s).poll() is None, f"{s} died"
            assert after[s].counters.get("handler_errors", 0) == 0, f"{s}: {after[s].last_error}"
        assert alive >= set(g.services) and set(g.launcher.alive) >= set(g.services), "liveliness tokens stayed"
        B, A = base.snapshot(), {a: c.snapshot() for a, c in arms.items()}
    counts = {}
    for k, subs in keys.items():
        for s in subs:
            if k not in after[s].rejected:  # (a declared input a service takes only with another config:
                continue                    #  ingest's state/scene with the script source)
            counts[(s, k)] = after[s].rejected[k] - before[s].rejected.get(k, 0)
    uncounted = [k for k, subs in keys.items() if not any(k in after[s].rejected for s in subs)]
    print(f"\nflood: {FLOOD_N} per key; rejects counted: " + ", ".join(f"{s}:{k}={n}" for (s, k), n in counts.items())
          + f"; flooded, no subscriber under this config: {uncounted}")
    wrong = {sk: n for sk, n in counts.items() if n != sent[sk[1]]}
    assert not wrong, f"rejects not counted exactly ({FLOOD_N} sent per key): {wrong}"
    assert B and all(b.v == [0.0, 0.0, 0.0] for b in B), "the base commands stayed zero"
    for a, cmds in A.items():  # (with zero operator input the arm still settles into its posture by < 1e-3 rad)
        drift = max(abs(x - y) for c in cmds for x, y in zip(c.q_ref, cmds[0].q_ref, strict=True))
        assert cmds and drift < Q_TOL, f"arm {a} q_ref moved {drift:.2e} rad during the flood"
    assert t_flood < t_end
