"""Properties of the wire schemas (locoman.schemas.messages, locoman.schemas.keys): Foxglove JSON Schemas that
validate real encoded messages, the stream -> type registry, bounded decoding, and key validation."""

from __future__ import annotations

import json

import jsonschema
import msgspec
import numpy as np
import pytest

from locoman.schemas import messages as M
from locoman.schemas.keys import ARMS, Keys, check_arm, service_of_alive

Z3 = [0.0, 0.0, 0.0]
EYE = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
EXAMPLES: dict[type, msgspec.Struct] = {
    M.JointState: M.JointState(stamp_ns=1, seq=0, names=["j1"], q=[0.1], dq=[0.0], pelvis_pos=[0.0, 0.0, 0.9],
                               pelvis_quat=[1.0, 0.0, 0.0, 0.0], pelvis_lin_vel=Z3, pelvis_ang_vel=Z3,
                               applied_arm_seq={"left": 3}, applied_base_seq=2),
    M.SceneState: M.SceneState(stamp_ns=1, seq=0, box_pos=[1.0, 0.0, 0.9], box_quat=[1.0, 0.0, 0.0, 0.0],
                               buttons=[False, True, False], button_force=[0.0, 2.5, 0.0],
                               ee_pos={"left": [0.5, 0.2, 1.1]}),
    M.OperatorRaw: M.OperatorRaw(stamp_ns=1, seq=0, r=[0.1, 0.0, 0.0], tracking=True, control_point="base"),
    M.OperatorForce: M.OperatorForce(stamp_ns=1, seq=0, arm="left", f=[10.0, 0.0, -5.0], input="velocity"),
    M.CartesianVelocity: M.CartesianVelocity(stamp_ns=1, seq=0, v=[0.1, 0.0, 0.0]),
    M.ArmStateView: M.ArmStateView(stamp_ns=1, seq=0, arm="right", beta=[0.2, 0.3, 0.4], beta_used=[0.2, 0.3, 0.4],
                           w=[1.0, 0.5, 0.0], w_obj=[0.5, 0.5, 0.0], d=[0.16] * 3, delta=[0.04] * 3,
                           radii=[0.2, 0.3, 0.4], axes=EYE, p_ee=[0.5, -0.2, 0.1], J=[[0.1] * 6] * 3,
                           joint_names=[f"j{i}" for i in range(6)], q=[0.0] * 6, torso_yaw=0.1),
    M.ArmCommand: M.ArmCommand(stamp_ns=1, seq=0, arm="left", names=["j1"], q_ref=[0.1], qd_ref=[0.0],
                               input="force", limited=True),
    M.ArmsState: M.ArmsState(stamp_ns=1, seq=0, w_obj=[0.5, 0.5, 0.0], torso_yaw=0.1, arms={
        a: M.ArmState(beta=[0.2, 0.3, 0.4], beta_used=[0.2, 0.3, 0.4], w=[1.0, 0.5, 0.0], d=[0.16] * 3,
                    delta=[0.04] * 3, radii=[0.2, 0.3, 0.4], axes=EYE, p_ee=[0.5, -0.2, 0.1], J=[[0.1] * 6] * 3,
                    q=[0.0] * 6) for a in ARMS}),
    M.ArmsCommand: M.ArmsCommand(stamp_ns=1, seq=0, estop=True, arms={
        a: M.ArmCmd(q_ref=[0.1] * 6, qd_ref=[0.0] * 6, input="force", limited=a == "left", origin_ns=7)
        for a in ARMS}),
    M.BaseCommand: M.BaseCommand(stamp_ns=1, seq=0, v=[0.1, 0.0, 0.0], nu_arm={"left": [0.1, 0.0, 0.0]}),
    M.ModeState: M.ModeState(stamp_ns=1, seq=0, mode="baseline", control_point={"left": "ee"}, switches=2),
    M.EStop: M.EStop(engaged=True, source="cli", reason="test"),
    M.Diag: M.Diag(service="sim", t_pub_ns=5, seq=0, uptime_s=1.0, rates_hz={"a": 1.0}, ages_ms={"a": 2.0},
                   received={"a": 1}, rejected={"a": 0}, published={"b": 3},
                   latency={"a": M.LatencyStats(n=1, p50_us=1.0, p99_us=2.0, max_us=3.0, hist={49: 1})},
                   counters={"x": 1.0}),
    M.ParamsApplied: M.ParamsApplied(service="arm_left", stamp_ns=1, seq=0, params={"K": 3.0}),
}


def test_every_stream_type_has_an_example():
    assert set(M.STREAMS.values()) == set(EXAMPLES)


@pytest.mark.parametrize("tp", sorted(set(M.STREAMS.values()), key=lambda t: t.__name__), ids=lambda t: t.__name__)
def test_foxglove_schema_is_a_top_level_object_that_validates_an_encoded_message(tp):
    """Foxglove needs `type: object` at the top; the schema (with its $defs) is valid JSON Schema, accepts the
    encoded example, and rejects it with a field removed or an unknown field added (when forbidden)."""
    s = M.foxglove_schema(tp)
    assert s["type"] == "object" and s["title"] == tp.__name__
    assert "$ref" not in s
    jsonschema.Draft202012Validator.check_schema(s)
    doc = json.loads(M.encode(EXAMPLES[tp]))
    jsonschema.validate(doc, s, cls=jsonschema.Draft202012Validator)
    json.dumps(s)  # serialisable as the MCAP schema
    required = s.get("required", [])
    if required:
        bad = {k: v for k, v in doc.items() if k != required[0]}
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, s, cls=jsonschema.Draft202012Validator)
    if s.get("additionalProperties") is False:
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate({**doc, "zz_unknown": 1}, s, cls=jsonschema.Draft202012Validator)


@pytest.mark.parametrize("tp", sorted(set(M.STREAMS.values()), key=lambda t: t.__name__), ids=lambda t: t.__name__)
def test_encode_decode_round_trip(tp):
    """decode(encode(m)) == m for every stream type."""
    m = EXAMPLES[tp]
    assert msgspec.json.decode(M.encode(m), type=tp) == m


@pytest.mark.parametrize("pattern", list(M.STREAMS))
def test_message_type_resolves_every_stream_pattern(pattern):
    """Each pattern with its wildcard filled by a real name resolves to its type."""
    for fill in ("left", "right", "sim"):
        assert M.message_type(pattern.replace("*", fill)) is M.STREAMS[pattern]


def test_message_type_prefers_an_exact_pattern_over_a_wildcard(monkeypatch):
    """operator/object/velocity matches both 'operator/object/velocity' and 'operator/*/velocity': the exact
    one wins, in either registry order (a distinct type makes the choice visible)."""

    class Sentinel:
        pass

    base = dict(M.STREAMS)
    base["operator/object/velocity"] = Sentinel
    for order in (list(base.items()), list(reversed(base.items()))):
        monkeypatch.setattr(M, "STREAMS", dict(order))
        assert M.message_type("operator/object/velocity") is Sentinel
        assert M.message_type("operator/left/velocity") is M.CartesianVelocity


@pytest.mark.parametrize("stream", ["params/sim", "vtr/left/extra", "nope", "", "cmd/arms"])
def test_message_type_of_a_stream_without_a_type_is_none(stream):
    assert M.message_type(stream) is None


def _force(**over) -> bytes:
    d = {"stamp_ns": 1, "seq": 0, "arm": "left", "f": [1.0, 2.0, 3.0]}
    d.update(over)
    return json.dumps(d).encode()


@pytest.mark.parametrize(("payload", "err"), [
    (b'{"stamp_ns": 1, "seq": 0, "arm": "left", "f": [NaN, 0, 0]}', msgspec.DecodeError),  # JSON has no NaN
    (b'{"stamp_ns": 1, "seq": 0, "arm": "left", "f": [Infinity, 0, 0]}', msgspec.DecodeError),
    (b'{"stamp_ns": 1, "seq": 0, "arm": "left", "f": [1e999, 0, 0]}', msgspec.ValidationError),  # inf
    (_force(f=[1e5, 0.0, 0.0]), msgspec.ValidationError),  # beyond 1 kN
    (_force(f=[1.0, 2.0]), msgspec.ValidationError),
    (_force(f=[1.0, 2.0, 3.0, 4.0]), msgspec.ValidationError),
    (_force(typo=1), msgspec.ValidationError),
    (_force(arm="middle"), msgspec.ValidationError),
    (_force(stamp_ns=-1), msgspec.ValidationError),
    (_force(input="joystick"), msgspec.ValidationError),
    (b"{", msgspec.DecodeError),
])
def test_decode_rejects_bad_payloads(payload, err):
    """NaN, inf, huge, wrong-length, unknown-field and out-of-domain payloads never become messages."""
    with pytest.raises(err):
        msgspec.json.decode(payload, type=M.OperatorForce)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 2e6])
@pytest.mark.parametrize("tp", [M.JointState, M.ArmStateView, M.BaseCommand, M.ArmsState, M.ArmsCommand])
def test_bounded_floats_reject_non_finite_and_huge_values_everywhere(tp, value):
    """Every float field is bounded: put a bad value in the first float of the first vector field."""
    d = msgspec.to_builtins(EXAMPLES[tp])
    part = d["arms"]["left"] if "arms" in d else d  # a message of both arms: in an arm's part
    key = next(k for k, v in part.items() if isinstance(v, list) and v and isinstance(v[0], float))
    part[key] = [value, *part[key][1:]]
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert(d, tp)


def test_joint_vectors_are_bounded_in_length():
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({**msgspec.to_builtins(EXAMPLES[M.ArmCommand]), "q_ref": [0.0] * (M.MAX_JOINTS + 1)},
                        M.ArmCommand)


@pytest.mark.parametrize("name", ["Centauro", "my robot", "a/b", "", "_x", "robot*", "é", "centauro\n"])
def test_keys_reject_bad_robot_names_saying_what_is_allowed(name):
    """A robot name is one key chunk of [a-z0-9_-]; anything else (a trailing newline too) is refused."""
    with pytest.raises(ValueError, match="lowercase letters, digits") as e:
        Keys(name)
    assert repr(name) in str(e.value)


@pytest.mark.parametrize("arm", ["middle", "Left", "", "*"])
def test_keys_reject_unknown_arms_listing_the_valid_ones(arm):
    """Every per-arm key refuses an unknown arm and lists the valid ones."""
    k = Keys()
    for f in (k.operator_raw, k.operator_force, k.operator_velocity, check_arm):
        with pytest.raises(ValueError, match="valid arms: left, right"):
            f(arm)


def test_keys_layout_and_stream_round_trip():
    """Every key is under locoman/<robot>/, its stream part resolves to its message type, and the service of
    a liveliness key is its last chunk."""
    k = Keys("robot-2")
    typed = [k.state_joints, k.state_scene, k.operator_object_velocity, k.cmd_base, k.mode, k.estop, k.estop_operator,
             k.params_applied("sim"), k.diag("sim"), k.vtr, k.cmd_arm]
    for a in ARMS:
        typed += [k.operator_raw(a), k.operator_force(a), k.operator_velocity(a)]
    for key in typed:
        assert key.startswith("locoman/robot-2/")
        assert M.message_type(k.stream(key)) is not None, key
    assert M.message_type(k.stream(k.params("sim"))) is None
    assert service_of_alive(k.alive("arm_left")) == "arm_left"
    with pytest.raises(ValueError, match="not under"):
        k.stream("locoman/other/vtr/left")
    with pytest.raises(ValueError, match="invalid service name"):
        k.diag("Bad Name")


def test_one_message_per_tick_carries_both_arms_and_reads_back_per_arm():
    """`vtr` and `cmd/arm` carry both arms in one message; `arm_views` gives each arm the per-arm message of the
    contract before (what recordings made then hold): the shared fields and the arm's own, same stamp and seq."""
    k = Keys()
    assert M.message_type(k.stream(k.vtr)) is M.ArmsState and M.message_type(k.stream(k.cmd_arm)) is M.ArmsCommand
    assert M.message_type("vtr/left") is M.ArmStateView and M.message_type("cmd/arm/right") is M.ArmCommand  # old files
    v = msgspec.json.decode(M.encode(EXAMPLES[M.ArmsState]), type=M.ArmsState)
    views = M.arm_views(v)
    assert set(views) == set(ARMS)
    for a, x in views.items():
        assert isinstance(x, M.ArmStateView) and x.arm == a and (x.stamp_ns, x.seq) == (1, 0)
        assert x.w_obj == v.w_obj and x.torso_yaw == 0.1 and x.beta == v.arms[a].beta and x.J == v.arms[a].J
    c = M.arm_views(EXAMPLES[M.ArmsCommand])
    assert c["left"].limited and not c["right"].limited and c["right"].estop and c["right"].origin_ns == 7
    assert isinstance(c["left"], M.ArmCommand) and c["left"].names == []  # joint names are no longer sent
    assert M.arm_views(EXAMPLES[M.BaseCommand]) == {}
    assert M.per_arm_streams("vtr") == ("vtr/left", "vtr/right") and M.per_arm_streams("cmd/base") == ()
    assert b"names" not in M.encode(EXAMPLES[M.ArmsCommand]) and b"joint_names" not in M.encode(EXAMPLES[M.ArmsState])


@pytest.mark.parametrize("arms", [{}, {"left": 1}, {"middle": 1}])
def test_a_combined_message_with_an_unknown_arm_is_rejected_and_one_arm_is_refused_by_the_sim(arms):
    """An unknown arm name fails decoding; a message without both arms decodes (the controllers' validators
    refuse it: `check_arms_state`, the sim's `_check_arm`)."""
    d = msgspec.to_builtins(EXAMPLES[M.ArmsCommand])
    d["arms"] = {a: d["arms"]["left"] for a in arms}
    if "middle" in arms:
        with pytest.raises(msgspec.ValidationError):
            msgspec.convert(d, M.ArmsCommand)
    else:
        assert set(msgspec.convert(d, M.ArmsCommand).arms) == set(arms)


def test_a_wheel_rolled_far_is_a_valid_state_and_only_a_wheel_may_be_beyond_100_rad():
    """A wheel's angle is unwrapped: it passed 100 rad in one long shared reaching run (every `state/joints` then
    failed to decode, and the run's judge lost the state). Decoded up to +-1e6 rad; beyond +-100 rad only for a
    continuous joint (the semantic check, `check_joint_state`), as before for the others."""
    from locoman.core import model as rm
    from locoman.shell.checks import STATE_JOINTS, check_joint_state

    names = sorted(STATE_JOINTS)
    base = dict(stamp_ns=1, seq=0, dq=[0.0] * len(names), pelvis_pos=[0.0, 0.0, 0.9], pelvis_quat=[1.0, 0, 0, 0],
                pelvis_lin_vel=[0.0] * 3, pelvis_ang_vel=[0.0] * 3)
    q = [(-150.0 if n in rm.WHEEL_JOINTS else 0.1) for n in names]
    m = msgspec.json.decode(M.encode(M.JointState(names=names, q=q, **base)), type=M.JointState)
    assert check_joint_state(m, ()) is None
    arm = names.index(rm.ARM_JOINTS["left"][1])
    q[arm] = -150.0
    m = msgspec.json.decode(M.encode(M.JointState(names=names, q=q, **base)), type=M.JointState)
    assert "beyond +-100 rad" in check_joint_state(m, ()) and rm.ARM_JOINTS["left"][1] in check_joint_state(m, ())
    with pytest.raises(msgspec.ValidationError):
        msgspec.json.decode(M.encode(M.JointState(names=names, q=[2e6] * len(names), **base)), type=M.JointState)



def test_the_cached_state_check_says_what_the_full_check_says_message_by_message():
    """`JointStateCheck` (vtr's check of `state/joints`, its name checks done once per list of names) gives the same
    verdict and text as `check_joint_state` for every state of a stream whose names stay, change, go wrong and come
    back, and whose lengths and angles go wrong while the names stay the ones that passed."""
    from locoman.core import model as rm
    from locoman.shell.checks import STATE_JOINTS, JointStateCheck, check_joint_state

    names = sorted(STATE_JOINTS)
    required = rm.ARM_JOINTS["left"] + rm.ARM_JOINTS["right"]
    arm, wheel = names.index(rm.ARM_JOINTS["left"][1]), names.index(rm.WHEEL_JOINTS[0])

    def state(names=names, q=None, dq=None):
        q = [0.1] * len(names) if q is None else q
        return msgspec.json.decode(M.encode(M.JointState(
            stamp_ns=1, seq=0, names=names, q=q, dq=[0.0] * len(names) if dq is None else dq,
            pelvis_pos=[0.0, 0.0, 0.9], pelvis_quat=[1.0, 0, 0, 0], pelvis_lin_vel=[0.0] * 3,
            pelvis_ang_vel=[0.0] * 3)), type=M.JointState)

    def q_with(i, x):
        q = [0.1] * len(names)
        q[i] = x
        return q

    unknown = names[:-1] + ["not_a_joint"]
    stream = [
        state(), state(),  # the same names: the cached path
        state(q=q_with(arm, -150.0)), state(q=q_with(wheel, -150.0)),  # an arm joint beyond 100 rad; a wheel may be
        state(dq=[0.0] * (len(names) - 1)), state(q=[0.1] * (len(names) + 1)),  # lengths wrong, same names
        state(names=unknown), state(names=unknown),  # a name unknown (twice: not cached)
        state(names=[n for n in names if n != required[0]]),  # a required joint missing
        state(names=names[:-1] + names[:1]),  # a name repeated
        state(names=names[::-1]), state(names=names[::-1], q=q_with(len(names) - 1 - arm, 150.0)),  # reordered
        state(), state(q=q_with(arm, 150.0)),  # back
    ]
    check = JointStateCheck(required)
    verdicts = [check(m) for m in stream]
    assert verdicts == [check_joint_state(m, required) for m in stream]
    assert [v is None for v in verdicts] == [True, True, False, True, False, False, False, False, False, False, True,
                                             False, True, False]


def test_latency_windows_merge_into_the_p99_of_all_their_samples():
    """`merge_latency` over 1 s windows gives the quantile of all their samples together, within a bin (2 %) above
    the exact figure and never below it; the worst window's own p99 (the bench's figure before) is far above it
    when one second holds a burst. The histogram survives the wire (its int keys through JSON)."""
    rng = np.random.default_rng(3)
    wins = [rng.uniform(500, 3000, 300) for _ in range(19)] + [np.r_[rng.uniform(500, 3000, 290), np.full(10, 9e3)]]
    ws = [msgspec.json.decode(M.encode(M.latency_stats((1e3 * a).astype(np.int64))), type=M.LatencyStats)
          for a in wins]
    assert all(w.hist for w in ws) and sum(sum(w.hist.values()) for w in ws) == 6000
    every = np.concatenate(wins)
    for q in (0.5, 0.99):
        exact = float(np.percentile(every, 100 * q, method="inverted_cdf"))
        got = M.merge_latency(ws, q)
        assert exact <= got <= exact * 1.021, (q, exact, got)
    assert max(w.p99_us for w in ws) == pytest.approx(9e3)  # the burst's second
    assert M.merge_latency(ws, 0.99) < 3.1e3
    assert M.merge_latency(ws, 1.0) == pytest.approx(9e3)  # the top bin's edge is capped at the largest sample
    old = [M.LatencyStats(n=3, p50_us=1.0, p99_us=2.0, max_us=3.0)]  # a recording before histograms
    assert M.merge_latency(old, 0.99) is None and M.merge_latency([], 0.5) is None
