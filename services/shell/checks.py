"""Semantic checks on decoded inputs (the schemas check types, shapes of fixed size, ranges): the joint names and
the lengths that belong together. Each returns an error text (the input is rejected and counted) or None."""

from __future__ import annotations

from collections.abc import Collection

from locoman.core import model as rm
from locoman.schemas.messages import JointState, VtrState

STATE_JOINTS = frozenset(rm.POSITION_JOINTS + rm.WHEEL_JOINTS)  # what the sim's state/joints names


def check_joint_state(m: JointState, required: Collection[str], known: Collection[str] = STATE_JOINTS) -> str | None:
    """`state/joints`: names, q and dq of one length, names unique and all `known` (the model's), none of
    `required` missing."""
    if len(m.q) != len(m.names) or len(m.dq) != len(m.names):
        return "names, q and dq differ in length"
    if len(set(m.names)) != len(m.names):
        return "repeated joint names"
    if unknown := [n for n in m.names if n not in known]:
        return f"unknown joints {unknown[:5]}"
    if missing := [n for n in required if n not in m.names]:
        return f"state/joints lacks joints {missing[:5]}"
    return None


def check_vtr(m: VtrState, arm: str) -> str | None:
    """`vtr/<arm>`: for that arm, its joints in the model's order, q and every row of J one per joint."""
    if m.arm != arm:
        return f"arm {m.arm} on the {arm} key"
    names = rm.ARM_JOINTS[arm]
    if tuple(m.joint_names) != names:
        return f"joints {m.joint_names[:8]} are not the {arm} arm's {list(names)}"
    if len(m.q) != len(names) or any(len(row) != len(names) for row in m.J):
        return f"q ({len(m.q)}) and J ({[len(r) for r in m.J]}) must have {len(names)} joints"
    return None
