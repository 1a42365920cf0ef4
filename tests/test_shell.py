"""The service shell's subscriptions over a real Zenoh session on loopback: a `latest` subscription gives a
handler that fell behind the newest sample and counts what it skipped; a plain one delivers every sample."""

from __future__ import annotations

import json
import os
import threading

import msgspec
import pytest
import zenoh
from graphs import free_port, wait_for

from locoman.schemas.config import GraphConfig, ZenohConfig
from locoman.schemas.messages import OperatorForce
from locoman.shell.service import LATEST_FIFO, Service
from locoman.shell.session import open_session


@pytest.fixture
def probe():
    """A bare Service (never started) listening on a free port, a second session connected to it, and a gate the
    handlers wait on; all released after the test."""
    port = free_port()
    g = msgspec.convert({"zenoh": {"connect": [], "listen": [f"tcp/127.0.0.1:{port}"]}}, GraphConfig)
    svc = Service("probe", g)
    other = open_session(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    gate = threading.Event()
    yield svc, other, gate
    gate.set()
    for d in reversed(svc._decl):
        d.undeclare()
    svc.session.close()
    other.close()


def test_a_latest_subscription_skips_to_the_newest_sample_and_counts_the_skipped(probe):
    svc, other, gate = probe
    seen = {"latest": [], "all": []}

    def slow(kind):
        def h(m: OperatorForce) -> None:
            seen[kind].append(m.seq)
            gate.wait(30)  # the first sample blocks the handler while the rest arrive
        return h

    key_l, key_a = svc.keys.operator_force("left"), svc.keys.operator_force("right")
    svc.subscribe(key_l, OperatorForce, slow("latest"), latest=True, locked=False)
    svc.subscribe(key_a, OperatorForce, slow("all"), locked=False)
    n = 200
    for key, arm in ((key_l, "left"), (key_a, "right")):
        pub = other.declare_publisher(key)
        wait_for(lambda p=pub: p.matching_status.matching, 30, "the subscriber to match")
        for i in range(n):
            pub.put(msgspec.json.encode(OperatorForce(stamp_ns=i, seq=i, arm=arm, f=[0.0, 0.0, 0.0])))
    wait_for(lambda: seen["latest"] and seen["all"], 30, "both handlers to be busy with a first sample")
    gate.set()
    wait_for(lambda: seen["latest"][-1] == n - 1 and len(seen["all"]) == n, 30, "the newest sample")
    lat = seen["latest"]
    assert lat == sorted(set(lat)), "in order, none twice"
    assert len(lat) < n // 2, f"a handler that fell behind skips to the newest ({len(lat)} of {n} handled)"
    assert svc.counters["skipped/operator/left/force"] == n - len(lat), "each superseded sample, exactly"
    assert seen["all"] == list(range(n)), "a plain subscription delivers every sample, in order"
    assert "skipped/operator/right/force" not in svc.counters


def test_a_send_on_an_undeclared_publisher_is_quiet_only_while_stopping():
    """At shutdown the shell undeclares the publishers while a Zenoh callback may still be handling a message
    (the main job's Ctrl-C printed "ZError: Undeclared publisher" tracebacks from vtr and arm): a send then is
    dropped quietly. Not stopping, the same error is raised (a bug to see)."""
    port = free_port()
    g = msgspec.convert({"zenoh": {"connect": [], "listen": [f"tcp/127.0.0.1:{port}"]}}, GraphConfig)
    svc = Service("probe", g)
    try:
        pub = svc.publisher(svc.keys.operator_force("left"))
        pub.undeclare()
        with pytest.raises(zenoh.ZError):
            pub.send(OperatorForce, stamp_ns=0, arm="left", f=[0.0, 0.0, 0.0])
        svc.stop_event.set()
        m = pub.send(OperatorForce, stamp_ns=1, arm="left", f=[0.0, 0.0, 0.0])
        assert m.stamp_ns == 1
    finally:
        svc.session.close()


def test_a_latest_subscription_counts_every_reject_and_a_forged_seq_skips_nothing(probe):
    """Rejects on a latest-value input are all counted, not only those the handler reaches (the one-slot ring
    overwrote samples before they were decoded: 1918 of 4999 counted). More samples than the input's Zenoh FIFO
    holds (`LATEST_FIFO`) arrive while its handler is busy: none is lost uncounted. `skipped/*` counts superseded
    samples, so a forged seq (10^9) does not add a billion to it."""
    svc, other, gate = probe
    seen = []

    def slow(m: OperatorForce) -> None:
        seen.append(m.stamp_ns)  # (the stamps rise; one seq is forged)
        gate.wait(30)

    key = svc.keys.operator_force("left")
    svc.subscribe(key, OperatorForce, slow, latest=True, locked=False)
    pub = other.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_for(lambda: pub.matching_status.matching, 30, "the subscriber to match")
    pub.put(msgspec.json.encode(OperatorForce(stamp_ns=0, seq=0, arm="left", f=[0.0, 0.0, 0.0])))
    wait_for(lambda: seen == [0], 30, "the handler to be busy with the first sample")
    n_good, n_bad = 1, 0
    for i in range(1, 3 * LATEST_FIFO):
        if i % 3 == 2:
            pub.put(b"{}")
            n_bad += 1
        else:
            seq = 10**9 if i == 100 else i
            pub.put(msgspec.json.encode(OperatorForce(stamp_ns=i, seq=seq, arm="left", f=[0.0, 0.0, 0.0])))
            n_good += 1
    last = msgspec.json.encode(OperatorForce(stamp_ns=4000, seq=4000, arm="left", f=[0.0, 0.0, 0.0]))
    pub.put(last)
    n_good += 1
    gate.set()
    st = svc.inputs["operator/left/force"]
    wait_for(lambda: st.rejected + st.n == n_good + n_bad, 30, "every sample to be counted")
    wait_for(lambda: seen and seen[-1] == 4000, 30, "the newest sample")
    assert st.rejected == n_bad, f"{st.rejected} of {n_bad} rejects counted"
    assert st.n == n_good
    assert svc.counters.get("skipped/operator/left/force", 0) == n_good - len(seen)
    assert seen == sorted(set(seen)) and len(seen) < n_good // 2, "the handler skipped to the newest once free"


def test_joining_a_graph_waits_for_the_link_to_each_service_not_for_a_count_of_links():
    """`wait_direct_links` names the services' sessions (`service_zids`: each answers a read of its params) and waits
    for a direct link to each. It counted links, so any other peer (a tool's session, a test's observer) made up the
    count before a service's link was there, and the restarted sim started its clock while the recorder still took
    its states through the router: the fault table lost up to 100 `state/joints` at the recorder around a stopped
    sim. Here the service is a client of the router (it can never link directly) and another peer links at once."""
    from locoman.schemas.config import RouterConfig
    from locoman.shell.roster import service_zids, wait_direct_links
    from locoman.shell.session import router_config

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config(msgspec.convert({"listen": [ep]}, RouterConfig)))
    g = msgspec.convert({"zenoh": {"mode": "client", "connect": [ep]}}, GraphConfig)
    svc = Service("probe", g)
    peer = ZenohConfig(connect=[ep], listen=["tcp/127.0.0.1:0"])
    other = open_session(peer)  # not a service: no params
    joiner = open_session(peer)
    try:
        svc._start()  # its liveliness token and its params queryable
        wait_for(lambda: str(other.info.zid()) in {str(z) for z in joiner.info.peers_zid()}, 30,
                 "the other peer's link")
        assert service_zids(joiner, svc.keys) == {str(svc.session.info.zid())}, "the service's session, and only it"
        want, linked = wait_direct_links(joiner, [svc.keys], timeout_s=1.0)
        assert (want, linked) == (1, 0), "the other peer's link does not stand in for the service's"
    finally:
        svc.stop_event.set()  # (its diag thread publishes until then: ended before the session closes)
        svc._diag_thread.join(5)
        for d in reversed(svc._decl):
            d.undeclare()
        svc.session.close()
        for s in (joiner, other, router):
            s.close()


def test_the_graphs_sessions_and_its_router_send_the_configured_keep_alives():
    """Every link of a graph's sessions and of its router carries `zenoh.keep_alive` keep-alives per `lease_ms` when
    it carries nothing else (Zenoh's default is 4: a link that only keep-alives travel on, towards a process stalled
    over the lease less one interval, expires when it resumes; tests/test_fault_table.py's SIGSTOP sim)."""
    from locoman.schemas.config import RouterConfig
    from locoman.shell.session import router_config, zenoh_config

    z = ZenohConfig(lease_ms=3000, keep_alive=12)
    client = msgspec.structs.replace(z, mode="client")
    for c in (zenoh_config(z), zenoh_config(client), router_config(RouterConfig(), z)):
        tx = json.loads(c.get_json("transport/link/tx"))
        assert (tx["lease"], tx["keep_alive"]) == (3000, 12)
    default = router_config(RouterConfig()).get_json("transport/link/tx/keep_alive")
    assert json.loads(default) == ZenohConfig().keep_alive
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"keep_alive": 0}, ZenohConfig)


SHM_PEER = """
import json, os, sys, threading, zenoh
from locoman.schemas.config import ZenohConfig
from locoman.shell.session import zenoh_config
s = zenoh.open(zenoh_config(ZenohConfig(connect=[sys.argv[1]])))
pub = s.declare_publisher("probe/big", congestion_control=zenoh.CongestionControl.BLOCK)
matched = threading.Event()
listener = pub.declare_matching_listener(lambda st: st.matching and matched.set())
if pub.matching_status.matching:
    matched.set()
assert matched.wait(30), "the test's subscriber never matched"
for _ in range(20):
    pub.put(bytes(10_000))
names = (open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
print(json.dumps({"watchdogs": sorted(n for n in names if n.startswith("Watchdog")),
                  "shm_links": [t.is_shm for t in s.info.transports()]}), flush=True)
sys.stdin.readline()  # (held open until the test has its messages)
listener.undeclare()  # (a matching listener still declared holds the interpreter's exit)
s.close()
"""


def test_the_sessions_send_big_messages_as_bytes_not_through_zenohs_shared_memory():
    """Zenoh puts a message over 3 kB to a peer on the same host through shared memory by default. That starts its
    watchdog threads at SCHED_FIFO 1 in both processes (below and beside a control path that runs every thread at the
    graph's priority), and leaves `*.zenoh` files in /dev/shm. The graph's sessions turn it off
    (`zenoh.shared_memory`): no link of either process is a shared-memory one (with it on, every local link is), a
    10 kB message from another process arrives as plain bytes, and neither process starts a watchdog thread."""
    import subprocess
    import sys

    from locoman.schemas.config import RouterConfig
    from locoman.shell.session import router_config, zenoh_config

    port = free_port()
    router = zenoh.open(router_config(RouterConfig(listen=[f"tcp/127.0.0.1:{port}"])))
    sub_session = zenoh.open(zenoh_config(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"])))
    got: list[bool] = []
    sub = sub_session.declare_subscriber("probe/big", lambda s: got.append(s.payload.as_shm() is not None))
    try:
        peer = subprocess.Popen([sys.executable, "-c", SHM_PEER, f"tcp/127.0.0.1:{port}"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True)
        try:
            out = peer.stdout.readline()  # (after its 20 puts)
            wait_for(lambda: len(got) == 20, 30, lambda: f"the 20 big messages, have {len(got)}")
        finally:
            peer.communicate("done\n", timeout=30)
        assert peer.returncode == 0, out
        mine = [n for n in (open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
                if n.startswith("Watchdog")]
        theirs = json.loads(out)
        links = [t.is_shm for t in sub_session.info.transports()]
        assert links and theirs["shm_links"] and not any(links + theirs["shm_links"]), (links, theirs)
        assert not any(got), f"{sum(got)} of {len(got)} came through shared memory"
        assert theirs["watchdogs"] == [] and mine == [], (theirs, mine)
    finally:
        sub.undeclare()
        sub_session.close()
        router.close()
