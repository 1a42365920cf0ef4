"""Semantic checks on decoded inputs (the schemas check types, shapes of fixed size, ranges): the joint names and
the lengths that belong together. Each returns an error text (the input is rejected and counted) or None."""

from __future__ import annotations

from collections.abc import Collection

from locoman.core import model as rm
from locoman.schemas.messages import ANGLE_MAX, ArmsState, JointState

STATE_JOINTS = frozenset(rm.POSITION_JOINTS + rm.WHEEL_JOINTS)  # what the sim's state/joints names
CONTINUOUS = frozenset(rm.WHEEL_JOINTS)  # unwrapped: their angle grows with the distance rolled


def check_joint_state(m: JointState, required: Collection[str], known: Collection[str] = STATE_JOINTS) -> str | None:
    """`state/joints`: names, q and dq of one length, names unique and all `known` (the model's), none of
    `required` missing, and only the continuous joints (the wheels, unwrapped) beyond +-ANGLE_MAX."""
    return _lengths(m) or _names(m.names, required, known) or _beyond(m.names, m.q)


def _lengths(m: JointState) -> str | None:
    if len(m.q) != len(m.names) or len(m.dq) != len(m.names):
        return "names, q and dq differ in length"
    return None


def _names(names: list[str], required: Collection[str], known: Collection[str]) -> str | None:
    if len(set(names)) != len(names):
        return "repeated joint names"
    if unknown := [n for n in names if n not in known]:
        return f"unknown joints {unknown[:5]}"
    if missing := [n for n in required if n not in names]:
        return f"state/joints lacks joints {missing[:5]}"
    return None


def _beyond(names: list[str], q: list[float]) -> str | None:
    if max(map(abs, q), default=0.0) <= ANGLE_MAX:  # (the common case, at C speed: no joint near the bound)
        return None
    if far := [n for n, x in zip(names, q, strict=True) if abs(x) > ANGLE_MAX and n not in CONTINUOUS]:
        return f"joints {far[:5]} beyond +-{ANGLE_MAX:g} rad (only a continuous joint, a wheel, may be)"
    return None


class JointStateCheck:
    """`check_joint_state` of one input stream, its name checks done once per list of names: a state whose names
    equal those of the last state that passed is checked for its lengths and its angles only (the sim sends the
    same names every tick; their checks were most of the check's cost). Any other list is checked in full."""

    def __init__(self, required: Collection[str], known: Collection[str] = STATE_JOINTS) -> None:
        self.required, self.known = tuple(required), known
        self._passed: list[str] | None = None  # the names of the last state that passed

    def __call__(self, m: JointState) -> str | None:
        if m.names == self._passed:
            return _lengths(m) or _beyond(m.names, m.q)
        err = check_joint_state(m, self.required, self.known)
        if err is None:
            self._passed = list(m.names)
        return err


class PartError(str):
    """An error text about one part of a message that carries both arms (`part`: the arm): the message is
    rejected whole, and the shell also counts the reject under the part's per-arm stream (`vtr/left`), as the
    per-arm streams were counted before one message carried both arms."""

    part: str

    def __new__(cls, text: str, part: str) -> PartError:
        e = super().__new__(cls, text)
        e.part = part
        return e


def check_arms(arms: Collection[str], what: str) -> str | None:
    """Both arms (the model's), no other: a message of both arms without one is rejected, counted for that arm."""
    if missing := [a for a in rm.ARMS if a not in arms]:
        return PartError(f"{what} lacks the {missing[0]} arm", missing[0])
    return None


def check_arms_state(m: ArmsState) -> str | None:
    """`vtr`: both arms, each with q and every row of J one per joint of that arm (the model's order)."""
    if e := check_arms(m.arms, "vtr"):
        return e
    for a, v in m.arms.items():
        n = len(rm.ARM_JOINTS[a])
        if len(v.q) != n or any(len(row) != n for row in v.J):
            return PartError(f"vtr {a}: q ({len(v.q)}) and J ({[len(r) for r in v.J]}) must have {n} joints", a)
    return None
