"""Scenario files: the paper's experiments (Sec. IV) as data. One TOML file per scenario (`scenarios/*.toml`).

A scenario says what the robot must do and how it is judged; the graph it runs in is the default graph with
the file's `[graph]` table merged on top (thresholds, gains, operator parameters, rate). Nothing about a
scene's props is in code: button and box positions come from the scene model (by body/sensor name) or from
the file, so another button or box needs only another file.

    [scenario]              name, task ("reach" | "approach" | "transport"), timeout_s, description, profiles
                            (the evaluation's operator profile set, `profiles.py`)
    [graph]                 overrides of the graph config (schemas/config.py), e.g. [graph.vtr.thresholds.left]
    [physics]               MuJoCo contact options the task needs (applied to a copy of the scene)
    [[targets]]             reaching (Sec. IV-A): arm, body | pos, offset, press, tolerance_m
    [box]                   the object (Sec. IV-B): body, the grasp geometry, the marker tracker model
    [[phases]]              the box task's phases in order, `kind` = drive | approach | squeeze | lift | carry |
                            release (see each Struct below)
    [success]               how the evaluation judges the run (tolerances, slip limit)

`[[targets]]` alone (no `[[phases]]`) is the reaching task, and is also the older script format of
`ingest.script` (`[[targets]] arm=.. body=..|pos=[..]`). Pure: no Zenoh.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta, Struct

from locoman.core.frames import quat_yaw  # noqa: F401 - also imported from here by the evaluation
from locoman.schemas.keys import ARMS

V3 = Annotated[list[Annotated[float, Meta(ge=-1e3, le=1e3)]], Meta(min_length=3, max_length=3)]
V2 = Annotated[list[Annotated[float, Meta(ge=-1e3, le=1e3)]], Meta(min_length=2, max_length=2)]
PosF = Annotated[float, Meta(gt=0)]
NonNegF = Annotated[float, Meta(ge=0)]


class _S(Struct, kw_only=True, forbid_unknown_fields=True):
    pass


class Info(_S, kw_only=True, forbid_unknown_fields=True):
    name: str = ""
    description: str = ""
    task: Literal["reach", "approach", "transport"] = "reach"
    timeout_s: PosF = 120.0  # [s] sim time; the run fails if not done by then
    profiles: str = "people"  # the evaluation's operator profile set (locoman.ingest.profiles.PROFILE_SETS)

    def __post_init__(self) -> None:
        from .profiles import profile_set

        profile_set(self.profiles)  # an unknown set is an error when the file is loaded


class Target(_S, kw_only=True, forbid_unknown_fields=True):
    """A reaching target: a scene body's position (or `pos`) plus `offset`, world frame."""

    arm: str = ""  # empty: the first arm the operator drives
    body: str = ""
    pos: V3 | None = None  # [m] world
    offset: V3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])  # [m] world, added (e.g. behind a button)
    press: str = ""  # touch sensor whose firing is success; empty: `body` if it is a button sensor
    # (SceneState.buttons lists the scene's `button_*` sensors in name order)
    approach: V3 | None = None  # [m] world, from the body: line the hand up here first (then push to offset)
    approach_tolerance_m: PosF = 0.05  # [m] the line-up point is passed (no dwell) within this


class Tracker(_S, kw_only=True, forbid_unknown_fields=True):
    """The marker tracker the autonomy sees the box through (ArUco-like, Sec. IV-B).

    Each frame (rate_hz) reports the true box position plus Gaussian noise N(0, noise_m^2 I) and yaw plus
    N(0, yaw_noise_rad^2); the marker is lost at random (a Poisson process of dropout_per_s losses a second,
    each lasting an exponential time of mean dropout_s), and while lost the last estimate is held."""

    rate_hz: Annotated[float, Meta(gt=0, le=1000)] = 30.0
    noise_m: NonNegF = 0.004  # [m] position noise std per axis
    yaw_noise_rad: NonNegF = 0.01  # [rad]
    dropout_per_s: NonNegF = 0.2  # [1/s]
    dropout_s: NonNegF = 0.3  # [s] mean duration


class Box(_S, kw_only=True, forbid_unknown_fields=True):
    """The object and where the hands grip it: ball centres at +-(half width + ball radius + gap) along the
    box's y, `height` above its centre (sizes come from the scene model's geom of `body`)."""

    body: str = "box"
    height: float = 0.06  # [m] ball centres above the box centre (the forearms hang below the balls)
    clearance: NonNegF = 0.04  # [m] pre-grasp gap between a ball and the box side
    above: NonNegF = 0.10  # [m] the approach comes down onto the pre-grasp points from this high
    tracker: Tracker = msgspec.field(default_factory=Tracker)


class Drive(_S, tag_field="kind", tag="drive", kw_only=True, forbid_unknown_fields=True):
    """Locomotion control point: the base drives to a pelvis position (world), the arms hold."""

    pelvis: V2  # [m] world x, y
    gain: PosF = 1.0  # [1/s] v = gain * error
    speed: PosF = 0.4  # [m/s]
    tolerance_m: PosF = 0.02


class Approach(_S, tag_field="kind", tag="approach", kw_only=True, forbid_unknown_fields=True):
    """Autonomous (Eq. 12): both hands to the pre-grasp points from the tracked box pose, first `above` them,
    then onto them; each hand's desired velocity xd* = sat(gain * error, speed)."""

    gain: PosF = 1.5  # [1/s]
    speed: PosF = 0.15  # [m/s]
    tolerance_m: PosF = 0.015
    hold_s: NonNegF = 0.3  # [s] within tolerance this long
    arms: list[str] = msgspec.field(default_factory=lambda: list(ARMS))
    # baseline mode (no Eq. 12): the arms alone, and when they stall the base alone until the goals are this far
    # ahead of where the hands would rest (their home posture)
    baseline_reach_m: NonNegF = 0.1


class Squeeze(_S, tag_field="kind", tag="squeeze", kw_only=True, forbid_unknown_fields=True):
    """The hands close on the box sides (arms only) until each reads `force_n` (SceneState.hand_force):
    v_inward = sat(gain * (force_n - f), speed)."""

    force_n: PosF = 30.0  # [N] per hand
    gain: PosF = 0.002  # [(m/s)/N]
    speed: PosF = 0.04  # [m/s]
    tolerance_n: PosF = 5.0
    hold_s: NonNegF = 0.3
    vtr: dict[str, dict] = {}  # thresholds for what follows (params/vtr change), e.g. {left = {d=..., delta=...}}


class Lift(_S, tag_field="kind", tag="lift", kw_only=True, forbid_unknown_fields=True):
    """Squat up (base v[2]) by `height` (or to the squat limit), the arms holding the squeeze."""

    height: PosF = 0.04  # [m]
    rate: PosF = 0.05  # [m/s]


class Carry(_S, tag_field="kind", tag="carry", kw_only=True, forbid_unknown_fields=True):
    """The operator drives the object (Eq. 13) through waypoints of the box centre (world) to `spot` and
    sets it down there: the last target is `spot` pushed `press_m` into the surface, reached when the box rests
    within `rest_m` of the spot's height (like a button: the person pushes until it is down)."""

    waypoints: list[V3] = []  # [m] world box-centre positions before the spot
    spot: V3  # [m] world: the box centre resting at the goal
    above: NonNegF = 0.03  # [m] come to the spot from this high
    press_m: NonNegF = 0.03  # [m]
    rest_m: PosF = 0.006  # [m]


class Release(_S, tag_field="kind", tag="release", kw_only=True, forbid_unknown_fields=True):
    """The hands open (arms only, outward along the box's y) by `open_m`, then the task is done."""

    open_m: PosF = 0.05  # [m]
    speed: PosF = 0.05  # [m/s]


Phase = Drive | Approach | Squeeze | Lift | Carry | Release


class Success(_S, kw_only=True, forbid_unknown_fields=True):
    """How the evaluation judges a box run (the reaching task: every press target fired, in order)."""

    approach_tolerance_m: PosF = 0.03  # [m] every ball centre this close to its pre-grasp point (true pose)
    lateral_max_m: PosF = 0.02  # [m] approach: pelvis y motion allowed while approaching (d_y = 0)
    spot_tolerance_m: PosF = 0.05  # [m] transport: box centre xy this close to the spot
    slip_max_m: PosF = 0.03  # [m] box motion relative to the hands while held
    contact_n: PosF = 2.0  # [N] a hand holds the box above this force
    rest_s: PosF = 0.5  # [s] placed box still and released this long


class Physics(_S, kw_only=True, forbid_unknown_fields=True):
    """MuJoCo contact options the scenario needs, applied (by the evaluation) to a copy of the sim's scene as an
    extra `<option>`; empty: the scene as it is. The box task needs a firm grip: with the model's default
    pyramidal cone and impratio 1 a squeezed box creeps out of the ball hands at ~9 mm/s whatever the squeeze
    force (measured; elliptic + impratio 10: 0.4 mm/s)."""

    impratio: Annotated[float, Meta(ge=1, le=100)] | None = None
    cone: Literal["pyramidal", "elliptic"] | None = None

    def options(self) -> dict[str, str]:
        return {k: str(v) for k in ("impratio", "cone") if (v := getattr(self, k)) is not None}


class Scenario(_S, kw_only=True, forbid_unknown_fields=True):
    scenario: Info = msgspec.field(default_factory=Info)
    graph: dict = {}
    physics: Physics = msgspec.field(default_factory=Physics)
    targets: list[Target] = []
    box: Box = msgspec.field(default_factory=Box)
    phases: list[Phase] = []
    success: Success = msgspec.field(default_factory=Success)

    def __post_init__(self) -> None:
        if self.targets and self.phases:
            raise ValueError("a scenario has [[targets]] (reaching) or [[phases]] (box task), not both")
        for t in self.targets:
            if t.arm and t.arm not in ARMS:
                raise ValueError(f"target arm {t.arm!r}: valid arms {list(ARMS)}")
            if (t.pos is None) == (not t.body):
                raise ValueError(f"target {t}: give exactly one of 'pos' or 'body'")
        for p in self.phases:
            for a in getattr(p, "arms", []):
                if a not in ARMS:
                    raise ValueError(f"phase {p.kind}: unknown arm {a!r}; valid {list(ARMS)}")
            for a in getattr(p, "vtr", {}):
                if a not in ARMS:
                    raise ValueError(f"phase {p.kind}: vtr thresholds for unknown arm {a!r}")

    @property
    def name(self) -> str:
        return self.scenario.name


def load_scenario(path: str | Path) -> Scenario:
    """Decode and validate a scenario file (errors name the file)."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
        sc = msgspec.convert(raw, Scenario)
    except (tomllib.TOMLDecodeError, msgspec.ValidationError, ValueError) as e:
        raise ValueError(f"{p}: {e}") from e
    if not sc.scenario.name:
        sc.scenario.name = p.stem
    return sc


# ---- geometry from the scene model (no positions in code) ------------------------------------------------
def button_sensors(m) -> list[str]:
    """Names of the scene's button touch sensors in SceneState.buttons order (the sim's rule: `button_*`,
    sorted)."""
    import mujoco

    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i) for i in range(m.nsensor)]
    return sorted(n for n in names if n and n.startswith("button_"))


class Aim(msgspec.Struct, frozen=True):
    """One point the operator drives a hand to."""

    pos: np.ndarray  # (3,) [m] world
    press: int = -1  # index into SceneState.buttons whose firing counts as reached; -1: none
    tolerance_m: float | None = None  # None: the operator's
    dwell_s: float | None = None


def resolve_targets(sc_targets: list[Target], wk, arms: list[str]) -> dict[str, list[Aim]]:
    """Per arm, the points the operator drives the hand to, in order: each target's line-up point (if it has
    `approach`, passed without a dwell) then the target itself. `wk` is a WorldKinematics of the scene."""
    sensors = button_sensors(wk.m)
    out: dict[str, list[Aim]] = {a: [] for a in arms}
    for i, t in enumerate(sc_targets):
        arm = t.arm or arms[0]
        if arm not in out:
            raise ValueError(f"target {i} is for arm {arm!r}, not one the operator drives {arms}")
        if t.pos is not None:
            p = np.asarray(t.pos, dtype=float)
        else:
            try:
                p = wk.body_pose(t.body)[0]
            except KeyError as e:
                raise ValueError(f"target {i}: no body {t.body!r} in the scene") from e
        press = t.press or (t.body if t.body in sensors else "")
        if press and press not in sensors:
            raise ValueError(f"target {i}: press sensor {press!r} is not a scene button; buttons: {sensors}")
        if t.approach is not None:
            out[arm].append(Aim(p + np.asarray(t.approach), tolerance_m=t.approach_tolerance_m, dwell_s=0.0))
        out[arm].append(Aim(p + np.asarray(t.offset), sensors.index(press) if press else -1))
    return out


def default_targets(wk) -> list[Target]:
    """No scenario: the scene's buttons, in order, pressed with the first driven arm."""
    return [Target(body=n) for n in button_sensors(wk.m)]


class BoxGeometry:
    """Where the hands grip a box, from the scene model: the box half sizes (its geom) and each ball hand's
    radius and centre (the body carrying the arm's end-effector site)."""

    def __init__(self, m, box: Box) -> None:
        import mujoco

        from locoman.core import model as rm

        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, box.body)
        if b < 0:
            raise ValueError(f"no body {box.body!r} in the scene")
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
        if not geoms:
            raise ValueError(f"body {box.body!r} has no box geom")
        self.half = m.geom_size[geoms[0]].copy()  # (3,) [m]
        self.cfg = box
        self.hand_body: dict[str, int] = {}
        self.ball_radius: dict[str, float] = {}
        for a in ARMS:
            hb = int(m.site_bodyid[m.site(rm.EE_SITE[a]).id])
            spheres = [g for g in range(m.ngeom) if m.geom_bodyid[g] == hb and m.geom_type[g] ==
                       mujoco.mjtGeom.mjGEOM_SPHERE]
            self.hand_body[a] = hb
            self.ball_radius[a] = float(m.geom_size[spheres[0], 0]) if spheres else 0.0

    @staticmethod
    def side(arm: str) -> float:
        """+1 for the left hand (box +y side), -1 for the right."""
        return 1.0 if arm == "left" else -1.0

    def grip_points(self, box_pos: np.ndarray, box_yaw: float, gap: float, up: float = 0.0) -> dict[str, np.ndarray]:
        """Ball-centre positions [m] world beside the box sides, `gap` [m] between ball and side, `up` [m] above
        the grasp height."""
        c, s = np.cos(box_yaw), np.sin(box_yaw)
        out = {}
        for a in ARMS:
            ly = self.side(a) * (self.half[1] + self.ball_radius[a] + gap)
            out[a] = np.asarray(box_pos) + np.array([-s * ly, c * ly, self.cfg.height + up])
        return out

    @staticmethod
    def inward(arm: str, box_yaw: float) -> np.ndarray:
        """Unit vector (world) from the arm's hand toward the box (along the box's -y for the left hand)."""
        s = -BoxGeometry.side(arm)
        return np.array([-np.sin(box_yaw) * s, np.cos(box_yaw) * s, 0.0])
