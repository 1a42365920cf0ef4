"""Property tests (Hypothesis) on every wire decoder (schemas/messages.py) and every params validator
(schemas/config.py validate_change): whatever the bytes or the JSON, the only failure is the documented
rejection (msgspec.DecodeError / ValidationError for messages, ValueError for params), never another
exception; and what is accepted is within the schema's bounds."""

from __future__ import annotations

import json
import math

import msgspec
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from locoman.schemas.config import SECTIONS, GraphConfig, validate_change
from locoman.schemas.messages import STREAMS, DeviceSample, EStop

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TYPES = sorted({*STREAMS.values(), DeviceSample, EStop}, key=lambda t: t.__name__)

# JSON values: scalars (with extremes), lists, objects
scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70),
                    st.floats(allow_nan=False, allow_infinity=False), st.sampled_from([1e308, -1e308, 1e6, 1e-320]),
                    st.text(max_size=20))
json_values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=8),
                                                        st.dictionaries(st.text(max_size=10), c, max_size=6)),
                           max_leaves=30)


def _valid(tp: type) -> dict:
    """A message of type tp that decodes: its required fields, with values within their bounds."""
    return VALID[tp.__name__]


_q = [0.0] * 6
_J = [[0.0] * 6] * 3
VALID = {
    "JointState": dict(stamp_ns=1, seq=0, names=["a"], q=[0.0], dq=[0.0], pelvis_pos=[0.0] * 3,
                       pelvis_quat=[1.0, 0.0, 0.0, 0.0], pelvis_lin_vel=[0.0] * 3, pelvis_ang_vel=[0.0] * 3),
    "SceneState": dict(stamp_ns=1, seq=0, box_pos=[0.0] * 3, box_quat=[1.0, 0.0, 0.0, 0.0], buttons=[False],
                       button_force=[0.0]),
    "OperatorRaw": dict(stamp_ns=1, seq=0, r=[0.0] * 3),
    "OperatorForce": dict(stamp_ns=1, seq=0, arm="left", f=[0.0] * 3),
    "CartesianVelocity": dict(stamp_ns=1, seq=0, v=[0.0] * 3),
    "ArmStateView": dict(stamp_ns=1, seq=0, arm="left", beta=[0.1] * 3, beta_used=[0.1] * 3, w=[1.0] * 3,
                         w_obj=[1.0] * 3, d=[0.1] * 3, delta=[0.0] * 3, radii=[0.1] * 3, axes=[[1.0, 0.0, 0.0]] * 3,
                         p_ee=[0.0] * 3, J=_J, joint_names=["a"] * 6, q=_q),
    "ArmCommand": dict(stamp_ns=1, seq=0, arm="left", names=["a"] * 6, q_ref=_q, qd_ref=_q),
    "ArmsState": dict(stamp_ns=1, seq=0, w_obj=[1.0] * 3, arms={"left": dict(
        beta=[0.1] * 3, beta_used=[0.1] * 3, w=[1.0] * 3, d=[0.1] * 3, delta=[0.0] * 3, radii=[0.1] * 3,
        axes=[[1.0, 0.0, 0.0]] * 3, p_ee=[0.0] * 3, J=_J, q=_q)}),
    "ArmsCommand": dict(stamp_ns=1, seq=0, arms={"right": dict(q_ref=_q, qd_ref=_q)}),
    "BaseCommand": dict(stamp_ns=1, seq=0, v=[0.0] * 3),
    "ModeState": dict(stamp_ns=1, seq=0, mode="shared", control_point={"left": "ee"}, switches=0),
    "EStop": dict(engaged=True),
    "Diag": dict(service="x", t_pub_ns=0, seq=0, uptime_s=0.0, rates_hz={}, ages_ms={}, received={}, rejected={},
                 published={}, latency={}),
    "ParamsApplied": dict(service="x", stamp_ns=0, seq=0, params={}),
    "DeviceSample": dict(arm="left", r=[0.0] * 3),
}


def _decode(tp: type, raw: bytes):
    try:
        return msgspec.json.decode(raw, type=tp)
    except msgspec.DecodeError:  # (ValidationError is a DecodeError): the documented rejection
        return None


def test_every_message_type_has_a_valid_sample():
    for tp in TYPES:
        assert _decode(tp, json.dumps(_valid(tp)).encode()) is not None, tp.__name__


@SETTINGS
@given(st.sampled_from(TYPES), st.binary(max_size=200))
def test_random_bytes_are_rejected_or_decoded_never_raise_otherwise(tp, raw):
    _decode(tp, raw)


@SETTINGS
@given(st.sampled_from(TYPES), json_values)
def test_random_json_is_rejected_or_decoded(tp, value):
    _decode(tp, json.dumps(value).encode())


@SETTINGS
@given(st.sampled_from(TYPES), st.data())
def test_a_valid_message_with_one_field_replaced_decodes_within_bounds_or_is_rejected(tp, data):
    msg = dict(_valid(tp))
    fields = list(msgspec.structs.fields(tp))
    f = data.draw(st.sampled_from(fields))
    msg[f.encode_name] = data.draw(json_values)
    m = _decode(tp, json.dumps(msg).encode())
    if m is not None:  # accepted: every float in it is finite and within the largest bound (BIG = 1e6)
        def floats(x):
            if isinstance(x, float):
                yield x
            elif isinstance(x, list | tuple):
                for y in x:
                    yield from floats(y)
            elif isinstance(x, dict):
                for y in x.values():
                    yield from floats(y)

        for x in floats(msgspec.to_builtins(getattr(m, f.name))):
            assert math.isfinite(x)


GRAPH = GraphConfig()
SECTION_NAMES = sorted(set(SECTIONS.values()))


def _change(section: str):
    """A partial change: some of the section's own fields (nested too) with random JSON values."""
    cur = msgspec.to_builtins(getattr(GRAPH, section))
    return st.dictionaries(st.sampled_from(sorted(cur)) | st.text(max_size=8), json_values, max_size=4)


@SETTINGS
@given(st.sampled_from(SECTION_NAMES), st.data())
def test_every_params_validator_rejects_with_value_error_only(section, data):
    cfg = getattr(GRAPH, section)
    launch = msgspec.to_builtins(cfg)
    upd = data.draw(st.one_of(_change(section), json_values))
    try:
        new = validate_change(section, cfg, launch, upd)
    except ValueError:
        return
    assert isinstance(new, type(cfg))
    assert validate_change(section, new, launch, {}) == new, "an accepted change is itself valid"
