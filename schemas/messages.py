"""Wire messages: msgspec Structs sent as JSON objects.

Conventions (all messages):
- `stamp_ns` [ns] is SIM time (the sim is the clock); for commands it is the stamp of the state tick the
  command was computed from, so lockstep can match a command to its tick.
- `seq` counts per stream and publisher, from 0. A gap means a lost message.
- `t_pub_ns` [ns] is the publisher's CLOCK_MONOTONIC at publish (`time.monotonic_ns()`): comparable across
  processes on one host only; used for latency figures, never for control.
- Vectors are JSON arrays; frames are in field docs. Quaternions are wxyz (MuJoCo/viser convention).
- Every field has bounds, so NaN, inf and absurd values are rejected on decode (msgspec raises
  `ValidationError`); a sender cannot send NaN (JSON has none).
- Structs are frozen and reject unknown fields: a typo is an error, not a silently ignored input.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
from msgspec import Meta, Struct

from . import keys as K
from .keys import ARMS, pattern

# ---- bounded scalar and vector types -------------------------------------------------------------------
BIG = 1.0e6
Float = Annotated[float, Meta(ge=-BIG, le=BIG)]
Stamp = Annotated[int, Meta(ge=0)]
Seq = Annotated[int, Meta(ge=0)]
FORCE_MAX = 1000.0  # [N] the largest force component on the wire
LIN_VEL_MAX = 10.0  # [m/s] the largest linear velocity component on the wire
Force = Annotated[float, Meta(ge=-FORCE_MAX, le=FORCE_MAX, description="N")]
Disp = Annotated[float, Meta(ge=-5.0, le=5.0, description="m")]
LinVel = Annotated[float, Meta(ge=-LIN_VEL_MAX, le=LIN_VEL_MAX, description="m/s")]
ANGLE_MAX = 100.0  # [rad] the largest angle of a joint that is not continuous
Angle = Annotated[float, Meta(ge=-ANGLE_MAX, le=ANGLE_MAX, description="rad (unwrapped joints allowed)")]
# a measured joint angle of `state/joints`: a continuous joint (a wheel) is unwrapped, so it grows with the distance
# rolled (about 12 rad per metre for CENTAURO's wheels) and passed 100 rad in one long shared reaching run
JointAngle = Annotated[float, Meta(ge=-BIG, le=BIG, description="rad (continuous joints unwrapped)")]
AngVel = Annotated[float, Meta(ge=-100.0, le=100.0, description="rad/s")]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]
NonNeg = Annotated[float, Meta(ge=0.0, le=BIG)]


def _vec(t, n: int, desc: str = ""):
    return Annotated[list[t], Meta(min_length=n, max_length=n, description=desc)]


Vec3 = _vec(Float, 3)
Force3 = _vec(Force, 3, "N")
Disp3 = _vec(Disp, 3, "m")
LinVel3 = _vec(LinVel, 3, "m/s")
AngVel3 = _vec(AngVel, 3, "rad/s")
Quat = _vec(Annotated[float, Meta(ge=-1.0, le=1.0)], 4, "wxyz")
Weights3 = _vec(Unit, 3)
Mat3 = Annotated[list[Vec3], Meta(min_length=3, max_length=3)]
ArmName = Literal["left", "right"]
Mode = Literal["shared", "baseline"]
ControlPoint = Literal["ee", "base"]
MAX_JOINTS = 64


def _zeros3() -> list[float]:
    return [0.0, 0.0, 0.0]


class Msg(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    stamp_ns: Stamp
    seq: Seq
    t_pub_ns: Stamp = 0


# ---- state (sim) ---------------------------------------------------------------------------------------
class JointState(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`state/joints`: every actuated joint except the base, plus the pelvis pose and twist in world."""

    names: Annotated[list[str], Meta(max_length=MAX_JOINTS)]
    q: Annotated[list[JointAngle], Meta(max_length=MAX_JOINTS, description="rad")]
    dq: Annotated[list[AngVel], Meta(max_length=MAX_JOINTS, description="rad/s")]
    pelvis_pos: Vec3  # [m] world
    pelvis_quat: Quat  # wxyz, world
    pelvis_lin_vel: LinVel3  # [m/s] world
    pelvis_ang_vel: AngVel3  # [rad/s] world
    # Provenance of the commands applied in the step that produced this state (for latency and lockstep).
    applied_arm_seq: dict[str, int] = {}
    applied_base_seq: int = -1


class SceneState(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`state/scene`: objects of the scene, in world."""

    box_pos: Vec3  # [m]
    box_quat: Quat  # wxyz
    buttons: list[bool]  # pressed (touch sensor > threshold), in button order
    button_force: list[NonNeg]  # [N] touch sensor readings
    ee_pos: dict[str, Vec3] = {}  # [m] world position of each end-effector
    hand_force: dict[str, NonNeg] = {}  # [N] total normal contact force on each hand (ball) from the world


# ---- operator ------------------------------------------------------------------------------------------
class OperatorRaw(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`operator/<arm>/raw`: the operator's displacement r (Eq. 9 input) in the world frame."""

    r: Disp3  # [m] world frame
    tracking: bool = True  # False: tracking lost -> zero force
    control_point: ControlPoint = "ee"  # baseline mode: what the operator is driving


class DeviceSample(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One datagram of the UDP JSON pose stream (ingest source `udp`): an operator displacement."""

    arm: ArmName
    r: Disp3  # [m] world frame
    tracking: bool = True
    control_point: ControlPoint = "ee"


class OperatorForce(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`operator/<arm>/force`: virtual force f = k_cam s(r) (Eq. 9), expressed in torso_2."""

    arm: ArmName
    f: Force3  # [N] torso_2 frame
    tracking: bool = True
    mode: Mode = "shared"
    control_point: ControlPoint = "ee"
    # Which operator input drives the arms and base this tick: this force (Eq. 10-11), the arm's
    # `operator/<arm>/velocity` (Eq. 12) or `operator/object/velocity` (Eq. 13 + 12). The force message is
    # sent every tick for every arm, so it is the operator's tick in lockstep.
    input: Literal["force", "velocity", "object"] = "force"
    frame: Literal["torso_2"] = "torso_2"


class CartesianVelocity(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`operator/<arm>/velocity` (desired hand velocity) or `operator/object/velocity` (Eq. 13),
    expressed in torso_2."""

    v: LinVel3  # [m/s] torso_2 frame
    mode: Mode = "shared"
    frame: Literal["torso_2"] = "torso_2"


class ModeState(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`mode`: shared (the paper) or baseline (the operator switches the control point by hand)."""

    mode: Mode
    control_point: dict[str, ControlPoint]  # per arm
    switches: Annotated[int, Meta(ge=0)]  # control-point switches counted since start


# ---- the arms' state (`vtr`) -----------------------------------------------------------------------------
# What the vtr service relays to the arm and base controllers each tick: each arm's measured joints q, its
# Jacobian J and hand position (the arm's state, from `state/joints` and the model), and what is computed from
# them: the VTR beta (Eq. 4), the weights W (Eq. 5-6) and the ellipsoid. (Named for that: before issue 16 the
# per-arm message was `VtrState`, a weighting name for what is first the arm's state.)
# Arm joint vectors (q, J's columns, q_ref, qd_ref) are in the model's order of that arm's joints
# (`locoman.core.model.ARM_JOINTS`, from robot_models/): fixed for a graph, so they are not sent per message.
class ArmState(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One arm's part of `vtr`: its state (measured q, Jacobian J, hand position) and the VTR (Eq. 4), weights
    (Eq. 5-6) and manipulability ellipsoid computed from it, in torso_2."""

    beta: _vec(NonNeg, 3, "m/rad")  # VTR along x, y, z of torso_2 (raw, Eq. 4)
    beta_used: _vec(NonNeg, 3, "m/rad or normalised")  # what the weight was computed from
    w: Weights3  # Eq. 5
    d: _vec(NonNeg, 3)  # thresholds in force
    delta: _vec(NonNeg, 3)
    radii: _vec(NonNeg, 3, "m/rad")  # ellipsoid semi-axes, sqrt(eig(J J^T))
    axes: Mat3  # columns are the ellipsoid axes (right-handed rotation), torso_2
    p_ee: Vec3  # [m] end-effector position in torso_2
    J: Annotated[list[Annotated[list[Float], Meta(max_length=MAX_JOINTS)]], Meta(min_length=3, max_length=3)]
    # ^ 3 x N linear Jacobian [m/rad], torso_2
    q: Annotated[list[Angle], Meta(max_length=MAX_JOINTS, description="rad")]  # arm joints, measured


class ArmsState(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`vtr`: both arms' state of one tick in one message (q, J, hand position; VTR and W, Eq. 4-6), in torso_2.
    Read per arm with `arm_views` (what `vtr/<arm>` carried before)."""

    arms: dict[ArmName, ArmState]
    w_obj: Weights3  # per-axis minimum of both arms' w: W for an object held by both (Sec. III, IV-B)
    normalised: bool = False
    torso_yaw: Angle = 0.0  # [rad] torso_2 about pelvis z: rotates torso_2 vectors into the pelvis frame
    frame: Literal["torso_2"] = "torso_2"


class ArmStateView(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One arm's view of `vtr` (`arm_views`), and the message of the per-arm stream `vtr/<arm>` that recordings
    made before `vtr` carried both arms hold (their `joint_names` are read, and no longer sent)."""

    arm: ArmName
    beta: _vec(NonNeg, 3, "m/rad")
    beta_used: _vec(NonNeg, 3, "m/rad or normalised")
    w: Weights3
    w_obj: Weights3
    d: _vec(NonNeg, 3)
    delta: _vec(NonNeg, 3)
    normalised: bool = False
    radii: _vec(NonNeg, 3, "m/rad")
    axes: Mat3
    p_ee: Vec3
    J: Annotated[list[Annotated[list[Float], Meta(max_length=MAX_JOINTS)]], Meta(min_length=3, max_length=3)]
    joint_names: list[str] = []
    q: Annotated[list[Angle], Meta(max_length=MAX_JOINTS, description="rad")]
    torso_yaw: Angle = 0.0
    frame: Literal["torso_2"] = "torso_2"


# ---- commands ------------------------------------------------------------------------------------------
class ArmCmd(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One arm's part of `cmd/arm`: joint position reference (Eq. 7 integrated) actually sent, after limits."""

    q_ref: Annotated[list[Angle], Meta(max_length=MAX_JOINTS, description="rad")]
    qd_ref: Annotated[list[AngVel], Meta(max_length=MAX_JOINTS, description="rad/s")]
    f_in: Force3 = msgspec.field(default_factory=_zeros3)  # [N] operator force used (torso_2); zero if stale
    f_arm: Force3 = msgspec.field(default_factory=_zeros3)  # [N] W f (Eq. 10)
    xd_in: LinVel3 = msgspec.field(default_factory=_zeros3)  # [m/s] Cartesian mode: desired velocity used (Eq. 12)
    xd_arm: LinVel3 = msgspec.field(default_factory=_zeros3)  # [m/s] W xd* (Eq. 12)
    w: Weights3 = msgspec.field(default_factory=lambda: [1.0, 1.0, 1.0])  # weight applied
    input: Literal["force", "velocity", "object", "none"] = "none"
    limited: bool = False  # a position or velocity limit clipped this command
    origin_ns: Stamp = 0  # t_pub_ns of the operator message this command derives from


class ArmsCommand(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`cmd/arm`: the arm admittance controller's command for both arms of one tick (Eq. 7, 10 or 12). Read per
    arm with `arm_views` (what `cmd/arm/<arm>` carried before)."""

    arms: dict[ArmName, ArmCmd]
    estop: bool = False


class ArmCommand(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One arm's view of `cmd/arm` (`arm_views`), and the message of the per-arm stream `cmd/arm/<arm>` that
    recordings made before `cmd/arm` carried both arms hold (their `names` are read, and no longer sent)."""

    arm: ArmName
    names: Annotated[list[str], Meta(max_length=MAX_JOINTS)] = []
    q_ref: Annotated[list[Angle], Meta(max_length=MAX_JOINTS, description="rad")]
    qd_ref: Annotated[list[AngVel], Meta(max_length=MAX_JOINTS, description="rad/s")]
    f_in: Force3 = msgspec.field(default_factory=_zeros3)
    f_arm: Force3 = msgspec.field(default_factory=_zeros3)
    xd_in: LinVel3 = msgspec.field(default_factory=_zeros3)
    xd_arm: LinVel3 = msgspec.field(default_factory=_zeros3)
    w: Weights3 = msgspec.field(default_factory=lambda: [1.0, 1.0, 1.0])
    input: Literal["force", "velocity", "object", "none"] = "none"
    limited: bool = False
    estop: bool = False
    origin_ns: Stamp = 0


class BaseCommand(Msg, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`cmd/base`: pelvis twist reference, pelvis frame; v[2] is the squat rate."""

    v: LinVel3  # [m/s] pelvis frame, z = squat rate
    wz: AngVel = 0.0  # [rad/s]
    nu: LinVel3 = msgspec.field(default_factory=_zeros3)  # [m/s] torso_2: Eq. 11/12 average before limits
    nu_arm: dict[str, LinVel3] = {}  # [m/s] torso_2: per-arm Eq. 11/12
    limited: bool = False
    estop: bool = False
    origin_ns: Stamp = 0


class EStop(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`estop`: engaged=True latches every controller to zero motion; engaged=False clears."""

    engaged: bool
    source: Annotated[str, Meta(max_length=64)] = ""
    reason: Annotated[str, Meta(max_length=256)] = ""
    seq: Seq = 0
    t_pub_ns: Stamp = 0


# ---- service plumbing ----------------------------------------------------------------------------------
LAT_BINS_PER_E = 50  # `LatencyStats.hist`: bin k holds [e^(k/50), e^((k+1)/50)) us, 2 % wide; k 0 holds <= 1 us


class LatencyStats(Struct, frozen=True, kw_only=True):
    """One latency over one diag window [us]. `hist` (absent in recordings before session 20) counts the samples
    per log-spaced bin (`LAT_BINS_PER_E`), so that windows merge into exact percentiles (`merge_latency`)."""

    n: int
    p50_us: float
    p99_us: float
    max_us: float
    hist: dict[int, int] = {}


def latency_stats(samples_ns) -> LatencyStats:
    """The `LatencyStats` of a window's samples (a non-empty iterable of ints [ns]: a service's deque of them)."""
    import numpy as np  # (the schemas import no numpy otherwise)

    a_us = np.fromiter(samples_ns, dtype=np.int64) / 1e3
    k = np.floor(np.log(np.maximum(a_us, 1.0)) * LAT_BINS_PER_E).astype(np.int64)
    bins, counts = np.unique(k, return_counts=True)
    return LatencyStats(n=len(a_us), p50_us=float(np.percentile(a_us, 50)), p99_us=float(np.percentile(a_us, 99)),
                        max_us=float(a_us.max()), hist={int(b): int(c) for b, c in zip(bins, counts, strict=True)})


def merge_latency(ws: list[LatencyStats], q: float) -> float | None:
    """The q-quantile (0..1) [us] of every sample of windows `ws` together, from their histograms: the upper edge
    of the bin it falls in (at most 2 % above the sample, and never above the largest), so a bound it meets the
    samples meet too. None if a window has no `hist` (an older recording)."""
    if not ws or not all(w.hist for w in ws):
        return None
    counts: dict[int, int] = {}
    for w in ws:
        for k, c in w.hist.items():
            counts[k] = counts.get(k, 0) + c
    top = max(w.max_us for w in ws)
    need, seen = q * sum(counts.values()), 0
    for k in sorted(counts):
        seen += counts[k]
        if seen >= need:
            return min(math.exp((k + 1) / LAT_BINS_PER_E), top)
    return top


class Diag(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`diag/<service>`: health, once a second."""

    service: str
    t_pub_ns: Stamp
    seq: Seq
    uptime_s: float
    rates_hz: dict[str, float]  # received, per input stream
    ages_ms: dict[str, float]  # wall age of the newest sample per input stream
    received: dict[str, int]
    rejected: dict[str, int]  # per input stream: failed decode/validation
    published: dict[str, int]  # per output stream
    latency: dict[str, LatencyStats]  # per input edge: monotonic receive - t_pub_ns
    counters: dict[str, float] = {}
    last_error: str = ""


class ParamsApplied(Struct, frozen=True, kw_only=True):
    """`params/<service>/applied`: the params in force, published on every change."""

    service: str
    stamp_ns: Stamp  # sim time at which they took effect
    seq: Seq
    params: dict


# ---- the registry ------------------------------------------------------------------------------------
# stream pattern (below locoman/<robot>/) -> message type. Used by the recorder (schemas), tests, tools.
STREAMS: dict[str, type] = {pattern(s): tp for s, tp in (
    (K.STATE_JOINTS, JointState), (K.STATE_SCENE, SceneState), (K.OPERATOR_RAW, OperatorRaw),
    (K.OPERATOR_FORCE, OperatorForce), (K.OPERATOR_VELOCITY, CartesianVelocity), (K.OBJECT_VELOCITY, CartesianVelocity),
    (K.VTR, ArmsState), (K.CMD_ARM, ArmsCommand),
    # recordings made before `vtr` / `cmd/arm` carried both arms (read per arm: `arm_views`)
    (K.VTR_PER_ARM, ArmStateView), (K.CMD_ARM_PER_ARM, ArmCommand),
    (K.CMD_BASE, BaseCommand), (K.MODE, ModeState), (K.ESTOP, EStop), (K.ESTOP_OPERATOR, EStop),
    (K.DIAG, Diag), (K.PARAMS_APPLIED, ParamsApplied))}


def message_type(stream: str) -> type | None:
    """Message type of a stream (`vtr/left` -> ArmStateView), None for streams without one (params requests)."""
    parts = stream.split("/")
    best = None
    for pat, tp in STREAMS.items():
        pp = pat.split("/")
        if len(pp) == len(parts) and all(a == "*" or a == b for a, b in zip(pp, parts, strict=True)):
            # an exact match beats a wildcard one (operator/object/velocity vs operator/*/velocity)
            if best is None or pat.count("*") < best[0].count("*"):
                best = (pat, tp)
    return best[1] if best else None


# A stream that carries both arms -> the per-arm stream each arm's view is read as (the streams of the contract
# before one message carried both arms: what recordings made then hold, and what the tools read).
PER_ARM: dict[str, str] = {K.VTR: K.VTR_PER_ARM, K.CMD_ARM: K.CMD_ARM_PER_ARM}
_VIEW: dict[type, tuple[type, tuple[str, ...]]] = {
    ArmsState: (ArmStateView, ("w_obj", "normalised", "torso_yaw", "frame")),
    ArmsCommand: (ArmCommand, ("estop",)),
}


def arm_views(msg: Struct) -> dict[str, Struct]:
    """arm -> that arm's view of a message that carries both arms (`ArmsState` -> `ArmStateView`, `ArmsCommand` ->
    `ArmCommand`: the shared fields and the arm's own, with the same stamp, seq and t_pub_ns); {} for any other
    message. The one place the tools (report, eval, resim, panel, launcher) turn the combined streams back into
    the per-arm ones they read."""
    v = _VIEW.get(type(msg))
    if v is None:
        return {}
    tp, shared = v
    common = {f: getattr(msg, f) for f in ("stamp_ns", "seq", "t_pub_ns", *shared)}
    return {a: tp(arm=a, **common, **msgspec.structs.asdict(part)) for a, part in msg.arms.items()}


def per_arm_streams(stream: str) -> tuple[str, ...]:
    """The per-arm streams a combined stream is read as (`vtr` -> `vtr/left`, `vtr/right`); () for others."""
    pat = PER_ARM.get(stream)
    return tuple(pat.format(arm=a) for a in ARMS) if pat else ()


_ENCODER = msgspec.json.Encoder()


def encode(msg: Struct) -> bytes:
    return _ENCODER.encode(msg)


def foxglove_schema(tp: type) -> dict:
    """JSON Schema with a top-level object (Foxglove wants `type: object` at the top, not msgspec's bare
    `$ref`), keeping the internal `#/$defs` references working."""
    s = msgspec.json.schema(tp)
    defs = dict(s.get("$defs", {}))
    ref = s.get("$ref")
    if ref is None:
        return s
    top = dict(defs.pop(ref.split("/")[-1]))
    if defs:
        top["$defs"] = defs
    top["title"] = tp.__name__
    return top


class Head(msgspec.Struct):
    """The stamp and seq of any message, lenient (other fields ignored, both optional): what the recorder, replay
    and resim read of a message they do not decode whole."""

    stamp_ns: int | None = None
    seq: int | None = None


HEAD = msgspec.json.Decoder(Head)  # the one decoder of a message's stamp and seq
