"""The key-expression layout: `locoman/<robot>/<stream>`. Defined once; everything else derives from it.

Streams (message type in `locoman.schemas.messages`). Every stream the controllers exchange at the control rate
is one message per tick for the whole robot (both arms in `vtr` and in `cmd/arm`): one Zenoh message costs about
the same CPU at each end whatever its size, so the graph's cost per tick is its number of message ends (`locoman
bench ends` counts them). Recordings made before hold the per-arm streams `vtr/<arm>` and `cmd/arm/<arm>`; the
tools read both through `messages.arm_views`.

| key (below `locoman/<robot>/`) | message | who publishes |
|---|---|---|
| `state/joints` | JointState | sim, every control tick |
| `state/scene` | SceneState | sim, >= 50 Hz |
| `operator/<arm>/raw` | OperatorRaw | a device (panel drag handle, tools): the operator displacement r |
| `operator/<arm>/force` | OperatorForce | ingest (Eq. 9), every tick |
| `operator/<arm>/velocity` | CartesianVelocity | ingest / autonomy: desired hand velocity (Eq. 12) |
| `operator/object/velocity` | CartesianVelocity | ingest in object mode (Eq. 13) |
| `vtr` | ArmsState | vtr (Eq. 4-6), both arms, every control tick |
| `cmd/arm` | ArmsCommand | arm (Eq. 7, 10 or 12), both arms, every control tick |
| `cmd/base` | BaseCommand | base (Eq. 11 or 12) |
| `mode` | ModeState | ingest: shared/baseline, control point, switch count |
| `estop` | EStop | the robot side (CLI); latched by every service |
| `estop/operator` | EStop | the operator (panel, CLI `--operator`); clears only if `operator_clears_estop` |
| `params/<service>` | queryable: no payload reads, a JSON object payload changes (partial) |
| `params/<service>/applied` | ParamsApplied | the service, whenever its params change |
| `diag/<service>` | Diag | every service, 1 Hz |
| `@alive/<service>` | liveliness token | every service |
| `@view/<stream>` | as `<stream>` | its publisher: the newest message at most `view_rate_hz` (60 Hz), for displays |
| `@op/<stream>` | as `<stream>` | its publisher, real time: the operator ticks' messages, for `operator_rate` inputs |
| `@watch/<stream>` | as `<stream>` | its publisher, real time: the newest at most `WATCH_HZ`, for `watch` inputs |

The view mirrors (`@view/...`) exist for the streams in `VIEWED`: a display (the panel, here or on the
operator's host) subscribes to them and gets a picture of the graph at a display's rate instead of its 1 kHz
traffic. They are copies, published with DROP congestion (a slow display can not hold up a control loop). A
verbatim chunk (`@...`) is not matched by `**`, so the recorder (`locoman/<robot>/**`) does not record them
and nothing replays them twice.

The operator-rate copies (`@op/...`) exist, in a real-time graph whose operator runs below the control rate, for
the streams a service takes once per operator tick only (`operator_rate` inputs in schemas/graph.py: ingest's
`state/joints`): the publisher puts each message stamped on an operator tick (k % `operator_every` == 0) there
too, byte for byte, with the stream's own congestion control, and that service subscribes to the copy alone. So the
other messages never reach its process: a Zenoh message costs its receiver about the same CPU whether a
downsampling rule then drops it before Python or not (measured on this project's VM: about 65 us either way). Like
the view mirrors they are neither recorded nor replayed. The watch copies (`@watch/...`) do the same for the
streams a service reads only for their freshness (`watch` inputs: the base's `cmd/arm`): the newest message of
each 1 / `WATCH_HZ` s of wall time (schemas/graph.py), with the stream's own congestion control.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "locoman"
DEFAULT_ROBOT = "centauro"
ARMS: tuple[str, ...] = ("left", "right")
_NAME = re.compile(r"[a-z0-9][a-z0-9_\-]*")

# The streams (below `locoman/<robot>/`), by name: `{arm}` is one of ARMS, `{service}` a service's name.
STATE_JOINTS = "state/joints"
STATE_SCENE = "state/scene"
OPERATOR_RAW = "operator/{arm}/raw"
OPERATOR_FORCE = "operator/{arm}/force"
OPERATOR_VELOCITY = "operator/{arm}/velocity"
OBJECT_VELOCITY = "operator/object/velocity"
VTR = "vtr"  # both arms, one message per tick
CMD_ARM = "cmd/arm"  # both arms, one message per tick
# The per-arm streams they replaced: what recordings made before hold (read per arm: `messages.arm_views`).
VTR_PER_ARM = "vtr/{arm}"
CMD_ARM_PER_ARM = "cmd/arm/{arm}"
CMD_BASE = "cmd/base"
MODE = "mode"
ESTOP = "estop"
ESTOP_OPERATOR = "estop/operator"  # the operator's e-stop: its own key, so that an ACL can tell it apart
PARAMS = "params/{service}"
PARAMS_APPLIED = "params/{service}/applied"
DIAG = "diag/{service}"
ALIVE = "@alive/{service}"
VIEW = "@view/{stream}"
OPERATOR_COPY = "@op/{stream}"
WATCH_COPY = "@watch/{stream}"
_FIELD = re.compile(r"\{[a-z]+\}")


def pattern(stream: str) -> str:
    """A stream name with its fields as Zenoh wildcards: `vtr/{arm}` -> `vtr/*`."""
    return _FIELD.sub("*", stream)


# Streams with a view mirror: the fast ones a display shows (the panel's latest-value inputs).
VIEWED_STREAMS: tuple[str, ...] = (STATE_JOINTS, STATE_SCENE, VTR, OPERATOR_FORCE, CMD_BASE, MODE)
VIEWED: tuple[str, ...] = tuple(pattern(s) for s in VIEWED_STREAMS)
_VIEWED = re.compile("|".join(v.replace("*", "[^/]+") for v in VIEWED))


def check_name(kind: str, name: str) -> str:
    """Validate a robot or service name (one key chunk: lowercase letters, digits, '_' and '-')."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(f"invalid {kind} name {name!r}: use lowercase letters, digits, '_' or '-'")
    return name


def check_arm(arm: str) -> str:
    if arm not in ARMS:
        raise ValueError(f"unknown arm {arm!r}; valid arms: {', '.join(ARMS)}")
    return arm


class _KeyOf:
    """A `Keys` attribute for one stream: its full key (no field), or a function of its one field (`arm`,
    `service`) giving the full key (`Keys.key`)."""

    def __init__(self, stream: str, field: str | None = None) -> None:
        self.stream, self.field = stream, field

    def __get__(self, keys, owner=None):
        if keys is None:
            return self
        if self.field is None:
            return keys.key(self.stream)
        return lambda value: keys.key(self.stream, **{self.field: value})


@dataclass(frozen=True)
class Keys:
    """All key expressions of one robot's graph."""

    robot: str = DEFAULT_ROBOT

    def __post_init__(self) -> None:
        check_name("robot", self.robot)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.robot}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"

    def key(self, stream: str, **fields: str) -> str:
        """The full key of a stream name (`OPERATOR_FORCE`, arm="left" -> `locoman/centauro/operator/left/force`);
        a field not given stays a wildcard (`DIAG` -> `locoman/centauro/diag/*`)."""
        for k, v in fields.items():
            stream = stream.replace(f"{{{k}}}", check_arm(v) if k == "arm" else check_name(k, v))
        return f"{self.prefix}/{pattern(stream)}"

    # one key per stream (schemas/keys.py's table): `keys.cmd_base`, `keys.operator_force("left")`, ...
    state_joints = _KeyOf(STATE_JOINTS)
    state_scene = _KeyOf(STATE_SCENE)
    operator_raw = _KeyOf(OPERATOR_RAW, "arm")
    operator_force = _KeyOf(OPERATOR_FORCE, "arm")
    operator_velocity = _KeyOf(OPERATOR_VELOCITY, "arm")
    operator_object_velocity = _KeyOf(OBJECT_VELOCITY)
    vtr = _KeyOf(VTR)
    cmd_arm = _KeyOf(CMD_ARM)
    cmd_base = _KeyOf(CMD_BASE)
    mode = _KeyOf(MODE)
    estop = _KeyOf(ESTOP)
    estop_operator = _KeyOf(ESTOP_OPERATOR)
    params = _KeyOf(PARAMS, "service")
    params_applied = _KeyOf(PARAMS_APPLIED, "service")
    diag = _KeyOf(DIAG, "service")
    alive = _KeyOf(ALIVE, "service")
    alive_all = _KeyOf(ALIVE)  # (the service field left a wildcard)

    @property
    def cmd_all(self) -> str:
        return f"{self.prefix}/cmd/**"

    def view(self, key: str) -> str:
        """The view mirror of a full key (`locoman/centauro/vtr` -> `locoman/centauro/@view/vtr`);
        ValueError for a stream without one (not in VIEWED)."""
        s = self.stream(key)
        if not viewed(s):
            raise ValueError(f"stream {s!r} has no view mirror (mirrored: {', '.join(VIEWED)})")
        return f"{self.prefix}/{VIEW.format(stream=s)}"

    def operator_copy(self, key: str) -> str:
        """The operator-rate copy of a full key (`locoman/centauro/state/joints` ->
        `locoman/centauro/@op/state/joints`)."""
        return f"{self.prefix}/{OPERATOR_COPY.format(stream=self.stream(key))}"

    def watch_copy(self, key: str) -> str:
        """The watch copy of a full key (`locoman/centauro/cmd/arm` -> `locoman/centauro/@watch/cmd/arm`)."""
        return f"{self.prefix}/{WATCH_COPY.format(stream=self.stream(key))}"

    def stream(self, key: str) -> str:
        """The stream part of a full key (`locoman/centauro/cmd/arm` -> `cmd/arm`)."""
        p = self.prefix + "/"
        if not key.startswith(p):
            raise ValueError(f"key {key!r} is not under {p!r}")
        return key[len(p):]


def viewed(stream: str) -> bool:
    """Whether a stream (`vtr`) has a view mirror (`@view/vtr`)."""
    return _VIEWED.fullmatch(stream) is not None


def params_from_attachment(from_ns: int) -> bytes:
    """The attachment of a params change (a put or query on `params/<service>`) that takes effect from tick
    `from_ns` [ns of sim time], not at once (read by `params_from`)."""
    return b"from_ns=%d" % from_ns


def params_from(attachment) -> int | None:
    """The tick [ns] a params change's attachment says it takes effect from, or None (at once)."""
    if attachment is None:
        return None
    b = attachment.to_bytes() if hasattr(attachment, "to_bytes") else bytes(attachment)
    if not b.startswith(b"from_ns="):
        return None
    try:
        return int(b[len(b"from_ns="):])
    except ValueError:
        return None


def service_of_alive(key: str) -> str:
    """`locoman/<robot>/@alive/<service>` -> `<service>`."""
    return key.rsplit("/", 1)[-1]


class Stream:
    """Stream names below `locoman/<robot>/` (the table above) and globs of them (fnmatch: `*` also matches `/`),
    for the tools that name streams (sessions, eval, benches) instead of literals."""

    STATE_JOINTS = "state/joints"
    STATE_SCENE = "state/scene"
    CMD_BASE = "cmd/base"
    CMD_ARM = "cmd/arm"  # both arms
    CMD_ARMS = "cmd/arm/*"  # per arm: recordings made before `cmd/arm` carried both
    CMDS = "cmd/*"
    MODE = "mode"
    ESTOP = "estop"
    ESTOP_OPERATOR = "estop/operator"
    OBJECT_VELOCITY = "operator/object/velocity"
    OPERATOR_ALL = "operator/**"
    FORCES = "operator/*/force"
    VELOCITIES = "operator/*/velocity"
    VTR = "vtr"  # both arms
    VTRS = "vtr/*"  # per arm: recordings made before `vtr` carried both
    PARAMS_APPLIED = "params/*/applied"
    DIAGS = "diag/*"
    ALIVE = "@alive/*"

    # per arm / per service: Stream.force("left") == "operator/left/force"
    force = staticmethod("operator/{}/force".format)
    velocity = staticmethod("operator/{}/velocity".format)
    vtr = staticmethod("vtr/{}".format)
    cmd_arm = staticmethod("cmd/arm/{}".format)
    diag = staticmethod("diag/{}".format)
    params_applied = staticmethod("params/{}/applied".format)
