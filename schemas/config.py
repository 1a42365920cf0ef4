"""Configuration: one TOML file per graph (in `deploy/`), decoded into these Structs.

Defaults live here and nowhere else. Structs reject unknown fields; units are in field comments.
Each service reads the whole graph file (so it is validated once, the same way everywhere) and takes its part.
The subset a service can change live through `params/<service>` is its own section; fields that cannot
change at run time are listed in `FROZEN_FIELDS`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import msgspec
from msgspec import Meta, Struct

from .graph import LOCKSTEP_PARTICIPANTS, NODES, WATCH_HZ
from .keys import ARMS, DEFAULT_ROBOT, ESTOP, ESTOP_OPERATOR, check_name

NEVER_DROPPED = frozenset({ESTOP, ESTOP_OPERATOR})  # published with BLOCK in real time too (`GraphConfig.blocks`)

Pos = Annotated[float, Meta(ge=0.0)]
V3 = Annotated[list[Annotated[float, Meta(ge=-1e6, le=1e6)]], Meta(min_length=3, max_length=3)]
Clock = Literal["realtime", "lockstep"]


# Services renamed by a contract change: old name -> new (a recorded graph config names the old ones).
RENAMED_SERVICES = {"arm_left": "arm", "arm_right": "arm"}  # one arm admittance controller for both arms


class Cfg(Struct, kw_only=True, forbid_unknown_fields=True):
    pass


def _nonneg3(name: str, v: list[float]) -> None:
    if len(v) != 3 or any((not math.isfinite(x)) or x < 0 for x in v):
        raise ValueError(f"{name} must be 3 finite values >= 0, got {v}")


class ZenohConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """How every service opens its Zenoh session. Default: peers on loopback that meet at the graph's
    router (`connect`), listen on a free loopback port, and talk peer to peer (gossip); multicast off.
    Across hosts (deploy/two-host): the robot's services are peers that authenticate (`user`, `password`)
    and check who connects to them (`users_file`); the operator's are clients of their own router.
    File paths are used as written: relative ones are relative to the directory the launcher runs in."""

    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    multicast: bool = False
    lease_ms: Annotated[int, Meta(ge=500)] = 2000  # link lease: a hung peer is noticed within this [ms]
    # keep-alives per lease on a link that carries nothing else (Zenoh's default: 4)
    keep_alive: Annotated[int, Meta(ge=1, le=100)] = 10
    # client mode: how long opening a session waits for the router [ms]; 0: fail at once, -1: forever
    connect_timeout_ms: Annotated[int, Meta(ge=-1)] = 0
    # Zenoh's shared memory for messages over 3 kB to peers on the same host (Zenoh's default: on). Off: every
    # message here is a few kB at most, sent a few hundred times a second, where the cost is the wake-up, not the
    # copy; and its watchdog threads (SCHED_FIFO 1, set by Zenoh) would run beside the control path's, and its
    # segments outlive a killed process in /dev/shm
    shared_memory: bool = False
    config_file: str = ""  # optional JSON5 file merged first (anything the fields below do not cover)
    user: str = ""  # user/password authentication, presented to whoever this session connects to; empty: none
    password: str = ""
    # "user:password" lines: who may connect to this session's listeners (a peer's: peers that present
    # credentials can only link to each other if they check them); empty: anyone
    users_file: str = ""
    tls_root_ca: str = ""  # PEM CA that the other side's TLS certificate must chain to (tls/ endpoints)
    tls_certificate: str = ""  # PEM certificate this session presents on TLS links (mutual TLS)
    tls_private_key: str = ""  # its PEM private key
    tls_mtls: bool = False  # mutual TLS: present tls_certificate, and require one from whoever connects


class RouterConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """The graph's Zenoh router (a Python zenoh session in router mode, started by the launcher).
    Across hosts (deploy/two-host) the robot's router also listens on TLS, checks users (`users_file`) and
    applies an access-control list (in `config_file`); the operator's router links to it (`connect`) over
    mutual TLS with the operator's credentials (`user`, `password`). Paths as in ZenohConfig."""

    enabled: bool = True
    listen: list[str] = msgspec.field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = []  # routers to link to (e.g. "tls/robot.lab:7448"); retried until they answer
    config_file: str = ""  # JSON5 merged first (access control; anything the fields below do not cover)
    users_file: str = ""  # "user:password" lines: who may connect; empty: anyone
    user: str = ""  # credentials this router presents to the routers in `connect`; empty: none
    password: str = ""
    tls_root_ca: str = ""  # PEM CA that TLS peers' certificates must chain to (the server's; with mTLS the client's)
    tls_certificate: str = ""  # PEM certificate presented on TLS links: when listening and, with mTLS, connecting
    tls_private_key: str = ""  # its PEM private key
    tls_mtls: bool = False  # mutual TLS: require a client certificate (listening) / present one (connecting)


# What the legs reach [m]: pelvis height change from home with the wheels in place. The squat IK table of
# locoman.core.model covers it; tests/test_model.py checks that it stays inside the leg joint limits.
SQUAT_REACH = (-0.20, 0.10)


def base_limits() -> tuple[float, float]:
    """The model's base command range: (planar speed [m/s], yaw rate [rad/s]), its base actuators' ctrlrange."""
    from locoman.robot_models import actuator_ctrlrange

    return actuator_ctrlrange("base_x")[1], actuator_ctrlrange("base_yaw")[1]


class SimConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    # the base: "wheels", a free-floating pelvis on its four steered, driven wheels (the locomotion layer of
    # sim/locomotion.py); "ideal", planar base joints servoed to the twist (no slip, no steering; fast tests)
    base: Literal["wheels", "ideal"] = "wheels"
    scene: str = ""  # MJCF path (its base must be sim.base's); empty: robot_models/centauro/scene_wheels.xml
    # (wheels) or scene.xml (ideal)
    scene_rate_hz: Annotated[float, Meta(gt=0, le=1000)] = 100.0  # state/scene rate [Hz]
    cmd_timeout_s: Annotated[float, Meta(gt=0, le=10)] = 0.1  # commands expire after this [s] (CartesI/O TTL)
    # planar pelvis speed clamp [m/s] and yaw rate clamp [rad/s]; default: the model's base actuator range
    # (robot_models/centauro: CartesI/O's default Cartesian limits)
    base_v_max: Annotated[float, Meta(gt=0, le=5)] = msgspec.field(default_factory=lambda: base_limits()[0])
    base_wz_max: Annotated[float, Meta(gt=0, le=5)] = msgspec.field(default_factory=lambda: base_limits()[1])
    squat_rate_max: Annotated[float, Meta(gt=0, le=1)] = 0.2  # pelvis height rate clamp [m/s]
    # pelvis height range around home [m]: within what the legs reach (SQUAT_REACH), with a margin by default
    squat_min: Annotated[float, Meta(le=0, ge=SQUAT_REACH[0])] = -0.15
    squat_max: Annotated[float, Meta(ge=0, le=SQUAT_REACH[1])] = 0.05
    # the drives' own acceleration limits on the realised twist (locoman.sim.drives), above the base
    # controller's (base.a_max, per axis: hypot(4, 4) = 5.7 m/s^2 planar), so they bind only on what it would not send
    base_a_max: Annotated[float, Meta(gt=0, le=50)] = 6.0  # planar [m/s^2]
    base_alpha_max: Annotated[float, Meta(gt=0, le=100)] = 10.0  # yaw [rad/s^2]
    squat_a_max: Annotated[float, Meta(gt=0, le=20)] = 2.5  # pelvis height [m/s^2]
    # The robot side's guard on the base (locoman.sim.drives.BaseGuard), whatever the base is sent. Contact: the net
    # horizontal force the world (not the floor) exerts on the robot; from contact_force_soft_n on, the base's motion
    # into it is cut, linearly, to none at contact_force_max_n [N] (along it and away stay free). Tipping: the
    # distance [m] from the centre of pressure of the wheels' loads to the nearest edge of their support polygon;
    # below tip_margin_m for 0.1 s the base comes to rest, gently, until it has been 2 x tip_margin_m for 0.5 s.
    # 0 turns the watch off.
    contact_force_soft_n: Annotated[float, Meta(gt=0, le=5000)] = 150.0
    contact_force_max_n: Annotated[float, Meta(gt=0, le=5000)] = 250.0
    tip_margin_m: Annotated[float, Meta(ge=0, le=0.15)] = 0.05
    # The arm drives' following-error bound (locoman.sim.drives.ArmDrive.track): the servos' reference runs no further
    # than this ahead of the measured joint position [rad], so a joint the world holds back is pushed with at most its
    # kp x this (robot_models/centauro: kp 500 Nm/rad on joints 1-4, 100 on 5-6; at 1 rad it never binds: the servos'
    # torque saturates at 0.3 rad)
    arm_lead_max_rad: Annotated[float, Meta(gt=0, le=1)] = 0.1
    # Lockstep: tick k+1 is stepped only once these services' commands for tick k have arrived
    # (a participant whose liveliness token is gone is not waited for).
    # (the names of the per-arm services before one `arm` service drove both, in recorded configs, read as `arm`)
    lockstep_participants: list[str] = msgspec.field(default_factory=lambda: list(LOCKSTEP_PARTICIPANTS))
    lockstep_start_timeout_s: Annotated[float, Meta(gt=0)] = 60.0  # wait for participants at start [s]
    duration_s: Annotated[float, Meta(ge=0)] = 0.0  # stop after this much sim time; 0: run until stopped
    paused: bool = False  # hold the clock (no ticks) until a params change sets paused = false

    def __post_init__(self) -> None:
        ps = [RENAMED_SERVICES.get(p, p) for p in self.lockstep_participants]
        self.lockstep_participants = list(dict.fromkeys(ps))
        if self.contact_force_soft_n >= self.contact_force_max_n:
            raise ValueError(f"sim.contact_force_soft_n = {self.contact_force_soft_n} N must be below "
                             f"sim.contact_force_max_n = {self.contact_force_max_n} N")


class Thresholds(Cfg, kw_only=True, forbid_unknown_fields=True):
    """Per-axis thresholds of Eq. 5 (x, y, z of torso_2): w = 1 above d + delta, 0 below d - delta.
    d = delta = 0 keeps that axis with the arm always (Sec. IV-B)."""

    d: V3 = msgspec.field(default_factory=lambda: [0.16, 0.16, 0.16])  # [m/rad] (or normalised)
    delta: V3 = msgspec.field(default_factory=lambda: [0.04, 0.04, 0.04])  # [m/rad]

    def __post_init__(self) -> None:
        _nonneg3("d", self.d)
        _nonneg3("delta", self.delta)
        for i, (d, dl) in enumerate(zip(self.d, self.delta, strict=True)):
            if dl > d:
                raise ValueError(f"delta[{i}]={dl} > d[{i}]={d}: need 0 <= delta <= d")


def _thr() -> dict[str, Thresholds]:
    return {a: Thresholds() for a in ARMS}


class VtrConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    thresholds: dict[str, Thresholds] = msgspec.field(default_factory=_thr)
    normalised: bool = False  # weights from beta / beta_max (Sec. II) instead of raw beta
    beta_max: dict[str, V3] = {}  # [m/rad] per arm; empty: estimated at start by sampling
    ellipsoid_every: Annotated[int, Meta(ge=1, le=1000)] = 10  # ticks between ellipsoid updates (display only)
    # The blocked-arm option ("off": the paper, whose Eq. 4 reads only J; the README says why it is the default).
    # Along each axis the operator commands, beta is that of the Jacobian with each joint's column weighted by the room
    # the joint has left the way the hand must go (locoman.core.vtr), so where the arm cannot move the hand further
    # along an axis whose VTR is high, beta falls there and by Eq. 5 the base takes that axis. "limits": the room to
    # the joint's limit in the least-norm motion along the axis (limit_weighted_vtr); "reach": the room to where the
    # arm's admittance (Eq. 7, `arm.K`, `arm.q_eq`) holds the joint against the operator's push, or to its limit
    # (reach_weighted_vtr; a velocity input: as "limits"). vtr then reads the operator's input (in lockstep it waits
    # for each operator tick's, as the controllers do). `beta` in `vtr` stays Eq. 4's; `beta_used` is what Eq. 5 read.
    # "stall": beta is 0 (every axis) while the operator pushes at least `stall_on` of their largest
    # push (ingest.k_cam * ingest.operator.r_max) and the hand, by the arm's own joints, has got no further along it
    # than `stall_speed_mps * stall_s` past its furthest point for `stall_s` (its progress: a hand that swings where
    # it is held counts); until the push falls below `stall_off` of it or turns, or the base is blocked too
    # (`stall_base_s`) (PushStall). Experimental (vtr warns as it starts; README, "The blocked arm").
    blocked_arm: Literal["off", "limits", "reach", "stall"] = "off"
    limit_margin_rad: Annotated[float, Meta(gt=0, le=1)] = 0.1  # [rad] room below which a joint's column weighs less
    stall_on: Annotated[float, Meta(gt=0, le=1)] = 0.9  # [-] of the operator's largest push: a stall can latch
    stall_off: Annotated[float, Meta(gt=0, le=1)] = 0.6  # [-] of it: below, the latch lets go
    stall_speed_mps: Annotated[float, Meta(ge=0, le=1)] = 0.02  # [m/s] held: progress along the push slower than this
    stall_s: Annotated[float, Meta(ge=0, le=10)] = 0.3  # [s] for this long: latched
    # [s] latched, the pelvis no further along the push than stall_speed_mps * this for this long (the base blocked
    # too: the squat at the end of its range, its motion into a wall cut): the latch lets go until the push eases or
    # turns; 0: never
    stall_base_s: Annotated[float, Meta(ge=0, le=10)] = 1.0
    command_min_n: Annotated[float, Meta(ge=0, le=100)] = 1.0  # [N] |f_i| below it: axis i is not commanded

    def __post_init__(self) -> None:
        bad = set(self.thresholds) - set(ARMS)
        if bad:
            raise ValueError(f"unknown arm(s) {sorted(bad)} in thresholds; valid: {list(ARMS)}")
        for a in ARMS:
            self.thresholds.setdefault(a, Thresholds())
        if self.stall_off > self.stall_on:
            raise ValueError(f"vtr.stall_off ({self.stall_off}) must not exceed vtr.stall_on ({self.stall_on})")


class ArmConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """TPO joint-space admittance (Eq. 7), per joint diagonal; scalars apply to every joint."""

    M: Annotated[float, Meta(gt=0)] = 0.3  # inertia [kg m^2]
    K: Annotated[float, Meta(ge=0)] = 3.0  # stiffness toward q_eq [Nm/rad]
    D: Annotated[float, Meta(ge=0)] = 4.0  # damping [Nm s/rad]
    q_eq: dict[str, list[float]] = {}  # [rad] per arm; empty: the model's home pose
    input_timeout_s: Annotated[float, Meta(gt=0, le=10)] = 0.1  # older operator input -> zero [s]
    dls_damping: Annotated[float, Meta(gt=0, le=1)] = 0.05  # max damping lambda of the DLS (Eq. 12)
    dls_eps: Annotated[float, Meta(gt=0, le=1)] = 0.04  # singular value below which damping rises
    vel_scale: Annotated[float, Meta(gt=0, le=1)] = 1.0  # fraction of the model's joint speed limits
    # two hands holding one object (object input): each hand's orientation is held where the hold began, at this
    # rate [1/s] (core.dls.held_rotation_rate); 0: free (position only, as Eq. 12 alone)
    object_hold_gain: Annotated[float, Meta(ge=0, le=50)] = 5.0
    # q_ref stays within this of the measured joint position [rad] (core.admittance.bound_lead: no windup against a
    # contact; the robot's drives bound it again, sim.arm_lead_max_rad)
    lead_max_rad: Annotated[float, Meta(gt=0, le=1)] = 0.1


class BaseConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """Base command (Eq. 11 / 12), limits in the pelvis frame."""

    K_nu: V3 = msgspec.field(default_factory=lambda: [0.02, 0.02, 0.01])  # Eq. 11 [(m/s)/N]
    K_cart: V3 = msgspec.field(default_factory=lambda: [0.02, 0.02, 0.01])  # baseline locomotion [(m/s)/N]
    v_max: V3 = msgspec.field(default_factory=lambda: [0.4, 0.4, 0.1])  # [m/s]
    a_max: V3 = msgspec.field(default_factory=lambda: [4.0, 4.0, 2.0])  # [m/s^2]: stops from v_max in 0.1 s
    input_timeout_s: Annotated[float, Meta(gt=0, le=10)] = 0.1  # [s]

    def __post_init__(self) -> None:
        for n in ("K_nu", "K_cart", "v_max", "a_max"):
            _nonneg3(n, getattr(self, n))


class FilterConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """s(.) of Eq. 9: second-order low-pass with a dead zone (the authors' TPO filter: 0.8, 3 Hz)."""

    damping: Annotated[float, Meta(gt=0, le=10)] = 0.8
    bandwidth_hz: Annotated[float, Meta(gt=0, le=200)] = 3.0
    dead_zone_m: Annotated[float, Meta(ge=0, le=0.5)] = 0.005  # [m]


class OperatorModelConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """The scripted/modelled operator (a person driving the hand toward a target)."""

    gain: Annotated[float, Meta(gt=0)] = 1.0  # r = gain * (target - hand), [m/m]
    r_max: Annotated[float, Meta(gt=0, le=1)] = 0.15  # largest displacement a person holds [m]
    reaction_s: Annotated[float, Meta(ge=0, le=2)] = 0.25  # perception delay [s]
    noise_m: Annotated[float, Meta(ge=0, le=0.1)] = 0.003  # tracking noise std [m]
    tolerance_m: Annotated[float, Meta(gt=0)] = 0.03  # target reached
    dwell_s: Annotated[float, Meta(ge=0)] = 0.3  # hold after reaching / pressing [s]
    stall_speed: Annotated[float, Meta(ge=0)] = 0.02  # baseline: hand slower than this [m/s] ...
    stall_s: Annotated[float, Meta(ge=0)] = 0.5  # ... for this long -> switch to locomotion [s]
    switch_s: Annotated[float, Meta(ge=0)] = 1.0  # time a person needs to switch control point [s]
    base_reach_m: Annotated[float, Meta(gt=0)] = 0.3  # baseline: drive the base until the target is this close
    # A person drags the TPO "marionette": besides the proportional part, they keep moving their own hand toward
    # where the robot's hand must go while it is not there (integral action), at a limited speed. 0: off.
    rate_gain: Annotated[float, Meta(ge=0, le=100)] = 0.0  # dr/dt = rate_gain * (target - hand) [1/s]
    speed_max: Annotated[float, Meta(ge=0, le=10)] = 0.0  # the person's hand speed, |dr/dt| <= this [m/s]; 0: any
    dead_band_m: Annotated[float, Meta(ge=0, le=0.5)] = 0.0  # errors below this are not corrected (integral) [m]
    base_gain: Annotated[float, Meta(ge=0)] = 0.0  # baseline, driving the base: r = base_gain * error [m/m]; 0: gain
    stall_push: Annotated[float, Meta(ge=0, le=1)] = 0.0  # baseline: a stall needs |r| >= this * r_max [-]
    # baseline: when the person switches to locomotion. "stall": after the hand stalls (above); "anticipate": as
    # soon as they see the target farther than reach_m (floor plane) from where the hand rests, and on a stall
    # (the best case for the baseline: a person who knows the arm's reach)
    switch_rule: Literal["stall", "anticipate"] = "stall"
    reach_m: Annotated[float, Meta(gt=0)] = 0.4  # anticipate: the arm's reach from its rest point [m]

    def __post_init__(self) -> None:
        if self.switch_rule == "anticipate" and self.base_reach_m >= self.reach_m:
            raise ValueError(f"operator.base_reach_m ({self.base_reach_m}) must be below reach_m ({self.reach_m}):"
                             " the anticipating operator would switch back and forth")


class IngestConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    source: Literal["script", "file", "udp", "zenoh", "none"] = "script"
    arms: list[str] = msgspec.field(default_factory=lambda: ["left"])  # arms the operator drives
    mode: Literal["shared", "baseline"] = "shared"
    k_cam: Annotated[float, Meta(ge=0, le=1e4)] = 200.0  # Eq. 9 gain [N/m]
    # operator input rate [Hz], a tracker's: ingest runs on every n-th state tick, n = round(control rate /
    # rate_hz), and the controllers hold its input in between; 0: every tick
    rate_hz: Annotated[float, Meta(ge=0, le=2000)] = 0.0
    filter: FilterConfig = msgspec.field(default_factory=FilterConfig)
    tracking_timeout_s: Annotated[float, Meta(gt=0)] = 0.1  # device samples older than this: tracking lost
    script: str = ""  # scenario/script file (TOML) for source=script; empty: the reaching task, looped
    file: str = ""  # recorded displacement file (JSON lines {"t": s, "arm":..., "r": [..]}) for source=file
    udp_host: str = "127.0.0.1"
    udp_port: Annotated[int, Meta(ge=0, le=65535)] = 9870  # UDP JSON pose stream; 0: a free port
    loop: bool = True  # replay the script/file over and over
    operator: OperatorModelConfig = msgspec.field(default_factory=OperatorModelConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        for a in self.arms:
            if a not in ARMS:
                raise ValueError(f"unknown arm {a!r} in ingest.arms; valid: {list(ARMS)}")


class RecorderConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """MCAP recording of everything under `locoman/<robot>/**` (see `locoman.recorder`)."""

    out: str = "sessions/{robot}-{time}.mcap"  # {robot}, {time} are expanded; an existing file is never overwritten
    # the robots recorded (each one's locoman/<robot>/**), into one file with a channel per key: several robots
    # on one Zenoh network, one recorder; empty: the graph's robot
    robots: list[str] = []
    flush_s: Annotated[float, Meta(gt=0, le=10)] = 0.5  # chunk flush period: a crash loses at most this [s]
    split_mb: Annotated[float, Meta(ge=0)] = 0.0  # start a new file past this size [MB]; 0: no split
    split_s: Annotated[float, Meta(ge=0)] = 0.0  # start a new file after this long [s]; 0: no split
    exclude: list[str] = []  # stream globs not recorded (fnmatch: `*` also matches `/`), e.g. "diag/*"
    validate: bool = True  # decode every message as its stream's type; failures are counted (still recorded)
    queue_max: Annotated[int, Meta(ge=1000)] = 200_000  # messages buffered before the recorder pushes back [msgs]

    def __post_init__(self) -> None:
        for r in self.robots:
            check_name("robot", r)


class PanelConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """The operator's browser panel (viser): http://<host>:<port>/."""

    host: str = "127.0.0.1"  # bind address ("0.0.0.0": every interface)
    port: Annotated[int, Meta(ge=0, le=65535)] = 8080  # 0: a free port (the log prints the URL)
    rate_hz: Annotated[float, Meta(gt=0, le=120)] = 30.0  # scene update rate [Hz]
    # nice value of all the panel's threads and of its session's autogroup (under the launcher); > 0 on a robot
    # computer whose browsers are elsewhere: when the cores are busy, rendering yields to the control loop.
    # Keep 0 with a browser on the same machine: a busy local browser would starve the panel.
    nice: Annotated[int, Meta(ge=0, le=19)] = 0
    # SCHED_IDLE for all the panel's threads (Linux) and nice 19 for its session's autogroup: they run only on
    # CPU nothing else wants. The robot computer's choice when its browsers are elsewhere (overrides nice);
    # not with a browser on the same machine (it starves).
    idle: bool = False
    plot_s: Annotated[float, Meta(gt=0, le=60)] = 5.0  # plot window [s]
    plot_rate_hz: Annotated[float, Meta(gt=0, le=60)] = 10.0  # plot refresh rate [Hz]
    handle_gain: Annotated[float, Meta(gt=0)] = 1.0  # displacement per handle offset [m/m]
    handle_r_max: Annotated[float, Meta(gt=0, le=5)] = 0.3  # largest displacement a handle sends [m]
    handle_rate_hz: Annotated[float, Meta(gt=0, le=200)] = 40.0  # operator/<arm>/raw rate while dragging [Hz]
    handle_scale: Annotated[float, Meta(gt=0, le=2)] = 0.12  # drag handle size [m]
    vtr_scale: Annotated[float, Meta(gt=0, le=10)] = 0.5  # drawn ellipsoid radius / VTR arrow per VTR [m per m/rad]
    force_scale: Annotated[float, Meta(gt=0, le=1)] = 0.005  # operator force arrow length [m/N]
    arrow_max_m: Annotated[float, Meta(gt=0, le=5)] = 0.5  # longest operator force arrow [m]
    base_vel_scale: Annotated[float, Meta(gt=0, le=10)] = 1.5  # base velocity arrow length [m per m/s]
    params_timeout_s: Annotated[float, Meta(gt=0, le=30)] = 2.0  # wait for a params reply [s]
    camera_position: V3 = msgspec.field(default_factory=lambda: [-0.7, -1.6, 1.75])  # initial camera [m] world
    camera_look_at: V3 = msgspec.field(default_factory=lambda: [0.7, 0.2, 0.95])  # [m] world


class FoxgloveConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    """The live Foxglove WebSocket server (the `foxglove` service): ws://<host>:<port>, Foxglove's
    "Foxglove WebSocket" connection. It draws with the panel's scales (`[panel]`)."""

    host: str = "127.0.0.1"  # bind address ("0.0.0.0": every interface)
    port: Annotated[int, Meta(ge=0, le=65535)] = 8765  # Foxglove's default; 0: a free port (in the log and diag)
    rate_hz: Annotated[float, Meta(gt=0, le=120)] = 30.0  # scene update rate while a client subscribes [Hz]
    nice: Annotated[int, Meta(ge=0, le=19)] = 0  # as panel.nice
    idle: bool = False  # as panel.idle


class ServiceLaunch(Cfg, kw_only=True, forbid_unknown_fields=True):
    enabled: bool | None = None  # None: the service's default (its `enabled` in schemas/graph.py)
    restart: Literal["never", "on-failure", "always"] = "on-failure"
    max_restarts: Annotated[int, Meta(ge=0)] = 3
    host: str = "local"  # placement label; the launcher starts only services for its --host


# The default control rate [Hz] of every graph (deploy/local.toml and deploy/launch.sh take it from here): the
# highest rate the reference 2-core machine holds with the recorder on, every criterion of `locoman.shell.rate`,
# as `locoman bench graph --recorder --find-rate` measures it (the README's Performance section says how).
CONTROL_RATE_HZ = 500.0
# SCHED_FIFO priority of the control path in a real-time graph (GraphConfig.rt_priority's default): a robot's control
# loop gets one (ros2_control's default is 50); below the kernel's own threaded interrupts (50)
RT_PRIORITY = 20
VIEW_RATE_HZ = 60.0  # [Hz] GraphConfig.view_rate_hz's default (a Replayer made without a graph uses it too)


class GraphConfig(Cfg, kw_only=True, forbid_unknown_fields=True):
    robot: str = DEFAULT_ROBOT
    clock: Clock = "realtime"
    rate_hz: Annotated[float, Meta(gt=0, le=10000)] = CONTROL_RATE_HZ  # control rate [Hz] (the launcher says if held)
    # The view mirrors (`@view/<stream>`, schemas/keys.py) carry the newest message at most this often [Hz]:
    # what the panel (30 Hz) and other displays subscribe to instead of the 1 kHz streams.
    view_rate_hz: Annotated[float, Meta(gt=0, le=1000)] = VIEW_RATE_HZ
    zenoh: ZenohConfig = msgspec.field(default_factory=ZenohConfig)
    router: RouterConfig = msgspec.field(default_factory=RouterConfig)
    sim: SimConfig = msgspec.field(default_factory=SimConfig)
    vtr: VtrConfig = msgspec.field(default_factory=VtrConfig)
    arm: ArmConfig = msgspec.field(default_factory=ArmConfig)
    base: BaseConfig = msgspec.field(default_factory=BaseConfig)
    ingest: IngestConfig = msgspec.field(default_factory=IngestConfig)
    recorder: RecorderConfig = msgspec.field(default_factory=RecorderConfig)
    panel: PanelConfig = msgspec.field(default_factory=PanelConfig)
    foxglove: FoxgloveConfig = msgspec.field(default_factory=FoxgloveConfig)
    launch: dict[str, ServiceLaunch] = {}  # per service name: enabled, restart policy, host
    alive_timeout_s: Annotated[float, Meta(gt=0)] = 30.0  # launcher: wait for each service's liveliness
    # Whether a clear on `estop/operator` (the operator's panel, `locoman estop --operator`) clears the e-stop.
    # False: the operator engages it and only the robot side (`estop`) clears it; each service reads its own
    # graph file at launch, so the robot side's is what counts (deploy/two-host/robot.toml).
    operator_clears_estop: bool = True
    # In real time, every thread of the control path's services (the `realtime` nodes of schemas/graph.py: sim,
    # vtr, arm, base, ingest) runs SCHED_FIFO at this priority (1-99; 0: normal scheduling), so that the recorder,
    # the panel and whatever else runs on the machine take only the CPU the control loop leaves, and never delay a
    # tick's chain. Linux's default keeps 5 % of each core for the rest (kernel.sched_rt_runtime_us; some machines,
    # this project's VM among them, keep none), so a rate the machine cannot hold leaves little else running. Needs
    # CAP_SYS_NICE (root, or `ulimit -r`); refused, each service warns and runs at normal priority (diag
    # `rt_priority` 0). Fixed at launch; lockstep graphs never use it.
    rt_priority: Annotated[int, Meta(ge=0, le=99)] = RT_PRIORITY

    def __post_init__(self) -> None:
        check_name("robot", self.robot)
        if self.ingest.rate_hz > self.rate_hz:
            raise ValueError(f"ingest.rate_hz {self.ingest.rate_hz} is above the control rate {self.rate_hz}")
        if self.operator_every * self.dt >= min(self.arm.input_timeout_s, self.base.input_timeout_s):
            raise ValueError(f"ingest.rate_hz {self.ingest.rate_hz}: its period is not below the controllers' "
                             "input timeout (arm/base input_timeout_s), so every input would count as stale")

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.rate_hz

    @property
    def dt_ns(self) -> int:
        """Control period [ns]; tick k has stamp_ns = k dt_ns."""
        return int(round(self.dt * 1e9))

    @property
    def scene_every(self) -> int:
        """The sim publishes `state/scene` on the ticks k with k % scene_every == 0 (from sim.scene_rate_hz), right
        after that tick's `state/joints`."""
        return max(1, int(round(self.rate_hz / self.sim.scene_rate_hz)))

    def scene_tick_ns(self, stamp_ns: int) -> int:
        """The stamp [ns] of the newest `state/scene` published at or before tick `stamp_ns`."""
        period = self.scene_every * self.dt_ns
        return stamp_ns - stamp_ns % period

    @property
    def operator_every(self) -> int:
        """Ingest runs on the ticks k with k % operator_every == 0 (from ingest.rate_hz; 0: every tick)."""
        r = self.ingest.rate_hz
        return 1 if r <= 0 else max(1, round(self.rate_hz / r))

    @property
    def operator_copies(self) -> bool:
        """Whether the `operator_rate` inputs (schemas/graph.py) come from their streams' operator-rate copies
        (`@op/<stream>`, schemas/keys.py: the messages of operator ticks only): in real time, with the operator
        below the control rate. In lockstep every state is taken (a repeated one is the sim's nudge to answer
        again), and an operator at the control rate needs every one."""
        return self.clock == "realtime" and self.operator_every > 1

    def blocks(self, stream: str) -> bool:
        """The congestion control of the services' publisher of `stream` (`Service.publisher`): BLOCK for the
        e-stops (NEVER_DROPPED) and in lockstep, where every message is part of the tick and a slow subscriber (the
        recorder of an evaluation) slows the whole graph, which is what lockstep is; DROP for the rest in real time,
        where the control loop never waits on a subscriber: Zenoh drops a message for a link whose queue stays full
        (after its `wait_before_drop`, 1 ms), so a recorder left too little CPU loses messages (counted as gaps, by
        seq) instead of stalling the sim. With BLOCK such a recorder froze a 250 Hz graph's sim for 4.4 s (the queue
        full, `put` waits up to Zenoh's `wait_before_close`, 5 s). rmw_zenoh (ROS 2) publishes every topic but
        TRANSIENT_LOCAL + KEEP_ALL with DROP for the same reason; the two-host routers already forward with DROP (but
        the operator router sends the operator's e-stop with BLOCK: deploy/two-host/operator-router.json5)."""
        return self.clock == "lockstep" or stream in NEVER_DROPPED

    @property
    def watch_copies(self) -> bool:
        """Whether the `watch` inputs (schemas/graph.py) come from their streams' watch copies (`@watch/<stream>`,
        schemas/keys.py: the newest message at most WATCH_HZ): in real time, above that rate. In lockstep they are
        not taken at all."""
        return self.clock == "realtime" and WATCH_HZ < self.rate_hz

    def operator_tick_ns(self, stamp_ns: int) -> int:
        """The stamp [ns] of the operator tick in effect at tick `stamp_ns` (the newest one not after it)."""
        period = self.operator_every * self.dt_ns
        return stamp_ns - stamp_ns % period


# Service name -> the section of GraphConfig it owns (and may change live through params): from the graph.
SECTIONS = {n.name: n.section for n in NODES if n.section}
# Fields that cannot change while running. The sim's duration_s ends a run: not an operator's param.
FROZEN_FIELDS = {"sim": {"scene", "lockstep_participants", "duration_s", "base"}, "vtr": {"blocked_arm"},
                 "ingest": {"source", "udp_host", "udp_port", "script", "file", "arms", "rate_hz"},
                 "panel": {"host", "port", "nice", "idle"}, "foxglove": {"host", "port", "nice", "idle"},
                 "recorder": {"out", "robots"}}


# Fields an older graph file may still set, removed (nothing reads them now, and none changes what a graph
# computes: only where or how fast it runs): (section, field) -> what to do.
REMOVED_FIELDS = {
    ("sim", "seed"): "the sim draws no random numbers, and ingest.seed seeds the modelled operator",
    ("arm", "input"): "each operator message names its input, the `input` of operator/<arm>/force",
    ("sim", "rt_priority"): "the graph's own `rt_priority` now covers every thread of the control path, not only "
                            "the sim's stepping thread",
}


# Safety bounds fixed at launch: at run time (`params/<service>`) these may only move to the safe side of their
# value in the graph file: "max" not above it (per element for vectors), "min" not below it, "clear" only to
# False (a run the graph file starts paused may be started; nothing pauses it again).
LAUNCH_BOUNDS: dict[str, dict[str, Literal["max", "min", "clear"]]] = {
    "sim": {"cmd_timeout_s": "max", "base_v_max": "max", "base_wz_max": "max", "squat_rate_max": "max",
            "base_a_max": "max", "base_alpha_max": "max", "squat_a_max": "max", "squat_min": "min",
            "squat_max": "max", "paused": "clear", "contact_force_soft_n": "max", "contact_force_max_n": "max",
            "tip_margin_m": "min", "arm_lead_max_rad": "max"},
    "base": {"v_max": "max", "a_max": "max", "input_timeout_s": "max"},
    "arm": {"input_timeout_s": "max", "vel_scale": "max", "lead_max_rad": "max"},
}


def beyond_launch_bounds(section: str, launch: dict, new: dict) -> list[str]:
    """The fields of `new` (a section's params, as builtins) that leave the bounds its `launch` values fix
    (LAUNCH_BOUNDS), as texts; empty: within them."""
    out = []
    for f, kind in LAUNCH_BOUNDS.get(section, {}).items():
        if f not in new or new[f] == launch.get(f):
            continue
        lim, v = launch[f], new[f]
        pairs = list(zip(v, lim, strict=True)) if isinstance(v, list) else [(v, lim)]
        if kind == "clear":
            ok = v is False
        elif kind == "max":
            ok = all(x <= b for x, b in pairs)
        else:
            ok = all(x >= b for x, b in pairs)
        if not ok:
            what = {"max": "above", "min": "below", "clear": "set from"}[kind]
            out.append(f"{section}.{f} = {v} is {what} its launch value {lim}")
    return out


def validate_change(section: str, cfg: Struct, launch: dict, upd: object) -> Struct:
    """A run-time params change `upd` (decoded JSON) of `section`, whose params in force are `cfg` and whose
    graph-file values are `launch`: the new params, or ValueError saying why not (not an object, a frozen
    field, an invalid value, beyond LAUNCH_BOUNDS)."""
    if not isinstance(upd, dict):
        raise ValueError("params change must be a JSON object")
    cur = msgspec.to_builtins(cfg)
    frozen = FROZEN_FIELDS.get(section, set()) & set(upd)
    if any(upd[k] != cur.get(k) for k in frozen):
        raise ValueError(f"fields {sorted(frozen)} of {section} cannot change at run time")
    try:
        new = msgspec.convert(merge(cur, upd), type(cfg))
    except msgspec.ValidationError as e:
        raise ValueError(f"invalid params for {section}: {e}") from e
    if beyond := beyond_launch_bounds(section, launch, msgspec.to_builtins(new)):
        raise ValueError(f"beyond the bounds fixed at launch: {'; '.join(beyond)}")
    return new


def load_graph(path: str | Path | None = None, overrides: dict | None = None) -> GraphConfig:
    """Decode a graph TOML file (None: the default graph) and apply nested `overrides` (a dict)."""
    from locoman.deploy import DEFAULT_GRAPH

    p = Path(path) if path else DEFAULT_GRAPH
    raw = msgspec.toml.decode(p.read_bytes()) if p.suffix == ".toml" else msgspec.json.decode(p.read_bytes())
    if overrides:
        raw = merge(raw, overrides)
    for (sec, name), why in REMOVED_FIELDS.items():
        if isinstance(raw.get(sec), dict) and name in raw[sec]:
            raise msgspec.ValidationError(f"`{sec}.{name}` is no longer a graph field ({why}); remove it - at "
                                          f"`$.{sec}.{name}`")
    return msgspec.convert(raw, GraphConfig)


def without_removed(recorded: dict) -> tuple[dict, list[str]]:
    """A graph config as an older version recorded it, without the REMOVED_FIELDS (none changes what the graph
    computes, so a re-simulation of the recording behaves the same without them), and what was dropped."""
    out, dropped = dict(recorded), []
    for sec, name in REMOVED_FIELDS:
        if isinstance(out.get(sec), dict) and name in out[sec]:
            out[sec] = {k: v for k, v in out[sec].items() if k != name}
            dropped.append(f"{sec}.{name}")
    return out, dropped


def merge(base: dict, upd: dict) -> dict:
    """Recursive dict merge (upd wins), returning a new dict."""
    out = dict(base)
    for k, v in upd.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def to_dict(cfg: Struct) -> dict:
    return msgspec.to_builtins(cfg)
