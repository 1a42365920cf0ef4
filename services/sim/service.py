"""The sim service: steps the MuJoCo CENTAURO at the control rate and publishes state.

Real-time mode paces the ticks to the wall clock and applies the newest commands. Lockstep mode steps
tick k -> k+1 only when every alive participant (arms, base) has sent its command for tick k:
deterministic and as fast as the graph can go.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

from locoman.core import model as rm
from locoman.schemas.graph import publisher
from locoman.schemas.keys import CMD_ARM, CMD_BASE
from locoman.schemas.messages import ArmsCommand, BaseCommand, JointState, SceneState, latency_stats
from locoman.shell.checks import PartError, check_arms
from locoman.shell.rate import pace
from locoman.shell.roster import wait_direct_links
from locoman.shell.service import Service

from .core import SimCore
from .drives import check_stamp

log = logging.getLogger("locoman")


class SimService(Service):
    def setup(self) -> None:
        self.core = SimCore(self.cfg, self.graph.dt)
        # the model's timestep [us]: a control period is a whole number of them (`shell/rate.py` runnable)
        self.counters["timestep_us"] = self.core.m.opt.timestep * 1e6
        self.limits: dict[str, list[tuple[float, float]]] = {}  # per arm, (lower, upper) per joint [rad]
        for a in rm.ARMS:
            lo, hi, _ = rm.joint_limits(rm.ARM_JOINTS[a])
            self.limits[a] = list(zip((lo - 1e-6).tolist(), (hi + 1e-6).tolist(), strict=True))
        self.pub_state = self.publisher(self.keys.state_joints)
        self.pub_scene = self.publisher(self.keys.state_scene, express=False)
        self.cv = threading.Condition(self.lock)
        # lockstep: the newest command per path ("arm", "base"), from the callbacks, taken by the tick
        self.pending: dict[str, ArmsCommand | BaseCommand] = {}
        self.got: dict[str, int] = {}  # participant -> stamp of its newest command
        # command path -> the participant that sends it (schemas/graph.py)
        self.sender = {"arm": publisher(CMD_ARM), "base": publisher(CMD_BASE)}
        self.e2e: deque[int] = deque(maxlen=20000)
        self.e2e_origin: dict[str, int] = {}  # per command path: the operator message last measured
        self.ticks = 0
        self.late = 0  # ticks run more than 1 ms past their slot of the real-time schedule (`shell/rate.py` pace)
        self.missed = 0  # ticks of the real-time schedule left out by stalls (not run)
        self.stalls = 0  # times the real-time schedule started over, the machine having stalled
        self.stall_max_s = 0.0  # [s] the furthest behind a stall found it
        self.lockstep = self.graph.clock == "lockstep"  # (only lockstep waits on the condition for commands)
        if self.lockstep:  # the stepping thread waits on the condition for every participant's command
            self.subscribe(self.keys.cmd_arm, ArmsCommand, lambda m: self._on_cmd("arm", m), validate=self._check_arm)
            self.subscribe(self.keys.cmd_base, BaseCommand, lambda m: self._on_cmd("base", m),
                           validate=self._check_stamp)
        else:  # real time: the stepping thread takes them itself, once per tick, so no callback thread of this
            # process wakes (and takes the GIL from the stepping thread) per command
            self.poll_cmd = {"arm": self.poller(self.keys.cmd_arm, ArmsCommand, validate=self._check_arm),
                             "base": self.poller(self.keys.cmd_base, BaseCommand, validate=self._check_stamp)}
        self.scene_every = self.graph.scene_every

    def _check_stamp(self, m: ArmsCommand | BaseCommand) -> str | None:
        """Stamped ahead of the sim clock or older than the command TTL: rejected and counted, never applied
        (`drives.check_stamp`)."""
        err = check_stamp(m.stamp_ns, self.core.stamp_ns, int(self.cfg.cmd_timeout_s * 1e9))
        if err:
            self.count("cmd_ahead" if m.stamp_ns > self.core.stamp_ns else "cmd_stale")
        return err

    def _check_arm(self, m: ArmsCommand) -> str | None:
        """Within the TTL and not ahead of the clock; both arms, each q_ref and qd_ref for its joints (the model's
        order) and q_ref within its limits. One arm's part wrong rejects the command of both, counted for that arm
        (`cmd/arm/<arm>` in diag's rejected, `PartError`)."""
        if (e := self._check_stamp(m)) is not None:
            return e
        if e := check_arms(m.arms, "cmd/arm"):
            return e
        for a, c in m.arms.items():
            n = len(rm.ARM_JOINTS[a])
            if len(c.q_ref) != n or len(c.qd_ref) != n:
                return PartError(f"{a}: q_ref and qd_ref need the arm's {n} joints", a)
            # (on plain floats: numpy's per-call cost on six numbers is most of the time)
            if any(x < lo or x > hi for x, (lo, hi) in zip(c.q_ref, self.limits[a], strict=True)):
                return PartError(f"{a}: q_ref outside the joint limits", a)
        return None

    def _on_cmd(self, path: str, m: ArmsCommand | BaseCommand) -> None:
        """Lockstep (under the lock): the newest command of a path ("arm", "base"); wakes the stepping thread."""
        self.pending[path] = m
        self.got[self.sender[path]] = m.stamp_ns
        self.cv.notify_all()

    def on_alive(self, service: str, alive: bool) -> None:
        self.cv.notify_all()

    def on_params(self, new) -> None:
        self.core.cfg = new
        self.cfg = new
        self.cv.notify_all()

    def _wait_unpaused(self) -> None:
        """Hold the clock while paused (called with the lock held); re-anchors real-time pacing."""
        while self.cfg.paused and not self.stop_event.is_set():
            self.cv.wait(0.1)

    def on_estop(self, engaged: bool) -> None:
        if engaged:
            self.core.hold()

    # ---- the tick ----------------------------------------------------------------------------------
    def _apply_pending(self, t_now: int) -> None:
        c = self.core
        if self.lockstep:
            m, base = self.pending.pop("arm", None), self.pending.pop("base", None)
        else:
            m, base = self.poll_cmd["arm"](), self.poll_cmd["base"]()
        if self.estopped:
            c.hold()
            return
        if m is not None:
            for a, x in m.arms.items():
                if m.seq != c.arm[a].seq or m.stamp_ns != c.arm[a].stamp_ns:
                    c.set_arm(a, x.q_ref, x.qd_ref, m.stamp_ns, m.seq)
                    self._e2e(a, x.origin_ns, t_now)
        if base is not None:
            c.set_base(base.v, base.wz, base.stamp_ns, base.seq)
            self._e2e("base", base.origin_ns, t_now)

    def _e2e(self, path: str, origin_ns: int, t_now: int) -> None:
        """End-to-end latency: operator message publish -> the first command built on it applied here (the
        controllers hold an operator input over the ticks between operator ticks; those are not latency)."""
        if origin_ns and origin_ns != self.e2e_origin.get(path):
            self.e2e_origin[path] = origin_ns
            self.e2e.append(t_now - origin_ns)

    def _publish(self) -> None:
        c = self.core
        self.stamp_ns = c.stamp_ns
        st = c.joint_state()
        self.pub_state.send(JointState, stamp_ns=c.stamp_ns, **st,
                            applied_arm_seq={a: r.seq for a, r in c.arm.items()}, applied_base_seq=c.base.seq)
        if c.k % self.scene_every == 0:
            self.pub_scene.send(SceneState, stamp_ns=c.stamp_ns, **c.scene_state())

    def _step(self) -> None:
        self._apply_pending(time.monotonic_ns())
        self.core.step()
        self.ticks += 1
        if not self.core.finite():
            raise RuntimeError("simulation diverged: MuJoCo found a NaN, an infinity or a huge value in qpos, qvel or "
                               "qacc (and reset its state)")

    def _done(self) -> bool:
        d = self.cfg.duration_s
        return self.stop_event.is_set() or (d > 0 and self.core.stamp_ns >= d * 1e9)

    def main(self) -> None:
        (self._lockstep if self.lockstep else self._realtime)()

    def _realtime(self) -> None:
        # a sim (re)started in a running graph: its direct links to the services up before its first state, or the
        # recorder can lose some of the first ones at the switch from the router's route (`wait_direct_links`)
        t0 = time.monotonic()
        want, linked = wait_direct_links(self.session, [self.keys])
        if want:
            log.info("linked directly to %d of the %d services up in %.2f s", linked, want, time.monotonic() - t0)
        dt = self.graph.dt
        t_next = time.perf_counter()
        while not self._done():
            with self.lock:
                if self.cfg.paused:
                    self._wait_unpaused()
                    t_next = time.perf_counter()
                self._publish()
            p = pace(t_next, time.perf_counter(), dt)  # (a stall: the schedule starts over, no burst to catch up)
            self.late += p.late
            if p.stall_s:
                self.missed += p.missed
                self.stalls += 1
                self.stall_max_s = max(self.stall_max_s, p.stall_s)
            t_next = p.t_next
            with self.lock:
                self._step()
            rem = t_next - time.perf_counter()
            if rem > 0:
                time.sleep(rem)

    def _participants(self) -> set[str]:
        return set(self.cfg.lockstep_participants) & self.alive

    def _lockstep(self) -> None:
        want = set(self.cfg.lockstep_participants)
        deadline = time.monotonic() + self.cfg.lockstep_start_timeout_s
        with self.lock:
            while not want <= self.alive and not self.stop_event.is_set():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"lockstep: participants never came up: {sorted(want - self.alive)}")
                self.cv.wait(0.1)
        log.info("lockstep: participants %s up, stepping", sorted(want))
        while not self._done():
            with self.lock:
                self._wait_unpaused()
                self._publish()
                k_ns = self.core.stamp_ns
                t_wait = time.monotonic()
                while not self.stop_event.is_set():
                    parts = self._participants()
                    if all(self.got.get(p, -1) >= k_ns for p in parts):
                        break
                    self.cv.wait(0.05)
                    if time.monotonic() - t_wait > 2.0:  # a late joiner missed tick k: nudge with state again
                        self.count("lockstep_nudges")
                        log.warning("lockstep: waiting for %s at t=%.3f s; re-publishing state",
                                    sorted(p for p in parts if self.got.get(p, -1) < k_ns), k_ns / 1e9)
                        self._publish()
                        t_wait = time.monotonic()
                if self.stop_event.is_set():
                    break
                self._step()
        with self.lock:
            self._publish()  # the final state

    def diag(self):
        # the clock's counts, read here once a diag rather than copied into the counters every tick
        self.counters.update(ticks=self.ticks, sim_time_s=self.core.stamp_ns / 1e9)
        if not self.lockstep:
            self.counters.update(late_ticks=self.late, missed_ticks=self.missed, stalls=self.stalls,
                                 stall_max_ms=round(self.stall_max_s * 1e3, 1))
        g = self.core.guard.counters()
        before = {k: self.counters.get(k, 0) for k in ("tip_stops", "contact_cut_ticks")}
        self.counters.update(g)
        # ticks the arm drives' following-error bound held a reference back (sim.arm_lead_max_rad), both arms
        self.counters["arm_lead_ticks"] = sum(d.lead_ticks for d in self.core.drives.arm.values())
        # ticks the arms yielded while the robot was tipping (the tip watch), both arms
        self.counters["arm_yield_ticks"] = sum(d.yield_ticks for d in self.core.drives.arm.values())
        if g["tip_stops"] > before["tip_stops"]:
            log.warning("base guard: brought the base to rest %d time(s) since the last diag: its tipping margin "
                        "was below %.3f m (least seen %.3f m)", g["tip_stops"] - before["tip_stops"],
                        self.cfg.tip_margin_m, g["tip_margin_min_m"])
        if g["contact_cut_ticks"] > before["contact_cut_ticks"]:
            log.warning("base guard: cut the base's motion into a contact on %d tick(s) since the last diag "
                        "(net contact force up to %.0f N; bound %.0f N)", g["contact_cut_ticks"] -
                        before["contact_cut_ticks"], g["contact_force_peak_n"], self.cfg.contact_force_max_n)
        d = super().diag()
        if self.e2e:
            d.latency["e2e"] = latency_stats(self.e2e)
            self.e2e.clear()
        return d
