"""Ten robots on one Zenoh network: robot = r0..r9 (keys locoman/<robot>/..., schemas/keys.py), one router, all
lockstep, and one recorder (recorder.robots) taking all of them. Each robot runs sim, vtr and base: the base's
command is the one path from an operator input to the robot's motion that crosses services (vtr's weights,
the base's Eq. 11 and limits, the sim's clamp), and lockstep paces each sim by its own base, so a robot that
heard another's messages would step or move wrongly. The arms (two more processes per robot, 20 in all) are
left out to keep the test inside CI's time on two cores; their keys are namespaced the same way. No ingest: the
test is the operator, and pushes r3 only.

Checked: every robot steps (the rate two cores carry, printed), the recorder has every robot's streams with
no sequence gap, and a push on r3's operator force moves r3 and no other robot (their cmd/base stays zero and
their pelvis stays put)."""

from __future__ import annotations

import io
import threading
import time

import msgspec
import numpy as np
import zenoh
from graphs import wait_for
from mcap.reader import make_reader

from locoman.launch import Launcher
from locoman.recorder.writer import read_recording_meta
from locoman.schemas.config import merge
from locoman.schemas.keys import ARMS, Keys
from locoman.schemas.messages import OperatorForce, encode
from locoman.shell.session import free_port, open_session

N = 10
ROBOTS = [f"r{i}" for i in range(N)]
PUSHED = "r3"
STREAMS = ("state/joints", "vtr", "cmd/base")  # (as the recorder names them below a robot; vtr: both arms)
MIN_TICKS = 300  # every robot steps at least this many ticks before the push


def _overrides(robot: str, endpoint: str) -> dict:
    return {
        "robot": robot, "clock": "lockstep",
        # Clients of the one router, which routes everything: one link per process. As peers (the default), the
        # 30 services, 10 launcher sessions and the recorder would link in a full mesh (~800 links); not tried
        # here after a first attempt failed for another reason (see Robot).
        "zenoh": {"mode": "client", "connect": [endpoint], "connect_timeout_ms": 60_000},
        "router": {"listen": [endpoint]},
        "sim": {"lockstep_participants": ["base"], "paused": True},  # until every robot is up
        # the base takes the whole push (W = 0: the arms' VTR is far below d)
        "vtr": {"thresholds": {a: {"d": [100.0] * 3, "delta": [0.04] * 3} for a in ARMS}},
        "launch": {"arm": {"enabled": False}, "ingest": {"enabled": False},
                   "panel": {"enabled": False}, "recorder": {"enabled": False}, "router": {"enabled": False}},
        "alive_timeout_s": 120.0,
    }


class Robot:
    """One robot's launcher (its services only; r0's also starts the router and the recorder), started and then
    supervised by one thread that lives until stop(): the services die with the thread that spawned them
    (the launcher's PR_SET_PDEATHSIG is tied to that thread), so robots started side by side in threads that
    ended would have lost their services."""

    def __init__(self, overrides: dict) -> None:
        self.log = io.StringIO()
        self.launcher = Launcher(None, overrides, out=self.log)
        self.robot = self.launcher.graph.robot
        self.up = threading.Event()
        self.error: Exception | None = None
        self.thread = threading.Thread(target=self._run, daemon=True, name=f"robot-{self.robot}")

    def _run(self) -> None:
        try:
            self.launcher.start()
        except Exception as e:  # noqa: BLE001 - raised by wait_up
            self.error = e
            return
        finally:
            self.up.set()
        self.launcher.supervise()

    def launch(self) -> None:
        self.thread.start()

    def wait_up(self, timeout: float = 300.0) -> None:
        assert self.up.wait(timeout), f"robot {self.robot} did not start within {timeout:.0f} s"
        if self.error is not None:
            raise AssertionError(f"robot {self.robot} did not start: {self.error}\n{self.log.getvalue()}")

    def stop(self) -> None:
        self.launcher.stop_event.set()
        if self.thread.is_alive():
            self.thread.join(10)
        self.launcher.stop()


def _params(s: zenoh.Session, robot: str, service: str, change: dict | None = None) -> dict:
    """Query (or change) one robot's service's params (retried until the queryable is known here)."""
    payload = msgspec.json.encode(change) if change is not None else None
    key = Keys(robot).params(service)
    replies = wait_for(lambda: list(s.get(key, payload=payload, timeout=5.0)), 30, f"a reply from {key}", poll=0.05)
    assert replies[0].ok is not None, replies[0].err.payload.to_string()
    return msgspec.json.decode(replies[0].ok.payload.to_bytes())


class _Pelvis(msgspec.Struct):
    """The part of a JointState (or, with v, a BaseCommand) this test reads: decoding only it keeps the
    callbacks cheap (other fields are skipped)."""

    stamp_ns: int = 0
    pelvis_pos: list[float] = []
    v: list[float] = []


class Latest:
    """The newest state/joints stamp of one robot, and every robot's state/joints count and first/last pelvis
    position (one subscriber on locoman/*/state/joints)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.n: dict[str, int] = {}
        self.first: dict[str, list[float]] = {}
        self.last: dict[str, _Pelvis] = {}
        dec = msgspec.json.Decoder(_Pelvis)

        def cb(s: zenoh.Sample) -> None:
            robot = str(s.key_expr).split("/")[1]
            m = dec.decode(s.payload.to_bytes())
            with self.lock:
                self.n[robot] = self.n.get(robot, 0) + 1
                self.first.setdefault(robot, m.pelvis_pos)
                self.last[robot] = m

        self.sub = session.declare_subscriber("locoman/*/state/joints", cb)

    def ticks(self) -> dict[str, int]:
        with self.lock:
            return dict(self.n)

    def state(self, robot: str) -> _Pelvis | None:
        with self.lock:
            return self.last.get(robot)

    def moved(self) -> dict[str, float]:
        with self.lock:
            return {r: float(np.linalg.norm(np.subtract(self.last[r].pelvis_pos, self.first[r])[:2]))
                    for r in self.last}


def _each(robots: list[Robot], fn, what: str) -> None:
    """fn(robot) for every robot at once (threads); AssertionError naming the robots for which it failed."""
    errors: dict[str, BaseException] = {}

    def run(r: Robot) -> None:
        try:
            fn(r)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors[r.robot] = e

    threads = [threading.Thread(target=run, args=(r,)) for r in robots]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors, f"robots {sorted(errors)} did not {what}: {next(iter(errors.values()))}"


def test_ten_lockstep_robots_one_router_one_recorder_no_cross_talk(tmp_path):
    out = tmp_path / "fleet.mcap"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = Robot(merge(_overrides(ROBOTS[0], endpoint), {
        "recorder": {"robots": ROBOTS, "out": str(out)},
        "launch": {"router": {"enabled": True}, "recorder": {"enabled": True}}}))
    rest = [Robot(_overrides(r, endpoint)) for r in ROBOTS[1:]]
    started: list[Robot] = []
    s: zenoh.Session | None = None
    try:
        started.append(first)
        first.launch()
        first.wait_up()  # the router first
        started.extend(rest)
        for r in rest:  # side by side
            r.launch()
        for r in rest:
            r.wait_up()
        s = open_session(first.launcher.graph.zenoh)  # the test's one session, a client of the router too
        latest = Latest(s)
        cmd_moving: dict[str, int] = {}
        cmd_lock = threading.Lock()
        cmd_dec = msgspec.json.Decoder(_Pelvis)

        def on_cmd(smp: zenoh.Sample) -> None:
            if np.hypot(*cmd_dec.decode(smp.payload.to_bytes()).v[:2]) > 0.0:
                with cmd_lock:
                    r = str(smp.key_expr).split("/")[1]
                    cmd_moving[r] = cmd_moving.get(r, 0) + 1

        cmd_sub = s.declare_subscriber("locoman/*/cmd/base", on_cmd)
        # every service answers this session's query after it has processed the subscriptions declared above
        _each(started, lambda r: [_params(s, r.robot, n) for n in r.launcher.names if n != "router"], "answer")
        _each(started, lambda r: _params(s, r.robot, "sim", {"paused": False}), "unpause")
        t_go = time.monotonic()
        wait_for(lambda: len(latest.ticks()) == N and min(latest.ticks().values()) >= MIN_TICKS, 120,
                 f"every robot stepping {MIN_TICKS} ticks")
        t_warm = time.monotonic()
        base_ticks = latest.ticks()
        assert not cmd_moving, f"a robot's base moved with no operator input: {cmd_moving}"
        # The push: r3's operator force, stamped at r3's newest tick, until r3's pelvis moved 2 cm.
        k3 = Keys(PUSHED)
        seq = [0]

        def push() -> float:
            st = latest.state(PUSHED)
            seq[0] += 1
            s.put(k3.operator_force("left"), encode(OperatorForce(stamp_ns=st.stamp_ns, seq=seq[0], arm="left",
                                                                   f=[15.0, 0.0, 0.0])),
                  congestion_control=zenoh.CongestionControl.BLOCK)
            return latest.moved().get(PUSHED, 0.0)

        wait_for(lambda: push() > 0.02, 60, f"{PUSHED} pushed 2 cm by its operator force", poll=0.01)
        # and then no more input: r3 stops (its input goes stale after base.input_timeout_s of its sim time)
        k_stop = latest.state(PUSHED).stamp_ns
        wait_for(lambda: latest.state(PUSHED).stamp_ns > k_stop + 300_000_000, 60, f"{PUSHED} 0.3 s after the push")
        t_end = time.monotonic()
        ticks = latest.ticks()
        moved = latest.moved()
        cmd_sub.undeclare()
        latest.sub.undeclare()
        with cmd_lock:
            assert set(cmd_moving) == {PUSHED}, f"cmd/base nonzero on {sorted(cmd_moving)}: only {PUSHED} was pushed"
        assert all(moved[r] < 1e-3 for r in ROBOTS if r != PUSHED), f"robots other than {PUSHED} moved: {moved}"
        assert moved[PUSHED] > 0.02
        rates = {r: (ticks[r] - base_ticks[r]) / (t_end - t_warm) for r in ROBOTS}
        print(f"\n{N} robots lockstep (sim + vtr + base each): ticks/s per robot (wall) "
              + " ".join(f"{r}={rates[r]:.0f}" for r in ROBOTS)
              + f"; all: {sum(rates.values()):.0f}/s; start to {MIN_TICKS} ticks each: {t_warm - t_go:.1f} s")
    finally:
        if s is not None:
            s.close()
        for r in sorted(started, key=lambda r: r is first):  # the first (router, recorder) last
            r.stop()
    _check_recording(out)


def _check_recording(out) -> None:
    """One file, every robot's streams, no gap; the operator force recorded for r3 only."""
    with open(out, "rb") as f:
        r = make_reader(f)
        meta = read_recording_meta(r)
        stamps: dict[str, list[int]] = {}
        for _, ch, m in r.iter_messages(topics=[Keys(x).state_joints for x in ROBOTS]):
            stamps.setdefault(ch.topic.split("/")[1], []).append(m.publish_time)
    assert meta.recording.get("complete") == "true", "the recording was not finished"
    msgs, gaps = meta.messages, meta.gaps
    lines = []
    for robot in ROBOTS:
        for st in STREAMS:
            name = f"{robot}/{st}"
            assert msgs.get(name, 0) > 0, f"nothing recorded on {name}"
            assert gaps.get(name, 0) == 0, f"{gaps[name]} messages lost on {name}"
        span = (max(stamps[robot]) - min(stamps[robot])) / 1e9
        lines.append(f"{robot}: {msgs[f'{robot}/state/joints']} states over {span:.2f} s of sim time, gaps "
                     f"{sum(gaps.get(f'{robot}/{st}', 0) for st in STREAMS)}")
    forces = {n.split("/")[0] for n in msgs if n.endswith("operator/left/force")}
    assert forces == {PUSHED}, f"operator force recorded for {sorted(forces)}"
    print("recorded: " + "; ".join(lines))
