"""The two-host graph (deploy/two-host), for real on loopback: the robot half (a router with mutual TLS,
user/password authentication and the access-control list of deploy/two-host/robot-router.json5, and the
robot's services as authenticated peers) and the operator half (a router that links to it over mutual TLS,
and ingest and panel as its clients), each started by its own launcher with `--host robot` / `--host
operator`, from the shipped graph files with paths, ports and passwords replaced, at RATE_HZ (below), and with
the few other changes said in `_two_host`. Certificates are made by deploy/two-host/make-certs.sh. The last three
tests cut the link between the hosts, drop 30 % of its packets (issue 12), and cut it while the operator sends
e-stops, on the same graph, after the forged puts. No sleeps: every "never arrives" is bounded by a later message
on the same path that does arrive
(Zenoh keeps the order of messages of one priority on a link)."""

from __future__ import annotations

import bisect
import contextlib
import json
import shutil
import subprocess
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import msgspec
import netns
import numpy as np
import pytest
import zenoh
from graphs import Collector, stamp_at, wait_for

from locoman.base.core import command_dt
from locoman.schemas.config import CONTROL_RATE_HZ, ZenohConfig, load_graph, merge
from locoman.schemas.graph import ROUTER
from locoman.schemas.keys import ARMS, DIAG, Keys, service_of_alive
from locoman.schemas.messages import (
    ArmCmd,
    ArmsCommand,
    BaseCommand,
    Diag,
    EStop,
    JointState,
    ModeState,
    OperatorForce,
    OperatorRaw,
    encode,
)
from locoman.shell.estop import latched
from locoman.shell.session import open_session
from locoman.sim.locomotion import TWIST_ACCEL_MAX, sway_range

HERE = Path(__file__).resolve().parent.parent / "deploy" / "two-host"
ROBOT_PW, OPERATOR_PW = "robot-test-pw", "operator-test-pw"
MARK = 987_654_321  # seq of every message the test sends, forged or legitimate
MARK_BYTES = b'"seq":%d' % MARK  # as msgspec encodes it (a float's digits could contain MARK itself)
BASE_D = 100.0  # [m/rad] VTR threshold d on the robot side: the arms' VTR is far below it, so W = 0
# [Hz] both halves' rate: one this 2-core machine holds with both halves, both routers and the test's observers on
# it (the shipped 1 kHz is not held here, issue 16: the sim ran at about half real time and the observers fell
# seconds behind, which made these tests slow and their windows wrong)
RATE_HZ = 250.0
ALIVE_S = 60.0  # launcher: wait for each service's liveliness (generous: a loaded 2-core machine starts slowly)


def _openssl_text(pem: Path) -> str:
    return subprocess.run(["openssl", "x509", "-in", str(pem), "-noout", "-text"], check=True, capture_output=True,
                          text=True).stdout


def make_certs(out: Path, *sans: str) -> Path:
    assert shutil.which("openssl"), "openssl is needed (apt-get install openssl)"
    subprocess.run(["bash", str(HERE / "make-certs.sh"), "-o", str(out), *sans], check=True, capture_output=True,
                   text=True)
    return out


def push_file(tmp: Path) -> str:
    """A recorded-operator file (ingest source = "file", looped): the left hand pushed 0.15 m forward for 1 s,
    then 0.15 m back for 1 s, so the base (which takes the push here) drives to and fro around its start (held
    forward, it reached the scene's wall 1.5 m ahead within the module's run, and the pelvis, pressed against
    it, never came to rest)."""
    p = tmp / "operator.jsonl"
    p.write_text("".join(json.dumps({"t": t, "arm": "left", "r": [x, 0.0, 0.0], "control_point": "ee"}) + "\n"
                         for t, x in ((0.0, 0.15), (1.0, -0.15), (2.0, 0.15))))
    return str(p)


class Marked:
    """Everything a session receives under `key` that carries MARK, or is on one of `also` (key, payload)."""

    def __init__(self, session: zenoh.Session, key: str, also: tuple[str, ...] = ()) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

        def cb(s: zenoh.Sample) -> None:
            k, b = str(s.key_expr), s.payload.to_bytes()
            if MARK_BYTES in b or k in also:
                with self.lock:
                    self.items.append((k, b))

        self.sub = session.declare_subscriber(key, cb)

    def keys(self) -> set[str]:
        with self.lock:
            return {k for k, _ in self.items}

    def clear(self) -> None:
        with self.lock:
            self.items.clear()


def _write_graph(path: Path, shipped: str, overrides: dict) -> Path:
    """The shipped graph file with `overrides` merged in, written as the JSON graph file the launcher reads."""
    raw = msgspec.toml.decode((HERE / shipped).read_bytes())
    path.write_bytes(msgspec.json.encode(merge(raw, overrides)))
    return path


def _put(s: zenoh.Session, key: str, payload: bytes) -> None:
    # One priority and congestion control for everything the test sends, so their order on a link is kept.
    s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK, express=True)


# Ports inside the namespaces (nothing else listens there)
ROBOT_TCP, ROBOT_TLS, OPERATOR_TCP, PANEL = 17447, 17448, 17557, 18080


def _acl_for_the_test(tmp: Path) -> Path:
    """robot-router.json5 with one change: the "robot" subject may also come over a unix socket, the way this
    test's robot-side observer (outside the namespaces) reaches the robot router. Everything else as shipped."""
    text = (HERE / "robot-router.json5").read_text()
    shipped = 'link_protocols: ["tcp"] }'
    assert text.count(shipped) == 1, "robot-router.json5's robot subject changed: update this test"
    p = tmp / "robot-router.json5"
    p.write_text(text.replace(shipped, 'link_protocols: ["tcp", "unixsock-stream"] }'))
    return p


@pytest.fixture(scope="module")
def two_host(tmp_path_factory):
    why = netns.missing()
    assert not why, f"the two-host test runs each half in a network namespace: {why}"
    tmp = tmp_path_factory.mktemp("two-host")
    with netns.Link("robot", "operator") as link:
        yield from _two_host(tmp, link)


def _two_host(tmp: Path, link: netns.Link):
    robot_ip = link.addr["robot"]
    certs = make_certs(tmp / "certs", f"IP:{robot_ip}")
    (tmp / "robot-router.users").write_text(f"robot:{ROBOT_PW}\noperator:{OPERATOR_PW}\n")
    (tmp / "robot-peers.users").write_text(f"robot:{ROBOT_PW}\n")
    (tmp / "operator-router.users").write_text(f"operator:{OPERATOR_PW}\n")
    robot_sock, operator_sock = f"unixsock-stream/{tmp}/robot.sock", f"unixsock-stream/{tmp}/operator.sock"
    push = push_file(tmp)
    tls = {"tls_root_ca": str(certs / "ca.pem")}
    robot_file = _write_graph(tmp / "robot.json", "robot.toml", {
        "zenoh": {"connect": [f"tcp/127.0.0.1:{ROBOT_TCP}"], "password": ROBOT_PW,
                  "users_file": str(tmp / "robot-peers.users")},
        "router": {"listen": [f"tcp/127.0.0.1:{ROBOT_TCP}", f"tls/{robot_ip}:{ROBOT_TLS}", robot_sock],
                   "config_file": str(_acl_for_the_test(tmp)), "users_file": str(tmp / "robot-router.users"),
                   **tls, "tls_certificate": str(certs / "robot-router.pem"),
                   "tls_private_key": str(certs / "robot-router.key")},
        # the recorder (on in robot.toml) is the slowest to start and is not needed here
        "launch": {"recorder": {"enabled": False}}, "alive_timeout_s": ALIVE_S, "rate_hz": RATE_HZ,
        # the base takes the whole push (W = 0: its VTR is far below d), so the link-cut test has motion to stop
        "vtr": {"thresholds": {a: {"d": [BASE_D] * 3, "delta": [0.04] * 3} for a in ARMS}},
    })
    operator_file = _write_graph(tmp / "operator.json", "operator.toml", {
        "zenoh": {"connect": [f"tcp/127.0.0.1:{OPERATOR_TCP}"], "password": OPERATOR_PW,
                  "connect_timeout_ms": int(ALIVE_S * 1000)},
        "router": {"listen": [f"tcp/127.0.0.1:{OPERATOR_TCP}", operator_sock],
                   "connect": [f"tls/{robot_ip}:{ROBOT_TLS}"],
                   "config_file": str(HERE / "operator-router.json5"),
                   "users_file": str(tmp / "operator-router.users"), "password": OPERATOR_PW,
                   **tls, "tls_certificate": str(certs / "operator-router.pem"),
                   "tls_private_key": str(certs / "operator-router.key")},
        "ingest": {"source": "file", "file": push, "loop": True},
        "panel": {"port": PANEL}, "alive_timeout_s": ALIVE_S, "rate_hz": RATE_HZ,
    })
    robot = netns.NetnsHalf(link, "robot", robot_file, "robot", tmp / "robot.log")
    operator = netns.NetnsHalf(link, "operator", operator_file, "operator", tmp / "operator.log")
    # The test's sessions, outside the namespaces, over the routers' unix sockets: a robot-side observer
    # (authenticated as "robot") and operator-side clients of the operator router.
    r_cfg = _client(robot_sock, "robot", ROBOT_PW)
    o_cfg = _client(operator_sock, "operator", OPERATOR_PW)
    sessions: list[zenoh.Session] = []
    try:
        robot.launch()
        r = _open_retrying(r_cfg, robot, sessions)
        robot.wait_up(r, ALIVE_S * len(robot.names))
        operator.launch()
        o = _open_retrying(o_cfg, operator, sessions)
        operator.wait_up(o, ALIVE_S * len(operator.names))
        # the operator side's services are seen on the robot side: the routers are linked
        wait_for(lambda: _alive(r, robot.keys) >= set(operator.names), ALIVE_S, "the operator half's services "
                 "on the robot side (the routers linked over TLS across the veth)")
        yield SimpleNamespace(robot=robot, operator=operator, r=r, o=o, keys=robot.keys,
                              certs=certs, tmp=tmp, link=link, robot_ip=robot_ip, r_cfg=r_cfg, o_cfg=o_cfg)
    finally:
        for s in sessions:
            s.close()
        operator.stop()
        robot.stop()


def _open_retrying(zc: ZenohConfig, half: netns.NetnsHalf, sessions: list) -> zenoh.Session:
    """A client session to a half's router (launched): the router makes its socket once it is up."""
    s = wait_for(lambda: half.check() or _try_open(zc), ALIVE_S, f"the {half.host} router's unix socket")
    sessions.append(s)
    return s


def _try_open(zc: ZenohConfig) -> zenoh.Session | None:
    try:
        return open_session(zc)
    except zenoh.ZError:
        return None


def _alive(s: zenoh.Session, keys: Keys) -> set[str]:
    return {service_of_alive(str(r.ok.key_expr)) for r in s.liveliness().get(keys.alive_all, timeout=2.0) if r.ok}


def _latching(half: netns.NetnsHalf) -> set[str]:
    """The services of a half that hold an e-stop latch: all but its router."""
    return set(half.names) - {ROUTER}


def _robot_side_clears(obs, k: Keys) -> None:
    """The robot side's clear, on `estop` (the key only it may put on)."""
    _put(obs.r, k.estop, encode(EStop(engaged=False, source="test", reason="robot side clears", seq=MARK)))


def _wait_cleared(obs, k: Keys, robot_side: set[str], operator_side: set[str] | frozenset[str] = frozenset()) -> None:
    """Until none of `robot_side` (asked on the robot side) nor of `operator_side` (on the operator side) is latched."""
    wait_for(lambda: not (latched(obs.r, k) & robot_side) and not (operator_side and latched(obs.o, k) & operator_side),
             20, lambda: f"the robot side's clear clearing every service (latched: robot side {latched(obs.r, k)}"
             + (f", operator side {latched(obs.o, k)})" if operator_side else ")"))


def test_the_shipped_halves_agree_and_place_every_service_once():
    r, o = load_graph(HERE / "robot.toml"), load_graph(HERE / "operator.toml")
    assert (r.robot, r.clock, r.rate_hz) == (o.robot, o.clock, o.rate_hz) == ("centauro", "realtime", CONTROL_RATE_HZ)
    # the same placement in both files; each host runs a router of its own
    place = {n: p.host for n, p in r.launch.items() if n != "router"}
    assert place == {n: p.host for n, p in o.launch.items() if n != "router"}
    assert (r.launch["router"].host, o.launch["router"].host) == ("robot", "operator")
    assert r.operator_clears_estop is o.operator_clears_estop is False  # only the robot host clears the e-stop
    assert {h for n, h in place.items()} == {"robot", "operator"}
    assert r.zenoh.mode == "peer" and r.zenoh.user == "robot" and r.zenoh.users_file
    assert o.zenoh.mode == "client" and o.zenoh.user == o.router.user == "operator"
    assert r.router.tls_mtls and o.router.tls_mtls and o.router.connect[0].startswith("tls/")
    assert all(ep.startswith(("tcp/127.0.0.1:", "tls/")) for ep in r.router.listen)


def test_certificates_are_x509_v3_with_subject_alt_names(two_host):
    server = _openssl_text(two_host.certs / "robot-router.pem")
    client = _openssl_text(two_host.certs / "operator-router.pem")
    for text in (server, client, _openssl_text(two_host.certs / "ca.pem")):
        assert "Version: 3 (0x2)" in text
    assert "DNS:localhost, IP Address:127.0.0.1" in server and "TLS Web Server Authentication" in server
    assert "CN = locoman-operator" in client and "TLS Web Client Authentication" in client


@contextlib.contextmanager
def _observers(t):
    """Sessions of their own for a test's subscribers (robot side, operator side), closed after it. On the module's
    sessions, whose subscriptions and liveliness subscribers come and go, the robot router was seen delivering
    one key's payloads to another key's subscriber (zenoh 1.10.2, a client over the unix socket, the ACL on:
    "Received Data for unknown expr_id"; cmd/arm/left's subscriber got operator/left/force, state/joints' got
    cmd/base): a test of the graph, not of that."""
    r, o = open_session(t.r_cfg), open_session(t.o_cfg)
    try:
        yield SimpleNamespace(r=r, o=o)
    finally:
        r.close()
        o.close()


def test_operator_force_reaches_the_robot_arm(two_host):
    """Ingest runs only on the operator host; its force crosses both routers and moves the robot's arm."""
    with _observers(two_host) as obs:
        _force_reaches_the_robot_arm(SimpleNamespace(**(vars(two_host) | {"r": obs.r, "o": obs.o})))


def _force_reaches_the_robot_arm(t) -> None:
    assert "ingest" in t.operator.names and "ingest" not in t.robot.names
    force = Collector(t.r, t.keys.operator_force("left"), OperatorForce)
    arm = Collector(t.r, t.keys.cmd_arm, ArmsCommand, arm="left")
    wait_for(lambda: any(np.linalg.norm(a.f_in) > 1.0 for a in arm.snapshot()), 60,
             "cmd/arm with a nonzero operator force f_in for the left arm on the robot side")
    wait_for(lambda: any(np.linalg.norm(m.f) > 1.0 for m in force.snapshot()), 20,
             "the operator's force (operator/left/force) on the robot side")
    # the operator side's own telemetry (recorded on the robot side) gets through too
    mode = Collector(t.r, t.keys.mode, ModeState)
    wait_for(lambda: len(mode) > 0, 20, "the ingest's mode (10 Hz) on the robot side")
    # and the robot's state reaches the operator side (the operator router's clients receive everything)
    state = Collector(t.o, t.keys.state_joints, JointState)
    wait_for(lambda: len(state) > 0, 20, "state/joints on the operator side")
    # and so do the view mirrors the operator-side panel shows, both ways: the robot's state, the ingest's force
    views = [Collector(t.o, t.keys.view(t.keys.state_joints), JointState),
             Collector(t.r, t.keys.view(t.keys.operator_force("left")), OperatorForce)]
    wait_for(lambda: all(len(c) > 0 for c in views), 20, "@view/state/joints on the operator side and "
             "@view/operator/left/force on the robot side")
    for c in (force, arm, mode, state, *views):
        c.sub.undeclare()


def test_operator_side_cannot_write_commands_state_or_params_but_can_write_operator_keys(two_host):
    """Forged commands, state and a params put from an operator-side client are dropped by the robot router's
    access control; operator input and the e-stop from the same client, sent right after, arrive."""
    with _observers(two_host) as obs:
        _forged_puts_are_dropped(two_host, obs)


def _forged_puts_are_dropped(t, obs) -> None:
    k = t.keys
    seen = Marked(obs.r, f"{k.prefix}/**", also=(k.params("vtr"),))  # what the robot side receives
    seen_view = Marked(obs.r, f"{k.prefix}/@view/**")
    seen_copy = Marked(obs.r, f"{k.prefix}/@op/**")  # (the sim's own copies carry no MARK)
    carried = Marked(obs.o, k.cmd_base)  # what the operator router carries to its own clients (not t.o: it puts)

    def legit(reason: str) -> None:
        raw = OperatorRaw(stamp_ns=0, seq=MARK, r=[0.0, 0.0, 0.0], tracking=False)  # not tracking: moves nothing
        _put(t.o, k.operator_raw("left"), encode(raw))
        # the operator's e-stop, a clear (refused here: robot.toml has operator_clears_estop = false; a no-op)
        _put(t.o, k.estop_operator, encode(EStop(engaged=False, source="test", reason=reason, seq=MARK)))
        # the view mirror of the ingest's force (what the ingest on this side mirrors; a zero force)
        _put(t.o, view_force, encode(OperatorForce(stamp_ns=0, seq=MARK, arm="left", f=[0.0, 0.0, 0.0])))

    # Legitimate puts first, until they arrive: from then on the routes operator -> robot exist.
    view_force = k.view(k.operator_force("left"))
    wait_for(lambda: (legit("warm-up"), k.estop_operator in seen.keys() and view_force in seen_view.keys())[1], 30,
             "a legitimate operator put and view mirror on the robot side", poll=0.05)
    seen.clear()
    seen_view.clear()
    forged = {
        k.cmd_base: encode(BaseCommand(stamp_ns=MARK, seq=MARK, v=[0.3, 0.0, 0.0])),
        k.cmd_arm: encode(ArmsCommand(stamp_ns=MARK, seq=MARK, arms={"left": ArmCmd(q_ref=[], qd_ref=[])})),
        k.state_joints: encode(JointState(stamp_ns=MARK, seq=MARK, names=[], q=[], dq=[], pelvis_pos=[0.0] * 3,
                                          pelvis_quat=[1.0, 0.0, 0.0, 0.0], pelvis_lin_vel=[0.0] * 3,
                                          pelvis_ang_vel=[0.0] * 3)),
        k.vtr: b'{"stamp_ns":%d,"seq":%d}' % (MARK, MARK),
        # a params change by put (no reply): only queries may change params from the operator side
        # the robot side's e-stop key, which clears it (a clear: a no-op were it to arrive)
        k.estop: encode(EStop(engaged=False, source="test", reason="forged", seq=MARK)),
        k.params("vtr"): msgspec.json.encode({"ellipsoid_every": MARK % 1000}),
    }
    # the robot's view mirrors too: they would show the operator's panel a robot state that is not the robot's
    forged |= {k.view(key): forged[key] for key in (k.cmd_base, k.state_joints, k.vtr)}
    # The state's operator-rate copy, which the operator-side ingest takes: no operator put on @op/** is
    # legitimate, so none shows its route is up, and a first put on a key the operator never put on came behind
    # the legitimate ones sent after it (seen with the ACL letting it through). So it is sent with every
    # legitimate round below, and the rounds go on until the legitimate ones have come back twice.
    copy_key, copy_forged = k.operator_copy(k.state_joints), forged[k.state_joints]
    for key, payload in forged.items():
        _put(t.o, key, payload)

    # (sent again until they arrive, as in the warm-up: all of them after every forged put)
    def round_trip(n: int) -> None:
        def sent() -> bool:
            _put(t.o, copy_key, copy_forged)
            legit(f"after the forged puts ({n})")
            return {k.operator_raw("left"), k.estop_operator} <= seen.keys() and view_force in seen_view.keys()

        wait_for(sent, 30, lambda: "the legitimate operator/left/raw, estop and view force sent after the forged "
                 f"puts (the robot side saw {sorted(seen.keys())} and the views {sorted(seen_view.keys())})",
                 poll=0.05)

    round_trip(1)
    got, got_view = seen.keys(), seen_view.keys()
    seen.clear()
    seen_view.clear()
    round_trip(2)
    # Sent before them from the same session on the same links, the forged ones would have arrived first.
    assert got == {k.operator_raw("left"), k.estop_operator}, f"forged puts reached the robot side: {got}"
    assert got_view == {view_force}, f"forged view mirrors reached the robot side: {got_view}"
    assert not seen_copy.keys(), f"a forged operator-rate copy reached the robot side: {seen_copy.keys()}"
    # They were sent: the operator router carried the forged command to its own clients.
    wait_for(lambda: k.cmd_base in carried.keys(), 10, "the forged cmd/base on the operator side")
    # And the params put changed nothing.
    reply = wait_for(lambda: list(t.o.get(k.params("vtr"), timeout=5.0)), 10, "a params/vtr reply", poll=0.05)
    assert msgspec.json.decode(reply[0].ok.payload.to_bytes())["ellipsoid_every"] != MARK % 1000
    for m in (seen, seen_view, seen_copy, carried):
        m.sub.undeclare()


def test_the_operator_engages_the_estop_and_only_the_robot_side_clears_it(two_host):
    """robot.toml has operator_clears_estop = false: the operator side's e-stop (estop/operator) latches the
    robot's services, its clear is refused by each of them (counted in diag, and they stay latched), and the
    robot side's clear (estop) clears them."""
    t, k = two_host, two_host.keys
    robot_side = _latching(t.robot)
    assert t.robot.graph.operator_clears_estop is False
    with _observers(t) as obs:
        diag = Collector(obs.r, k.key(DIAG), Diag)

        def refused_since(i: int) -> dict[str, float]:  # each robot service's count, in its newest diag after i
            return {d.service: d.counters.get("estop_clears_refused", 0.0) for d in diag.snapshot()[i:]
                    if d.service in robot_side}

        def operator_estop(engaged: bool) -> None:
            _put(t.o, k.estop_operator, encode(EStop(engaged=engaged, source="test", reason="operator", seq=MARK)))

        try:
            operator_estop(True)
            wait_for(lambda: latched(obs.r, k) >= robot_side, 20,
                     lambda: f"the robot's services latched by the operator's e-stop ({latched(obs.r, k)})")
            i = len(diag)
            before = wait_for(lambda: (c := refused_since(i)).keys() >= robot_side and c, 10,
                              "a diag of each robot service after the latch")
            operator_estop(False)
            wait_for(lambda: all(refused_since(i)[s] > before[s] for s in robot_side), 10,
                     lambda: f"each robot service refusing the operator's clear ({refused_since(i)}, before {before})")
            assert latched(obs.r, k) >= robot_side, "an operator clear cleared a robot service's e-stop"
        finally:
            _robot_side_clears(obs, k)
        _wait_cleared(obs, k, robot_side)
        diag.sub.undeclare()


def test_operator_side_can_read_and_change_params_by_query(two_host):
    t = two_host
    key = t.keys.params("vtr")
    replies = wait_for(lambda: list(t.o.get(key, timeout=5.0)), 20, "a reply from params/vtr to the operator side",
                       poll=0.05)
    cur = msgspec.json.decode(replies[0].ok.payload.to_bytes())
    new = 3 if cur["ellipsoid_every"] != 3 else 4
    r = list(t.o.get(key, payload=msgspec.json.encode({"ellipsoid_every": new}), timeout=5.0))
    assert r and r[0].ok is not None, r and r[0].err.payload.to_string()
    assert msgspec.json.decode(r[0].ok.payload.to_bytes())["ellipsoid_every"] == new
    # the robot's own params are not the operator's: the query is denied (no reply), nothing changes
    for svc, change in (("arm", {"input_timeout_s": 0.05}), ("sim", {"base_v_max": 0.5})):
        r = list(t.o.get(t.keys.params(svc), payload=msgspec.json.encode(change), timeout=2.0))
        assert not [x for x in r if x.ok is not None], f"the operator side changed params/{svc}"


def _client(endpoint: str, user: str = "", password: str = "", **tls) -> ZenohConfig:
    return ZenohConfig(mode="client", connect=[endpoint], user=user, password=password, connect_timeout_ms=0, **tls)


# Run inside a namespace: opens a session for each ZenohConfig (JSON list in argv[1]); prints, per config,
# "ok" or "refused".
_OPEN_EACH = """
import sys, msgspec, zenoh
from locoman.base.core import command_dt
from locoman.schemas.config import ZenohConfig
from locoman.shell.session import open_session
out = []
for zc in msgspec.json.decode(sys.argv[1], type=list[ZenohConfig]):
    try:
        open_session(zc).close()
        out.append("ok")
    except zenoh.ZError:
        out.append("refused")
print("RESULT", msgspec.json.encode(out).decode())
"""


def _open_each(link: netns.Link, side: str, configs: list[ZenohConfig]) -> list[str]:
    out = link.python(side, _OPEN_EACH, msgspec.json.encode(configs).decode())
    return msgspec.json.decode(out.rsplit("RESULT ", 1)[-1])  # (zenoh may log to stdout before it)


def test_wrong_credentials_and_foreign_certificates_are_refused(two_host, tmp_path):
    """Each client opens where such a client would be: robot_tcp from the robot host, operator_tcp from the
    operator host, the robot router's TLS endpoint from the operator host, across the veth."""
    c = two_host.certs
    robot_tcp, operator_tcp = f"tcp/127.0.0.1:{ROBOT_TCP}", f"tcp/127.0.0.1:{OPERATOR_TCP}"
    robot_tls = f"tls/{two_host.robot_ip}:{ROBOT_TLS}"
    mtls = {"tls_root_ca": str(c / "ca.pem"), "tls_certificate": str(c / "operator-router.pem"),
            "tls_private_key": str(c / "operator-router.key"), "tls_mtls": True}
    other = make_certs(tmp_path / "other-ca", f"IP:{two_host.robot_ip}")  # from a CA the robot router does not trust
    foreign = dict(mtls, tls_certificate=str(other / "operator-router.pem"),
                   tls_private_key=str(other / "operator-router.key"))
    no_cert = {"tls_root_ca": str(c / "ca.pem")}
    on_robot = [
        _client(robot_tcp, "robot", "wrong"),
        _client(robot_tcp, "operator", "wrong"),
        _client(robot_tcp, "intruder", ROBOT_PW),
        _client(robot_tcp),  # no credentials
    ]
    on_operator = [
        _client(operator_tcp, "operator", "wrong"),
        _client(operator_tcp),
        _client(robot_tls, "operator", "wrong", **mtls),
        _client(robot_tls, "operator", OPERATOR_PW, **no_cert),  # mutual TLS: no client certificate
        _client(robot_tls, "operator", OPERATOR_PW, **foreign),
    ]
    # The same endpoints open with the right credentials and certificate (so the refusals above are theirs).
    good_robot = [_client(robot_tcp, "robot", ROBOT_PW)]
    good_operator = [_client(operator_tcp, "operator", OPERATOR_PW),
                     _client(robot_tls, "operator", OPERATOR_PW, **mtls)]
    assert _open_each(two_host.link, "robot", on_robot + good_robot) == ["refused"] * len(on_robot) + ["ok"]
    assert _open_each(two_host.link, "operator", on_operator + good_operator) == \
        ["refused"] * len(on_operator) + ["ok"] * 2


# ---- the link between the hosts cut, and lossy ------------------------------------------------------------
class Timed:
    """Every message on `key` with its arrival time [s, time.monotonic] (the last KEEP_S, and all since `hold`),
    decoded as `tp` when read: the callback only keeps the bytes, since a slow subscriber holds up the router,
    which then closes its link. Samples whose key is not `key`, or whose payload is not a `tp`, are counted in
    `misrouted` and not kept (seen on a client session whose subscriptions on other keys had come and gone: zenoh
    logged "Received Data for unknown expr_id" and delivered cmd/base payloads to a state/joints subscriber, under
    its key)."""

    KEEP_S = 30.0

    def __init__(self, session: zenoh.Session, key: str, tp: type) -> None:
        self.raw: list[tuple[float, bytes]] = []
        self.done: list[tuple[float, object]] = []
        self.misrouted = 0
        self.floor: float | None = None  # kept from here on, however old (`hold`)
        self.lock = threading.Lock()
        self.dec = msgspec.json.Decoder(tp)

        def cb(s: zenoh.Sample) -> None:
            b = s.payload.to_bytes()
            ok = str(s.key_expr) == key
            with self.lock:
                if ok:
                    self.raw.append((time.monotonic(), b))
                else:
                    self.misrouted += 1

        self.sub = session.declare_subscriber(key, cb)

    def _decoded(self) -> list[tuple[float, object]]:
        with self.lock:
            new, self.raw = self.raw, []
        for t, b in new:
            try:
                self.done.append((t, self.dec.decode(b)))
            except msgspec.ValidationError:  # another stream's payload under this key (see the class doc)
                self.misrouted += 1
        old = time.monotonic() - self.KEEP_S
        if self.floor is not None:
            old = min(old, self.floor)
        del self.done[:bisect.bisect_left(self.done, old, key=lambda x: x[0])]
        return self.done

    def hold(self, t0: float) -> None:
        """Keep every message that arrives from `t0` on [s, time.monotonic] until the next `hold`, however long
        a test takes to read them (a test on a loaded machine was seen reading its window after KEEP_S)."""
        self._decoded()
        self.floor = t0

    def since(self, t0: float) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self._decoded() if t >= t0]

    def last(self) -> tuple[float, object] | None:
        d = self._decoded()
        return d[-1] if d else None


@pytest.fixture(scope="module")
def robot_streams(two_host):
    """The robot side's state/joints, cmd/base and left operator force, seen by a robot-side observer of their
    own (see _observers): declared once for the tests that watch them (not declared and undeclared per test: see
    Timed)."""
    k = two_host.keys
    s, o = open_session(two_host.r_cfg), open_session(two_host.o_cfg)
    ts = SimpleNamespace(state=Timed(s, k.state_joints, JointState), cmd=Timed(s, k.cmd_base, BaseCommand),
                         force=Timed(s, k.operator_force("left"), OperatorForce),
                         diag=Collector(o, k.key(DIAG), Diag))  # (the operator router's clients get every diag)
    yield ts
    s.close()
    o.close()


def _hold(streams, t0: float) -> None:
    for s in (streams.state, streams.cmd, streams.force):
        s.hold(t0)


def _planar(v) -> float:
    return float(np.hypot(v[0], v[1]))


MOVING = 0.05  # [m/s] the base is "moving" above this planar speed (the push drives it at v_max)
AT_REST = 0.01  # [m/s] the pelvis "at rest" below this planar speed (the sim's wheel contacts jitter ~1e-3)
SLACK_S = 0.05  # [s] of sim time: a few ticks of transport and scheduling
# [s] of sim time: how soon after a cut link cmd/base must be zero (issue 12), what robot.toml's base.input_timeout_s
# is chosen for: 0.04 s until the input is stale + 0.1 s ramp down from v_max leaves the last input's age 10 ms
LINK_CUT_STOP_S = 0.150


def _stop_bound(g) -> float:
    """How soon cmd/base must be zero after its operator input stops [s of sim time], from the graph's own safety
    parameters: the input goes stale after base.input_timeout_s, then the base ramps down from v_max at a_max.
    (With robot.toml's 0.04 s: 0.04 + 0.4 / 4 s + slack; the issue's 150 ms, LINK_CUT_STOP_S, is asserted too.)"""
    ramp = max(v / a for v, a in zip(g.base.v_max[:2], g.base.a_max[:2], strict=True) if a > 0)
    return g.base.input_timeout_s + ramp + SLACK_S


def _rest_bound(g) -> float:
    """How soon the robot's drives must have stopped after its operator input stops [s of sim time]: cmd/base's
    bound, and the drives realising that stop no faster than their own slew limit (the sim's `base_a_max`; on
    wheels the locomotion layer's TWIST_ACCEL_MAX too: 0.4 / 3 s, not 0.4 / 4)."""
    drive = min(g.sim.base_a_max, TWIST_ACCEL_MAX if g.sim.base == "wheels" else np.inf)
    lag = max(v / min(a, drive) - v / a for v, a in zip(g.base.v_max[:2], g.base.a_max[:2], strict=True) if a > 0)
    return _stop_bound(g) + lag


def _sway_bound(g) -> float:
    """How far the pelvis may still move once the drives have stopped [m]: on wheels the body rocks on its legs
    after the stop, a change of speed of at most v_max (`sway_range`: 0.051 m at v_max 0.4 m/s). The ideal base has
    no legs under it: AT_REST for the slack.

    Measured (the sim alone, a 0.4 m/s stop at a_max 4 m/s^2 after 0.1 s of stale input, 500 Hz): the pelvis
    rocks back at up to 0.115 m/s, its position over a range of 15 mm, and stays under AT_REST only 1.2 s after
    the cut; its speed first dips under AT_REST at the rocking's first turn, 80 ms after cmd/base is zero."""
    v = max(g.base.v_max[:2])
    return sway_range(v) if g.sim.base == "wheels" else AT_REST * SLACK_S


def _wait_moving(streams, timeout: float = 60.0) -> None:
    """Until the base drives (robot-side state and cmd/base); on a timeout, the services' newest diag says why."""
    state, cmd = streams.state, streams.cmd

    def moving() -> bool:
        s, c = state.last(), cmd.last()
        return bool(s and c and _planar(s[1].pelvis_lin_vel) > MOVING and _planar(c[1].v) > MOVING)
    try:
        wait_for(moving, timeout, "the base driven by the operator's push (robot-side state and cmd/base)")
    except AssertionError as e:
        newest = {d.service: d for d in streams.diag.snapshot()}
        why = "\n".join(f"  {n}: rejected {({k: v for k, v in d.rejected.items() if v})} counters "
                        f"{({k: v for k, v in d.counters.items() if k != 'cpu_pct'})} last error {d.last_error!r}"
                        for n, d in sorted(newest.items()) if n != "panel")
        raise AssertionError(f"{e}\nthe newest diag of each service:\n{why}") from None


def _at_rest_from(items: list[tuple[float, object]], speed) -> tuple[float, object] | None:
    """The first item from which every later one has speed(item) below AT_REST (None if the last one has not)."""
    i = len(items)
    while i > 0 and speed(items[i - 1][1]) < AT_REST:
        i -= 1
    return items[i] if i < len(items) else None


def _stop_after(state: Timed, cmd: Timed, t0: float, hold_s: float) -> dict:
    """Watch the robot side from t0 for hold_s [s, wall]: when cmd/base went to zero for good, when the state
    first came to rest, and the fastest the pelvis moved after that (its rebound)."""
    wait_for(lambda: time.monotonic() > t0 + hold_s, hold_s + 1, "the end of the watch", poll=0.05)
    st, cm = state.since(t0), cmd.since(t0)
    assert st and cm, f"the robot side went silent after the fault ({len(st)} states, {len(cm)} cmd/base)"
    c = _at_rest_from(cm, lambda m: _planar(m.v) / AT_REST)  # cmd/base: exactly zero (below AT_REST * AT_REST)
    i = next((i for i, (_, m) in enumerate(st) if _planar(m.pelvis_lin_vel) < AT_REST), None)
    s = st[i] if i is not None else None
    rebound = max((_planar(m.pelvis_lin_vel) for _, m in st[i:]), default=0.0) if i is not None else None
    # the fault in the sim's own time (`stamp_at`; the hosts share the clock), not the first state to arrive here
    stamp0 = stamp_at((m for _, m in state.since(t0 - 1.0)), int(t0 * 1e9))
    stamp0 = st[0][1].stamp_ns if stamp0 is None else stamp0
    return {"state": s, "cmd": c, "stamp0": stamp0, "rebound": rebound, "states": [m for _, m in st]}


def _profile(state: Timed, cmd: Timed, t0: float, every_ns: int = 20_000_000) -> str:
    """The planar speeds of the robot-side state and cmd/base after t0, every 20 ms of sim time [m/s]."""
    def row(items, speed):
        out, nxt = [], None
        for _, m in items:
            if nxt is None or m.stamp_ns >= nxt:
                out.append(f"{m.stamp_ns / 1e9:.2f}:{speed(m):.3f}")
                nxt = m.stamp_ns + every_ns
        return " ".join(out)
    return (f"state {row(state.since(t0), lambda m: _planar(m.pelvis_lin_vel))}\n"
            f"cmd/base {row(cmd.since(t0), lambda m: _planar(m.v))}")


def test_link_cut_stops_the_robot_and_motion_resumes_only_on_fresh_input_ramping_from_rest(two_host, robot_streams):
    """`ip link set <veth> down` between the hosts while the operator's push drives the base: the robot side
    (its sim state and cmd/base) comes to rest within the bound its safety parameters give (in sim time: the
    robot's clock), cmd/base stays zero while the link is down, and when the link comes back (within the routers'
    lease: the same TCP link resumes) moves again only on operator input stamped after the cut, with cmd/base
    ramping from rest at most a_max dt per command.

    "At rest": cmd/base exactly zero; the pelvis no longer travelling: from the drives' bound on it stays within
    the range its rocking on the legs can span (_sway_bound). Its speed is not bounded, only printed: it rocks
    back at 0.07-0.18 m/s, lightly damped, and its first dip under AT_REST is a turn of that rocking, which a
    sample or a sideways component can miss (a CI run saw it at the second turn, 200 ms later)."""
    t, g = two_host, two_host.robot.graph
    state, cmd, force = robot_streams.state, robot_streams.cmd, robot_streams.force
    _wait_moving(robot_streams)
    _hold(robot_streams, time.monotonic())
    bound, rest_bound = _stop_bound(g), _rest_bound(g)
    cut_s = 1.0  # < the routers' lease (zenoh.lease_ms, 2 s): the link resumes rather than reopens
    t.link.down()
    t_cut = time.monotonic()
    try:
        stop = _stop_after(state, cmd, t_cut, cut_s)
    finally:
        t.link.up()
    t_up = time.monotonic()
    assert stop["state"] is not None and stop["cmd"] is not None, (
        f"the robot side was not at rest {cut_s} s after the cut: {_profile(state, cmd, t_cut)}")
    (ts, ms), (tc, mc) = stop["state"], stop["cmd"]
    cmd_s, state_s = (mc.stamp_ns - stop["stamp0"]) / 1e9, (ms.stamp_ns - stop["stamp0"]) / 1e9
    print(f"\nlink cut: cmd/base zero {1e3 * cmd_s:.0f} ms, pelvis at rest {1e3 * state_s:.0f} ms of sim time after "
          f"the cut ({1e3 * (tc - t_cut):.0f} / {1e3 * (ts - t_cut):.0f} ms of wall time); bounds {1e3 * bound:.0f} / "
          f"{1e3 * rest_bound:.0f} ms; pelvis rebound after it up to {stop['rebound']:.3f} m/s")
    assert cmd_s <= bound, f"cmd/base came to zero {1e3 * cmd_s:.0f} ms after the cut (bound {1e3 * bound:.0f})"
    assert bound - SLACK_S <= LINK_CUT_STOP_S, (
        f"robot.toml's input timeout and ramp ({1e3 * (bound - SLACK_S):.0f} ms) leave no room in "
        f"{1e3 * LINK_CUT_STOP_S:.0f} ms")
    assert cmd_s <= LINK_CUT_STOP_S, f"cmd/base came to zero {1e3 * cmd_s:.0f} ms after the cut (issue 12: 150 ms)"
    rest_ns = stop["stamp0"] + int(rest_bound * 1e9)
    rocking = np.array([m.pelvis_pos[:2] for m in stop["states"] if m.stamp_ns >= rest_ns])
    assert len(rocking), f"no state {1e3 * rest_bound:.0f} ms of sim time after the cut: {_profile(state, cmd, t_cut)}"
    span, sway = float(np.hypot(*(rocking.max(0) - rocking.min(0)))), _sway_bound(g)
    print(f"the pelvis from {1e3 * rest_bound:.0f} ms on: within {1e3 * span:.1f} mm (bound {1e3 * sway:.1f})")
    assert span <= sway, (f"the pelvis moved {1e3 * span:.1f} mm after the drives' bound ({1e3 * rest_bound:.0f} ms "
                          f"after the cut), more than its rocking spans ({1e3 * sway:.1f}):\n"
                          f"{_profile(state, cmd, t_cut)}")
    _wait_moving(robot_streams, 30.0)
    after = cmd.since(tc)  # from the stop on
    first = next(i for i, (a, m) in enumerate(after) if a >= t_up and _planar(m.v) > 0.0)
    print(f"link up: moving again {1e3 * (after[first][0] - t_up):.0f} ms after `ip link set up`, "
          f"{first} zero cmd/base since the stop")
    _resumes_on_fresh_input_from_rest(g, after[first - 1:], force.since(t_up), stop["stamp0"])


def _resumes_on_fresh_input_from_rest(g, cmds: list, forces: list, stamp_fault: int) -> None:
    """The first nonzero cmd/base (cmds[1], after the zero one cmds[0]) derives from an operator force stamped
    after the fault (+ the input timeout, so nothing from before it), and cmd/base ramps from zero."""
    c0 = cmds[1][1]
    lo, hi = _Forces([m for _, m in forces]).stamps(c0.origin_ns)
    assert lo is not None, "the first command after the fault derives from no operator force received after it"
    # (a force this observer missed has a stamp between its seen neighbours' [lo, hi]: old only if even hi is.
    # One run failed on lo alone, lo = the fault + exactly the input timeout: most likely a force ingest made of a
    # state the robot router had queued during the cut, next to a fresh one this observer missed, since the base,
    # its tick about 1 s past the fault by then, takes no force that old)
    assert hi > stamp_fault + int(g.base.input_timeout_s * 1e9), (
        f"the base moved again on operator input stamped {lo / 1e9:.3f}"
        f"{'' if lo == hi else f'..{hi / 1e9:.3f}'} s, from before the fault ({stamp_fault / 1e9:.3f} s)")
    assert _planar(cmds[0][1].v) == 0.0
    _ramps(g, [m for _, m in cmds[:200]])


def _ramps(g, cmds: list) -> None:
    """cmd/base changes by at most a_max times the sim time each command stands for (base.core.command_dt)."""
    prev_v, prev_k = np.asarray(cmds[0].v), cmds[0].stamp_ns
    a_max = np.asarray(g.base.a_max)
    for m in cmds[1:]:
        lim = a_max * command_dt(m.stamp_ns, prev_k, g.dt, g.sim.cmd_timeout_s) * (1 + 1e-9)
        step = np.abs(np.asarray(m.v) - prev_v)
        assert (step <= lim).all(), f"cmd/base stepped {step} m/s at {m.stamp_ns / 1e9:.3f} s (limit {lim})"
        prev_v, prev_k = np.asarray(m.v), m.stamp_ns


class _Forces:
    """The operator forces this observer saw, by t_pub_ns. One publisher (ingest) sends them in stamp order, so a
    force the base took that this observer missed (a robot-side client at normal priority beside the control
    path at SCHED_FIFO: seen once in a full CI run) has a stamp between those of its seen neighbours."""

    def __init__(self, forces: list) -> None:
        by = sorted((m.t_pub_ns, m.stamp_ns) for m in forces)
        self.t_pub, self.stamp = [t for t, _ in by], [s for _, s in by]
        self.missed = 0

    def stamps(self, t_pub_ns: int) -> tuple[int | None, int | None]:
        """(lowest, highest) stamp the force published at t_pub_ns can have [ns]: its own if seen; None beyond
        the forces seen."""
        i = bisect.bisect_left(self.t_pub, t_pub_ns)
        if i < len(self.t_pub) and self.t_pub[i] == t_pub_ns:
            return self.stamp[i], self.stamp[i]
        self.missed += 1
        if i == 0 or i == len(self.t_pub):
            return None, None
        return self.stamp[i - 1], self.stamp[i]


def test_a_lossy_link_never_moves_the_robot_on_stale_input_and_it_stops_in_time(two_host, robot_streams):
    """30 % of the packets each way dropped (independently; see tests/netns.py) for a few seconds while the
    operator's push drives the base. Every cmd/base built on operator input is built on fresh input (within
    base.input_timeout_s of its tick; on a force this observer missed, as far as the stamps of the forces it saw
    around it tell, and at most half the commands on forces are); every one built on none only slows down, and
    reaches zero within the stop bound of the last fresh input's stamp unless fresh input comes back first (and
    within the issue's 150 ms); cmd/base ramps within a_max throughout; after the loss ends, the base drives again."""
    t, g = two_host, two_host.robot.graph
    state, cmd, force = robot_streams.state, robot_streams.cmd, robot_streams.force
    _wait_moving(robot_streams)
    _hold(robot_streams, time.monotonic() - 1.0)
    loss_s, bound, timeout_ns = 3.0, _stop_bound(g), int(g.base.input_timeout_s * 1e9)
    t.link.loss(30)
    t0 = time.monotonic()
    try:
        wait_for(lambda: time.monotonic() > t0 + loss_s, loss_s + 1, "the end of the loss", poll=0.05)
    finally:
        t.link.clear_loss()
    t1 = time.monotonic()
    _wait_moving(robot_streams, 30.0)
    k1 = state.since(t1)[0][1].stamp_ns  # (read once: each read copies every state kept, and more keep coming)
    cmds = [m for _, m in cmd.since(t0) if m.stamp_ns <= k1]
    sent = _Forces([m for _, m in force.since(t0 - 1.0)])
    n_forces = len([1 for a, _ in force.since(t0) if a < t1])
    stale_runs, stops, last_fresh, prev, on_forces = 0, [], None, None, 0
    for m in cmds:
        if m.origin_ns:
            lo, hi = sent.stamps(m.origin_ns)
            assert lo is not None and hi is not None, (
                f"cmd/base at {m.stamp_ns / 1e9:.3f} s derives from a force (t_pub_ns {m.origin_ns}) outside those "
                f"seen here ({len(sent.t_pub)} seen, t_pub_ns {sent.t_pub[0] if sent.t_pub else 0}.."
                f"{sent.t_pub[-1] if sent.t_pub else 0}; misrouted to this observer: force {force.misrouted}, cmd "
                f"{cmd.misrouted}, state {state.misrouted})")
            # (a force this observer missed has a stamp in [lo, hi]: stale only if all of them are; its freshness is
            # then checked as far as the stamps seen allow, and the commands on such forces are counted)
            assert m.stamp_ns - hi <= timeout_ns and lo - m.stamp_ns <= timeout_ns, (
                f"cmd/base at {m.stamp_ns / 1e9:.3f} s built on operator input stamped {lo / 1e9:.3f}"
                f"{'' if lo == hi else f'..{hi / 1e9:.3f}'} s")
            on_forces += 1
            last_fresh = lo
        elif prev is not None:
            if prev.origin_ns:
                stale_runs += 1
            assert _planar(m.v) <= _planar(prev.v) + 1e-9, (
                f"cmd/base sped up to {m.v} at {m.stamp_ns / 1e9:.3f} s without fresh operator input")
            if _planar(m.v) == 0.0 and _planar(prev.v) > 0.0 and last_fresh is not None:
                stops.append((m.stamp_ns - last_fresh) / 1e9)
            elif _planar(m.v) > 0.0 and last_fresh is not None:
                assert (m.stamp_ns - last_fresh) / 1e9 <= bound, (
                    f"cmd/base still {m.v} at {m.stamp_ns / 1e9:.3f} s, {m.stamp_ns / 1e9 - last_fresh / 1e9:.3f} s "
                    f"after the last fresh operator input (bound {bound:.3f} s)")
        prev = m
    _ramps(g, cmds)
    assert all(x <= LINK_CUT_STOP_S for x in stops), (
        f"cmd/base stopped {', '.join(f'{1e3 * x:.0f}' for x in stops)} ms after the last fresh input (issue 12: 150)")
    assert sent.missed <= on_forces // 2, f"{sent.missed} of {on_forces} commands on forces this observer missed"
    moving = sum(1 for m in cmds if _planar(m.v) > 0.0)
    print(f"\n30 % loss for {loss_s:.0f} s: {n_forces} operator forces reached the robot side "
          f"({n_forces / (t1 - t0):.0f}/s), {len(cmds)} cmd/base, moving in {100 * moving / max(len(cmds), 1):.0f} %, "
          f"{stale_runs} stretches without fresh input ({sent.missed} commands on a force this observer missed), "
          f"{len(stops)} stops, at "
          f"{', '.join(f'{1e3 * x:.0f}' for x in stops)} ms of sim time after the last fresh input (bound "
          f"{1e3 * bound:.0f} ms)")


def test_an_operator_estop_sent_while_the_link_is_down_latches_the_robot_when_it_comes_back(two_host):
    """The operator router forwards over TLS with DROP (deploy/two-host/operator-router.json5): a link that can not
    keep up loses operator input instead of holding up the operator side. Never the operator's e-stop, which its
    publisher sends with BLOCK (schemas/config.py NEVER_DROPPED). The link is cut for less than the routers' lease
    while an operator-side client floods a droppable key at the e-stop's priority (so the operator router's queue
    towards the robot is full) and sends N e-stops: when the link comes back every one of them reaches the robot
    side, and latches its services, while flood messages were lost. The robot side clears."""
    t, k = two_host, two_host.keys
    robot_side = _latching(t.robot)
    n, first_s, every_s, cut_s = 5, 0.3, 0.1, 1.0  # (cut_s < the routers' lease, 2 s: the same link resumes)
    flood_key = f"{k.prefix}/operator/test-flood"  # (the operator may put on operator/**; no robot service reads it)
    with _observers(t) as obs:
        estops, flood = Collector(obs.r, k.estop_operator, EStop), Collector(obs.r, flood_key, None)
        wait_for(lambda: (obs.o.put(flood_key, b"x"), len(flood))[1], 30, "the flood key's route to the robot side",
                 poll=0.05)
        flooded = lambda: len(flood) - 1  # noqa: E731 (the flood's messages that arrived: the route's first not counted)
        flood_pub = obs.o.declare_publisher(flood_key, congestion_control=zenoh.CongestionControl.DROP,
                                            priority=zenoh.Priority.REAL_TIME, express=True)
        payload, sent, done = b"f" * 32768, [0], threading.Event()

        def flooding() -> None:  # (paced, so that it fills the link's queue without taking a core)
            while not done.wait(0.001):
                flood_pub.put(payload)
                sent[0] += 1

        flooder = threading.Thread(target=flooding, daemon=True)
        t.link.down()
        t0 = time.monotonic()
        try:
            flooder.start()
            for i in range(n):
                wait_for(lambda i=i: time.monotonic() > t0 + first_s + i * every_s, cut_s, "the next e-stop's time",
                         poll=0.005)
                _put(obs.o, k.estop_operator, encode(EStop(engaged=True, source="test", reason=f"link down {i}",
                                                           seq=MARK + i)))
            wait_for(lambda: time.monotonic() > t0 + cut_s, cut_s, "the end of the cut", poll=0.01)
        finally:
            done.set()
            t.link.up()
        flooder.join()
        try:
            got = lambda: {m.seq - MARK for m in estops.snapshot() if 0 <= m.seq - MARK < n}  # noqa: E731
            wait_for(lambda: len(got()) == n, 20, lambda: f"all {n} operator e-stops on the robot side after the "
                     f"cut (got {sorted(got())}; flood: {flooded()} of {sent[0]} arrived)")
            wait_for(lambda: latched(obs.r, k) >= robot_side, 20,
                     lambda: f"the robot's services latched by the operator's e-stop ({latched(obs.r, k)})")
            print(f"\nlink cut {cut_s:.0f} s with a flood: {n} of {n} operator e-stops arrived, and "
                  f"{flooded()} of {sent[0]} flood messages")
            assert flooded() < sent[0], "no flood message was lost: the link's queue was never full"
        finally:
            _robot_side_clears(obs, k)
            flood_pub.undeclare()
        _wait_cleared(obs, k, robot_side)
        for c in (estops, flood):
            c.sub.undeclare()


def test_an_operator_estop_pressed_while_the_hosts_are_apart_latches_the_robot_when_they_link_again(two_host,
                                                                                                   robot_streams):
    """The link cut for longer than the routers' lease: the operator router drops its link to the robot side, and
    an e-stop the operator presses then reaches only the operator side's services. When the routers link again
    the robot side's services learn it from them (whenever another service's token appears they ask the graph's
    latch, as a service does when it starts: shell/estop.py) and latch. The robot side's clear clears both sides,
    and the operator's input drives the base again."""
    t, k = two_host, two_host.keys
    robot_side, operator_side = _latching(t.robot), _latching(t.operator)
    with _observers(t) as obs:
        assert not (latched(obs.r, k) & robot_side), "the robot side is latched before the test"
        t.link.down()
        try:
            # (the robot router keeps the operator side's tokens until the link is back: measured, 12 s)
            wait_for(lambda: not (_alive(obs.o, k) & robot_side), 20, "the operator side dropping the robot side's "
                     "services (the routers' lease)", poll=0.1)
            _put(obs.o, k.estop_operator, encode(EStop(engaged=True, source="test", reason="hosts apart", seq=MARK)))
            wait_for(lambda: latched(obs.o, k) >= operator_side, 20,
                     lambda: f"the operator side's services latched ({latched(obs.o, k)})")
            assert not (latched(obs.r, k) & robot_side), "the robot side latched with the link down"
        finally:
            t.link.up()
        try:
            wait_for(lambda: _alive(obs.r, k) >= operator_side, 60, "the operator side's services on the robot side "
                     "again (the routers linked again)", poll=0.1)
            wait_for(lambda: latched(obs.r, k) >= robot_side, 10,
                     lambda: f"the robot side's services latched by the operator side's latch ({latched(obs.r, k)})")
        finally:
            _robot_side_clears(obs, k)
        _wait_cleared(obs, k, robot_side, operator_side)
        _wait_moving(robot_streams, 30.0)
