"""The two-host graph (deploy/two-host), for real on loopback: the robot half (a router with mutual TLS,
user/password authentication and the access-control list of deploy/two-host/robot-router.json5, and the
robot's services as authenticated peers) and the operator half (a router that links to it over mutual TLS,
and ingest and panel as its clients), each started by its own launcher with `--host robot` / `--host
operator`, from the shipped graph files with only paths, ports and passwords replaced. Certificates are
made by deploy/two-host/make-certs.sh. No sleeps: every "never arrives" is bounded by a later message on
the same path that does arrive (Zenoh keeps the order of messages of one priority on a link)."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import threading
from pathlib import Path
from types import SimpleNamespace

import msgspec
import numpy as np
import pytest
import zenoh
from graphs import Collector, free_port, wait_for

from locoman.launch import Launcher
from locoman.schemas.config import GraphConfig, ZenohConfig, load_graph, merge
from locoman.schemas.keys import Keys
from locoman.schemas.messages import (
    ArmCommand,
    BaseCommand,
    EStop,
    JointState,
    ModeState,
    OperatorForce,
    OperatorRaw,
    encode,
)
from locoman.shell.session import open_session

HERE = Path(__file__).resolve().parent.parent / "deploy" / "two-host"
ROBOT_PW, OPERATOR_PW = "robot-test-pw", "operator-test-pw"
MARK = 987_654_321  # seq of every message the test sends, forged or legitimate
MARK_BYTES = b'"seq":%d' % MARK  # as msgspec encodes it (a float's digits could contain MARK itself)
ALIVE_S = 60.0  # launcher: wait for each service's liveliness (generous: a loaded 2-core machine starts slowly)


def _openssl_text(pem: Path) -> str:
    return subprocess.run(["openssl", "x509", "-in", str(pem), "-noout", "-text"], check=True, capture_output=True,
                          text=True).stdout


def make_certs(out: Path) -> Path:
    assert shutil.which("openssl"), "openssl is needed (apt-get install openssl)"
    subprocess.run(["bash", str(HERE / "make-certs.sh"), "-o", str(out)], check=True, capture_output=True, text=True)
    return out


def push_file(tmp: Path) -> str:
    """A recorded-operator file (ingest source = "file"): the left hand pushed 0.15 m forward from t = 0, held."""
    p = tmp / "operator.jsonl"
    p.write_text(json.dumps({"t": 0.0, "arm": "left", "r": [0.15, 0.0, 0.0], "control_point": "ee"}) + "\n")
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


class Half:
    """One launched half (a launcher for one --host label) supervised in a thread."""

    def __init__(self, graph_file: Path, host: str) -> None:
        self.log = io.StringIO()
        self.launcher = Launcher(str(graph_file), host=host, out=self.log)
        self.graph: GraphConfig = self.launcher.graph
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        try:
            self.launcher.start()
        except Exception:
            self.launcher.stop()
            raise AssertionError(f"the {self.launcher.names} half did not start:\n" + self.log.getvalue()) from None
        self.thread = threading.Thread(target=self.launcher.supervise, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.launcher.stop_event.set()
        if self.thread is not None:
            self.thread.join(5)
        self.launcher.stop()


@pytest.fixture(scope="module")
def two_host(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("two-host")
    certs = make_certs(tmp / "certs")
    (tmp / "robot-router.users").write_text(f"robot:{ROBOT_PW}\noperator:{OPERATOR_PW}\n")
    (tmp / "robot-peers.users").write_text(f"robot:{ROBOT_PW}\n")
    (tmp / "operator-router.users").write_text(f"operator:{OPERATOR_PW}\n")
    robot_tcp, robot_tls, operator_tcp = free_port(), free_port(), free_port()
    push = push_file(tmp)
    tls = {"tls_root_ca": str(certs / "ca.pem")}
    robot_file = _write_graph(tmp / "robot.json", "robot.toml", {
        "zenoh": {"connect": [f"tcp/127.0.0.1:{robot_tcp}"], "password": ROBOT_PW,
                  "users_file": str(tmp / "robot-peers.users")},
        "router": {"listen": [f"tcp/127.0.0.1:{robot_tcp}", f"tls/127.0.0.1:{robot_tls}"],
                   "config_file": str(HERE / "robot-router.json5"), "users_file": str(tmp / "robot-router.users"),
                   **tls, "tls_certificate": str(certs / "robot-router.pem"),
                   "tls_private_key": str(certs / "robot-router.key")},
        # the recorder (on in robot.toml) is the slowest to start and is not needed here
        "launch": {"recorder": {"enabled": False}}, "alive_timeout_s": ALIVE_S,
    })
    operator_file = _write_graph(tmp / "operator.json", "operator.toml", {
        "zenoh": {"connect": [f"tcp/127.0.0.1:{operator_tcp}"], "password": OPERATOR_PW,
                  "connect_timeout_ms": int(ALIVE_S * 1000)},
        "router": {"listen": [f"tcp/127.0.0.1:{operator_tcp}"], "connect": [f"tls/localhost:{robot_tls}"],
                   "config_file": str(HERE / "operator-router.json5"),
                   "users_file": str(tmp / "operator-router.users"), "password": OPERATOR_PW,
                   **tls, "tls_certificate": str(certs / "operator-router.pem"),
                   "tls_private_key": str(certs / "operator-router.key")},
        "ingest": {"source": "file", "file": push, "loop": False},
        "panel": {"port": free_port()}, "alive_timeout_s": ALIVE_S,
    })
    robot, operator = Half(robot_file, "robot"), Half(operator_file, "operator")
    sessions: list[zenoh.Session] = []
    try:
        robot.start()
        operator.start()
        r = open_session(robot.graph.zenoh)  # a robot-side observer: a peer authenticated as "robot"
        sessions.append(r)
        o = open_session(operator.graph.zenoh)  # an operator-side client of the operator router
        sessions.append(o)
        o_watch = open_session(operator.graph.zenoh)  # another one, to see what the operator router carries
        sessions.append(o_watch)
        yield SimpleNamespace(robot=robot, operator=operator, r=r, o=o, o_watch=o_watch, keys=Keys(robot.graph.robot),
                              certs=certs, tmp=tmp, ports=SimpleNamespace(robot_tcp=robot_tcp, robot_tls=robot_tls,
                                                                          operator_tcp=operator_tcp))
    finally:
        for s in sessions:
            s.close()
        operator.stop()
        robot.stop()


def test_the_shipped_halves_agree_and_place_every_service_once():
    r, o = load_graph(HERE / "robot.toml"), load_graph(HERE / "operator.toml")
    assert (r.robot, r.clock, r.rate_hz) == (o.robot, o.clock, o.rate_hz) == ("centauro", "realtime", 1000.0)
    # the same placement in both files; each host runs a router of its own
    place = {n: p.host for n, p in r.launch.items() if n != "router"}
    assert place == {n: p.host for n, p in o.launch.items() if n != "router"}
    assert (r.launch["router"].host, o.launch["router"].host) == ("robot", "operator")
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


def test_operator_force_reaches_the_robot_arm(two_host):
    """Ingest runs only on the operator host; its force crosses both routers and moves the robot's arm."""
    t = two_host
    assert "ingest" in t.operator.launcher.names and "ingest" not in t.robot.launcher.names
    force = Collector(t.r, t.keys.operator_force("left"), OperatorForce)
    arm = Collector(t.r, t.keys.cmd_arm("left"), ArmCommand)
    wait_for(lambda: any(np.linalg.norm(a.f_in) > 1.0 for a in arm.snapshot()), 60,
             "cmd/arm/left with a nonzero operator force f_in on the robot side")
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
    t = two_host
    k = t.keys
    seen = Marked(t.r, f"{k.prefix}/**", also=(k.params("vtr"),))  # what the robot side receives
    seen_view = Marked(t.r, f"{k.prefix}/@view/**")
    carried = Marked(t.o_watch, k.cmd_base)  # what the operator router carries to its own clients

    def legit(reason: str) -> None:
        raw = OperatorRaw(stamp_ns=0, seq=MARK, r=[0.0, 0.0, 0.0], tracking=False)  # not tracking: moves nothing
        _put(t.o, k.operator_raw("left"), encode(raw))
        _put(t.o, k.estop, encode(EStop(engaged=False, source="test", reason=reason, seq=MARK)))  # clear: no-op
        # the view mirror of the ingest's force (what the ingest on this side mirrors; a zero force)
        _put(t.o, view_force, encode(OperatorForce(stamp_ns=0, seq=MARK, arm="left", f=[0.0, 0.0, 0.0])))

    # Legitimate puts first, until they arrive: from then on the routes operator -> robot exist.
    view_force = k.view(k.operator_force("left"))
    wait_for(lambda: (legit("warm-up"), k.estop in seen.keys() and view_force in seen_view.keys())[1], 30,
             "a legitimate operator put and view mirror on the robot side", poll=0.05)
    seen.clear()
    seen_view.clear()
    forged = {
        k.cmd_base: encode(BaseCommand(stamp_ns=MARK, seq=MARK, v=[0.3, 0.0, 0.0])),
        k.cmd_arm("left"): encode(ArmCommand(stamp_ns=MARK, seq=MARK, arm="left", names=[], q_ref=[], qd_ref=[])),
        k.state_joints: encode(JointState(stamp_ns=MARK, seq=MARK, names=[], q=[], dq=[], pelvis_pos=[0.0] * 3,
                                          pelvis_quat=[1.0, 0.0, 0.0, 0.0], pelvis_lin_vel=[0.0] * 3,
                                          pelvis_ang_vel=[0.0] * 3)),
        k.vtr("left"): b'{"stamp_ns":%d,"seq":%d}' % (MARK, MARK),
        # a params change by put (no reply): only queries may change params from the operator side
        k.params("vtr"): msgspec.json.encode({"ellipsoid_every": MARK % 1000}),
    }
    # the robot's view mirrors too: they would show the operator's panel a robot state that is not the robot's
    forged |= {k.view(key): forged[key] for key in (k.cmd_base, k.state_joints, k.vtr("left"))}
    for key, payload in forged.items():
        _put(t.o, key, payload)
    legit("after the forged puts")
    wait_for(lambda: {k.operator_raw("left"), k.estop} <= seen.keys() and view_force in seen_view.keys(), 20,
             "the legitimate operator/left/raw, estop and view force sent after the forged puts")
    # Sent before them from the same session on the same links, the forged ones would have arrived first.
    assert seen.keys() == {k.operator_raw("left"), k.estop}, f"forged puts reached the robot side: {seen.keys()}"
    assert seen_view.keys() == {view_force}, f"forged view mirrors reached the robot side: {seen_view.keys()}"
    # They were sent: the operator router carried the forged command to its own clients.
    wait_for(lambda: k.cmd_base in carried.keys(), 10, "the forged cmd/base on the operator side")
    # And the params put changed nothing.
    reply = wait_for(lambda: list(t.o.get(k.params("vtr"), timeout=5.0)), 10, "a params/vtr reply", poll=0.05)
    assert msgspec.json.decode(reply[0].ok.payload.to_bytes())["ellipsoid_every"] != MARK % 1000
    for m in (seen, seen_view, carried):
        m.sub.undeclare()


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
    for svc, change in (("arm_left", {"input_timeout_s": 0.05}), ("sim", {"base_v_max": 0.5})):
        r = list(t.o.get(t.keys.params(svc), payload=msgspec.json.encode(change), timeout=2.0))
        assert not [x for x in r if x.ok is not None], f"the operator side changed params/{svc}"


def _client(endpoint: str, user: str = "", password: str = "", **tls) -> ZenohConfig:
    return ZenohConfig(mode="client", connect=[endpoint], user=user, password=password, connect_timeout_ms=0, **tls)


def test_wrong_credentials_and_foreign_certificates_are_refused(two_host, tmp_path):
    p, c = two_host.ports, two_host.certs
    robot_tcp, operator_tcp = f"tcp/127.0.0.1:{p.robot_tcp}", f"tcp/127.0.0.1:{p.operator_tcp}"
    robot_tls = f"tls/localhost:{p.robot_tls}"
    mtls = {"tls_root_ca": str(c / "ca.pem"), "tls_certificate": str(c / "operator-router.pem"),
            "tls_private_key": str(c / "operator-router.key"), "tls_mtls": True}
    other = make_certs(tmp_path / "other-ca")  # a certificate from a CA the robot router does not trust
    foreign = dict(mtls, tls_certificate=str(other / "operator-router.pem"),
                   tls_private_key=str(other / "operator-router.key"))
    no_cert = {"tls_root_ca": str(c / "ca.pem")}
    refused = [
        _client(robot_tcp, "robot", "wrong"),
        _client(robot_tcp, "operator", "wrong"),
        _client(robot_tcp, "intruder", ROBOT_PW),
        _client(robot_tcp),  # no credentials
        _client(operator_tcp, "operator", "wrong"),
        _client(operator_tcp),
        _client(robot_tls, "operator", "wrong", **mtls),
        _client(robot_tls, "operator", OPERATOR_PW, **no_cert),  # mutual TLS: no client certificate
        _client(robot_tls, "operator", OPERATOR_PW, **foreign),
    ]
    for zc in refused:
        with pytest.raises(zenoh.ZError):
            s = open_session(zc)
            s.close()
    # The same endpoints open with the right credentials and certificate (so the refusals above are theirs).
    for zc in (_client(robot_tcp, "robot", ROBOT_PW), _client(operator_tcp, "operator", OPERATOR_PW),
               _client(robot_tls, "operator", OPERATOR_PW, **mtls)):
        open_session(zc).close()
