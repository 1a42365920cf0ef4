"""Operator profiles: the evaluation's operators differ per seed, as people do.

A profile set states ranges; `draw_profile(set, seed)` draws one operator from them, uniformly and
independently per parameter, from a random stream of its own (seeded by the run's seed, apart from the
operator's noise stream): the same seed gives the same operator, every time. The parameters:

- reaction_s [s]: the perception delay (OperatorModelConfig.reaction_s);
- gain_scale [-]: how hard this person drives for a given error; multiplies gain, rate_gain and base_gain of
  the scenario's operator (its tuning is the middle of the range);
- switch_s [s]: the time a person needs to switch the control point (the stall baseline's);
- anticipate_switch_s [s]: the same for the anticipating baseline (a trained, prepared person: shorter);
- noise_m [m]: the tracking noise std.

A range of (lo, hi) with lo == hi fixes that parameter; None keeps the scenario's value. The set "fixed" is the
scenario's own operator on every seed (only the noise stream differs: the table before profiles); "people" is
the evaluation's default. A scenario names its set (`[scenario] profiles = ...`); `locoman eval --profiles`
overrides it. Pure: no Zenoh.
"""

from __future__ import annotations

import msgspec
import numpy as np

from locoman.schemas.config import OperatorModelConfig

Range = tuple[float, float] | None

PROFILE_STREAM = 0x0B5E  # the profile's random stream: SeedSequence((seed, PROFILE_STREAM)), apart from the noise's


class ProfileSet(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    reaction_s: Range = None
    gain_scale: Range = None
    switch_s: Range = None
    anticipate_switch_s: Range = (0.4, 0.4)
    noise_m: Range = None


PROFILE_SETS = {
    "fixed": ProfileSet(name="fixed"),
    # stated ranges: reaction 0.15-0.40 s (visual reaction and tracking latency), a third of the tuning either way,
    # a manual control-point switch 0.5-1.5 s (the earlier fixed 1 s in the middle), 0.25-0.5 s when prepared,
    # and 1-6 mm of tracking noise
    "people": ProfileSet(name="people", reaction_s=(0.15, 0.40), gain_scale=(0.75, 1.25), switch_s=(0.5, 1.5),
                         anticipate_switch_s=(0.25, 0.5), noise_m=(0.001, 0.006)),
}
FIELDS = ("reaction_s", "gain_scale", "switch_s", "anticipate_switch_s", "noise_m")


def profile_set(name: str) -> ProfileSet:
    if name not in PROFILE_SETS:
        raise ValueError(f"unknown operator profile set {name!r}; valid: {sorted(PROFILE_SETS)}")
    return PROFILE_SETS[name]


def draw_profile(ps: ProfileSet, seed: int) -> dict[str, float]:
    """One operator of the set for this seed: {parameter: value} of the parameters the set ranges over (every
    parameter is drawn, in FIELDS order, so one range does not shift the others' draws)."""
    rng = np.random.default_rng(np.random.SeedSequence((int(seed) & 0xFFFFFFFF, PROFILE_STREAM)))
    out = {}
    for f in FIELDS:
        u = float(rng.random())
        r = getattr(ps, f)
        if r is not None:
            lo, hi = r
            if hi < lo:
                raise ValueError(f"profile set {ps.name}: {f} range {r} has hi < lo")
            out[f] = lo + u * (hi - lo)
    return out


def apply_profile(cfg: OperatorModelConfig, prof: dict[str, float], rule: str = "stall") -> OperatorModelConfig:
    """The scenario's operator `cfg` as this person: the drawn values set (gain_scale multiplying the gains), the
    switch rule `rule` ("stall" | "anticipate") with its switch time."""
    k = prof.get("gain_scale", 1.0)
    switch = prof.get("anticipate_switch_s" if rule == "anticipate" else "switch_s", cfg.switch_s)
    return msgspec.structs.replace(
        cfg, gain=cfg.gain * k, rate_gain=cfg.rate_gain * k, base_gain=cfg.base_gain * k,
        reaction_s=prof.get("reaction_s", cfg.reaction_s), noise_m=prof.get("noise_m", cfg.noise_m),
        switch_s=switch, switch_rule=rule)
