"""Properties of the graph configuration (locoman.schemas.config), the launcher's pure helpers (parse_sets,
enabled_services) and the service registry's stop order."""

from __future__ import annotations

import subprocess
import sys

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from locoman.deploy import DEFAULT_GRAPH, DEPLOY_DIR
from locoman.launch import LaunchError, enabled_services, parse_sets
from locoman.registry import DEFAULT_ENABLED, SERVICES, STOP_FIRST, STOP_LAST, stop_order
from locoman.schemas.config import (
    CONTROL_RATE_HZ,
    GraphConfig,
    Thresholds,
    VtrConfig,
    load_graph,
    merge,
    to_dict,
    without_removed,
)


def test_default_graph_file_loads():
    """deploy/local.toml is the default graph and decodes into a valid GraphConfig."""
    assert DEFAULT_GRAPH == DEPLOY_DIR / "local.toml" and DEFAULT_GRAPH.is_file()
    g = load_graph()
    assert g == load_graph(DEFAULT_GRAPH)
    assert g.robot == "centauro" and g.clock == "realtime" and g.rate_hz == CONTROL_RATE_HZ
    assert g.dt == pytest.approx(1 / CONTROL_RATE_HZ)
    assert g.ingest.source == "script" and g.ingest.arms == ["left"]
    assert g.vtr.thresholds["left"].d == [0.16, 0.16, 0.16]
    assert g.launch["panel"].enabled and g.launch["recorder"].enabled


@pytest.mark.parametrize("path", sorted(DEPLOY_DIR.glob("*.toml")), ids=lambda p: p.name)
def test_every_graph_file_loads_and_round_trips(path):
    """Every graph file in deploy/ loads; its resolved form (what the launcher writes) decodes to the same."""
    g = load_graph(path)
    assert msgspec.convert(to_dict(g), GraphConfig) == g
    assert msgspec.json.decode(msgspec.json.encode(g), type=GraphConfig) == g


@pytest.mark.parametrize("override", [
    {"bogus": 1},
    {"sim": {"bogus": 1}},
    {"arm": {"Kp": 1.0}},
    {"vtr": {"thresholds": {"left": {"dd": [0.1, 0.1, 0.1]}}}},
    {"launch": {"panel": {"enable": False}}},
    {"ingest": {"operator": {"r_maxx": 0.1}}},
])
def test_unknown_fields_are_rejected_by_name(override):
    """A typo anywhere in the graph is an error naming the field, not a silently ignored setting."""
    bad = next(iter(_leaves(override)))
    with pytest.raises(msgspec.ValidationError, match=f"unknown field `{bad}`"):
        load_graph(None, override)


def _leaves(d: dict):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v)
        else:
            yield k


@pytest.mark.parametrize("override", [
    {"rate_hz": 0.0}, {"clock": "fast"}, {"robot": "Bad Name"}, {"sim": {"cmd_timeout_s": -1.0}},
    {"ingest": {"arms": ["left", "middle"]}}, {"vtr": {"thresholds": {"middle": {}}}},
    {"base": {"v_max": [0.4, -0.1, 0.1]}}, {"base": {"K_nu": [0.02, 0.02]}},
])
def test_out_of_domain_values_are_rejected(override):
    with pytest.raises(msgspec.ValidationError):
        load_graph(None, override)


def test_threshold_delta_above_d_is_rejected():
    """Eq. 5 needs 0 <= delta <= d per axis: delta > d on any axis is an error naming the axis; delta = d is
    fine (also through a graph override)."""
    Thresholds(d=[0.1, 0.1, 0.1], delta=[0.1, 0.0, 0.05])
    Thresholds(d=[0.0, 0.0, 0.0], delta=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"delta\[1\]"):
        Thresholds(d=[0.1, 0.1, 0.1], delta=[0.0, 0.2, 0.0])
    with pytest.raises(msgspec.ValidationError, match=r"delta\[2\]"):
        msgspec.convert({"d": [0.1, 0.1, 0.1], "delta": [0.0, 0.0, 0.11]}, Thresholds)
    with pytest.raises(msgspec.ValidationError, match=r"delta\[0\]"):
        load_graph(None, {"vtr": {"thresholds": {"left": {"delta": [0.2, 0.04, 0.04]}}}})
    with pytest.raises(ValueError, match=">= 0"):
        Thresholds(d=[0.1, -0.1, 0.1], delta=[0.0, 0.0, 0.0])


def test_missing_arm_thresholds_get_the_defaults():
    v = msgspec.convert({"thresholds": {"left": {"d": [0.2, 0.2, 0.2]}}}, VtrConfig)
    assert v.thresholds["left"].d == [0.2, 0.2, 0.2] and v.thresholds["right"] == Thresholds()


def test_merge_is_recursive_and_does_not_modify_its_inputs():
    """Nested dicts merge key by key (upd wins on leaves); a non-dict replaces; the inputs are unchanged."""
    base = {"a": {"b": 1, "c": {"d": 2, "e": 3}}, "f": [1, 2], "g": 5}
    upd = {"a": {"c": {"e": 30}, "x": 9}, "f": [3], "g": {"h": 1}}
    out = merge(base, upd)
    assert out == {"a": {"b": 1, "c": {"d": 2, "e": 30}, "x": 9}, "f": [3], "g": {"h": 1}}
    assert base == {"a": {"b": 1, "c": {"d": 2, "e": 3}}, "f": [1, 2], "g": 5}
    assert upd == {"a": {"c": {"e": 30}, "x": 9}, "f": [3], "g": {"h": 1}}
    assert load_graph(None, {"sim": {"squat_min": -0.1}}).sim.squat_max == 0.05  # the rest of [sim] stays


@pytest.mark.parametrize(("section", "name"), [("sim", "seed"), ("arm", "input")])
def test_a_removed_field_is_refused_with_what_to_do(section, name):
    """`sim.seed` and `arm.input` were never read and are gone: an older graph file that sets one is refused
    with a message naming the field and saying to remove it (not a bare "unknown field")."""
    with pytest.raises(msgspec.ValidationError, match=rf"`{section}\.{name}` is no longer a graph field.*remove it"):
        load_graph(None, {section: {name: "force" if name == "input" else 0}})


def test_a_graph_recorded_with_the_removed_fields_still_decodes():
    """A session recorded before the removal carries `sim.seed` and `arm.input` in its resolved graph: they are
    dropped on reading (nothing ever read them), and the rest decodes as before."""
    old = to_dict(GraphConfig())
    old["sim"]["seed"], old["arm"]["input"] = 0, "force"
    d, dropped = without_removed(old)
    assert dropped == ["sim.seed", "arm.input"] and msgspec.convert(d, GraphConfig) == GraphConfig()
    assert old["sim"]["seed"] == 0, "the recorded dict itself is left as it was"


def test_parse_sets_parses_json_values_and_nested_keys():
    """`a.b.c=value`: the value as JSON if it parses, else the raw string; dotted keys nest; '=' in a value
    is kept."""
    out = parse_sets(["sim.cmd_timeout_s=0.2", 'ingest.arms=["left","right"]', "robot=mybot", "clock=lockstep",
                      "vtr.thresholds.left.d=[0.1,0.1,0.1]", "launch.panel.enabled=false", "ingest.file=a=b.jsonl",
                      "ingest.seed=3", 'ingest.mode="baseline"'])
    assert out == {
        "sim": {"cmd_timeout_s": 0.2},
        "ingest": {"arms": ["left", "right"], "file": "a=b.jsonl", "seed": 3, "mode": "baseline"},
        "robot": "mybot", "clock": "lockstep",
        "vtr": {"thresholds": {"left": {"d": [0.1, 0.1, 0.1]}}},
        "launch": {"panel": {"enabled": False}},
    }
    g = load_graph(None, out)
    assert g.sim.cmd_timeout_s == 0.2 and g.ingest.arms == ["left", "right"] and not g.launch["panel"].enabled
    assert g.vtr.thresholds["left"].delta == [0.04, 0.04, 0.04]
    with pytest.raises(ValueError, match="key=value"):
        parse_sets(["sim.seed"])


@pytest.mark.parametrize("items", [["sim=1", "sim.seed=2"], ["sim.seed=1", "sim.seed.x=2"]])
def test_parse_sets_rejects_a_key_that_is_both_a_value_and_a_table(items):
    """`sim=1` then `sim.seed=2` cannot both hold: a ValueError (what the CLI reports) naming the key, not a
    TypeError from deep inside."""
    with pytest.raises(ValueError, match="sim"):
        parse_sets(items)


def test_enabled_services_honours_launch_sections():
    """Default: DEFAULT_ENABLED plus what [launch.X] enables, in SERVICES (start) order; enabled = false
    removes a service; another host's services are not started here."""
    g = load_graph()
    assert enabled_services(g) == [n for n in SERVICES if n in DEFAULT_ENABLED or n in ("recorder", "panel")]
    g = load_graph(None, {"launch": {"vtr": {"enabled": False}, "panel": {"enabled": False}}})
    names = enabled_services(g)
    assert "vtr" not in names and "panel" not in names and "recorder" in names
    g = load_graph(None, {"launch": {"panel": {"host": "operator-pc"}}})
    assert "panel" not in enabled_services(g)
    assert enabled_services(g, host="operator-pc") == ["panel"]
    bare = msgspec.convert({}, GraphConfig)
    assert enabled_services(bare) == list(DEFAULT_ENABLED)


def test_enabled_services_rejects_unknown_names_listing_the_services():
    g = load_graph(None, {"launch": {"simulator": {"enabled": True}}})
    with pytest.raises(LaunchError, match="simulator") as e:
        enabled_services(g)
    for n in SERVICES:
        assert n in str(e.value)


@given(st.lists(st.sampled_from(list(SERVICES)), unique=True))
@settings(max_examples=200, deadline=None)
def test_stop_order_puts_the_operator_first_and_sim_recorder_router_last(names):
    """A permutation of the running services: ingest, panel first; then the others in reverse start order;
    then sim, recorder, router (so the recording and the routing outlive every publisher)."""
    order = stop_order(names)
    assert sorted(order) == sorted(names)
    first = [n for n in STOP_FIRST if n in names]
    last = [n for n in STOP_LAST if n in names]
    assert order[: len(first)] == first
    assert order[len(order) - len(last):] == last
    assert order[len(first): len(order) - len(last)] == [n for n in reversed(names) if n not in first + last]


def test_stop_order_of_the_full_graph():
    assert stop_order(list(SERVICES)) == ["ingest", "panel", "foxglove", "base", "arm", "vtr", "sim",
                                          "recorder", "router"]


@pytest.mark.parametrize("sets", [["sim.rate_hz"], ["recorder.enabled=false"], ["launch.recorder.enabled=flase"]])
def test_the_cli_rejects_a_bad_override_with_a_message_not_a_traceback(sets):
    args = [a for s in sets for a in ("--set", s)]
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "launch", *args], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "invalid graph configuration" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_the_operator_rate_divides_the_control_rate_and_stays_below_the_input_timeout():
    g = load_graph(None, {"rate_hz": 1000.0, "ingest": {"rate_hz": 100.0}})
    assert g.operator_every == 10 and g.dt_ns == 1_000_000
    assert [g.operator_tick_ns(k * 1_000_000) for k in (0, 9, 10, 19, 25)] == [0, 0, 10_000_000, 10_000_000, 20_000_000]
    assert load_graph(None, {"ingest": {"rate_hz": 0.0}}).operator_every == 1  # 0: every tick
    with pytest.raises(ValueError, match="above the control rate"):
        load_graph(None, {"rate_hz": 500.0, "ingest": {"rate_hz": 1000.0}})
    with pytest.raises(ValueError, match="input timeout"):
        load_graph(None, {"ingest": {"rate_hz": 5.0}})  # 200 ms between operator ticks > 100 ms timeout


def test_launch_scenario_applies_its_graph_settings_under_the_command_line_ones():
    """`locoman launch --scenario` (the README's main job): the scenario's [graph], its task, then --set."""
    from locoman.cli import scenario_overrides
    path = str(DEPLOY_DIR.parent / "scenarios" / "reaching.toml")  # the checkout's scenarios/
    g = load_graph(None, scenario_overrides(path, parse_sets(["rate_hz=1000", "ingest.loop=true"])))
    assert g.ingest.source == "script" and g.ingest.script == path
    assert g.rate_hz == 1000.0 and g.ingest.loop  # the command line wins
    assert g.ingest.operator.gain == 0.1 and g.vtr.thresholds["left"].d == [0.16, 0.22, 0.16]  # the scenario's
    assert load_graph(None, scenario_overrides(path, {})).rate_hz == 250.0
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "launch", "--scenario", "no/such.toml"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no/such.toml" in r.stderr and "Traceback" not in r.stderr


def test_launch_bounds_let_safety_params_move_only_to_their_safe_side():
    from locoman.schemas.config import beyond_launch_bounds

    launch = {"v_max": [0.4, 0.4, 0.1], "input_timeout_s": 0.1, "a_max": [4.0, 4.0, 2.0]}
    assert beyond_launch_bounds("base", launch, {**launch, "v_max": [0.1, 0.4, 0.0]}) == []
    assert beyond_launch_bounds("base", launch, {**launch, "v_max": [0.1, 0.5, 0.0]})
    assert beyond_launch_bounds("base", launch, {**launch, "input_timeout_s": 10.0})
    sim = {"squat_min": -0.15, "squat_max": 0.05, "paused": True}
    assert beyond_launch_bounds("sim", sim, {**sim, "squat_min": -0.1, "squat_max": 0.0, "paused": False}) == []
    assert beyond_launch_bounds("sim", sim, {**sim, "squat_min": -0.2})
    assert beyond_launch_bounds("sim", {**sim, "paused": False}, {**sim, "paused": True})
    assert beyond_launch_bounds("vtr", {}, {"thresholds": {}}) == [], "no bounds on the operator's params"


def test_the_robot_sides_guards_cannot_be_lifted_at_run_time():
    """The base guard's bounds, the tip watch and the arms' following-error bounds (drives and controller) move only
    to their safe side after launch: a run-time params change that raises a force or lead bound, or lowers (or turns
    off) the tipping margin, is refused with the reason; tightening them is accepted."""
    from locoman.schemas.config import ArmConfig, SimConfig, validate_change

    sim = SimConfig()
    launch = msgspec.to_builtins(sim)
    for f, v in (("contact_force_max_n", 400.0), ("contact_force_soft_n", 200.0), ("tip_margin_m", 0.0),
                 ("arm_lead_max_rad", 0.3)):
        with pytest.raises(ValueError, match=f"beyond the bounds fixed at launch: sim.{f}"):
            validate_change("sim", sim, launch, {f: v})
    tighter = validate_change("sim", sim, launch, {"contact_force_max_n": 200.0, "contact_force_soft_n": 100.0,
                                                   "tip_margin_m": 0.08, "arm_lead_max_rad": 0.05})
    assert tighter.contact_force_max_n == 200.0 and tighter.arm_lead_max_rad == 0.05
    arm = ArmConfig()
    with pytest.raises(ValueError, match="beyond the bounds fixed at launch: arm.lead_max_rad"):
        validate_change("arm", arm, msgspec.to_builtins(arm), {"lead_max_rad": 0.5})
    assert validate_change("arm", arm, msgspec.to_builtins(arm), {"lead_max_rad": 0.05}).lead_max_rad == 0.05


def test_real_time_drops_for_a_full_subscriber_but_never_an_e_stop_and_lockstep_never_drops():
    """`GraphConfig.blocks`: the publishers' congestion control per stream (BLOCK or DROP)."""
    from locoman.schemas.keys import ESTOP, ESTOP_OPERATOR, STATE_JOINTS, VTR
    rt = msgspec.convert({"clock": "realtime"}, GraphConfig)
    ls = msgspec.convert({"clock": "lockstep"}, GraphConfig)
    assert not rt.blocks(STATE_JOINTS) and not rt.blocks(VTR)
    assert rt.blocks(ESTOP) and rt.blocks(ESTOP_OPERATOR)
    assert all(ls.blocks(s) for s in (STATE_JOINTS, VTR, ESTOP, ESTOP_OPERATOR))
