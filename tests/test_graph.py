"""The graph as data (locoman.schemas.graph): the declaration is consistent with itself and with what derives from
it (registry, config sections, lockstep participants, view mirrors, the benchmark's edges), and a declared service
can subscribe to and publish only what its node declares (a real Zenoh session on loopback)."""

from __future__ import annotations

import dataclasses
import os

import msgspec
import pytest
from graphs import free_port

from locoman.core.errors import LocomanError
from locoman.registry import DEFAULT_ENABLED, SERVICES, STOP_FIRST, STOP_LAST
from locoman.schemas import graph as G
from locoman.schemas.config import SECTIONS, GraphConfig, SimConfig
from locoman.schemas.keys import ARMS, VIEWED, VIEWED_STREAMS, pattern, viewed
from locoman.schemas.messages import ArmsCommand, JointState, message_type
from locoman.shell.service import Service, Undeclared


def test_the_registry_sections_and_participants_are_the_declarations():
    """What the launcher, the shells and the sim read is the declaration, service for service, in start order."""
    assert list(SERVICES) == [n.name for n in G.NODES]
    assert list(SERVICES) == ["router", "recorder", "sim", "vtr", "arm", "base", "ingest", "panel", "foxglove"]
    assert DEFAULT_ENABLED == ("router", "sim", "vtr", "arm", "base", "ingest")
    assert (STOP_FIRST, STOP_LAST) == (("ingest", "panel", "foxglove"), ("sim", "recorder", "router"))
    assert SECTIONS == {"sim": "sim", "vtr": "vtr", "arm": "arm", "base": "base",
                        "ingest": "ingest", "recorder": "recorder", "panel": "panel", "foxglove": "foxglove"}
    assert all(s in GraphConfig.__struct_fields__ for s in SECTIONS.values())
    assert SimConfig().lockstep_participants == ["arm", "base"]
    # a graph file or recording of the per-arm design names arm_left / arm_right: read as their successor
    assert SimConfig(lockstep_participants=["arm_left", "arm_right", "base"]).lockstep_participants == ["arm", "base"]
    assert G.node("arm").arm is None and G.node("arm_left") is None
    assert G.node("record-123") is None  # a tool's own recorder is not part of the graph


def test_every_input_has_a_publisher_and_every_stream_a_message_type():
    """Each concrete input of a service is some service's output (the recorder's `**` aside), exactly one
    service's for the control loop's tick inputs; every declared stream has a wire type (schemas/messages.py)."""
    for n in G.NODES:
        for i in n.inputs:
            if i.stream == "**":
                continue
            if "{" not in i.stream:
                assert any(m.publishes(i.stream) for m in G.NODES), (n.name, i.stream)
            if i.tick:
                G.publisher(i.stream)  # one, or ValueError
            assert message_type(pattern(i.stream)) is not None, i.stream
        for o in n.outputs:
            assert o.startswith("params/") or message_type(pattern(o)) is not None, o


def test_the_clock_waits_for_the_participants_and_they_answer_its_state():
    """Lockstep, read off the declaration: the clock's tick inputs come from exactly the participants, and each
    participant's tick inputs trace back to the clock's state through relays and the operator."""
    clock = next(n for n in G.NODES if n.lockstep == "clock")
    assert {G.publisher(i.stream) for i in clock.inputs if i.tick} == set(G.LOCKSTEP_PARTICIPANTS)
    assert G.OPERATOR == "ingest" and G.node(G.OPERATOR).input("state/joints").tick
    for p in G.LOCKSTEP_PARTICIPANTS:
        srcs = {G.publisher(i.stream) for i in G.node(p).inputs if i.tick}
        assert srcs and all(G.node(s).lockstep in ("relay", "operator") for s in srcs), (p, srcs)


def test_the_panels_latest_inputs_are_the_view_mirrored_streams():
    """The view mirrors exist for what a display takes the newest of: the panel's latest-value inputs."""
    latest = {i.stream for i in G.node("panel").inputs if i.latest}
    assert latest == {s.replace("{arm}", a) for s in VIEWED_STREAMS for a in ARMS}
    assert all(viewed(s) for s in latest) and {pattern(s) for s in VIEWED_STREAMS} == set(VIEWED)


def test_the_benchmarks_edges_are_the_tick_flow_of_the_driven_arm():
    from locoman.bench.graph_bench import EDGES

    assert EDGES == [(e.dst, e.stream, e.label) for e in G.tick_edges(("left",))]
    assert [(d, s) for d, s, _ in EDGES] == [
        ("vtr", "state/joints"), ("ingest", "state/joints"), ("arm", "vtr"),
        ("arm", "operator/left/force"), ("base", "vtr"), ("base", "operator/left/force"),
        ("sim", "cmd/arm"), ("sim", "cmd/base")]
    assert EDGES[0][2] == "sim -> vtr (state/joints)"


def test_one_arm_process_serves_both_arms_and_a_per_arm_node_still_expands():
    """The arm node is one service for both arms, on the one `vtr` and `cmd/arm` streams, with every arm's
    operator input; a node named with `{arm}` (the design before) is still one service per arm."""
    arm = G.node("arm")
    assert [i.stream for i in arm.inputs] == ["vtr", *(f"operator/{a}/{k}" for k in ("force", "velocity")
                                                       for a in ARMS), "operator/object/velocity"]
    assert arm.outputs == ("cmd/arm",) and G.node("vtr").outputs == ("vtr",)
    assert G.publisher("cmd/arm") == "arm" and G.publisher("vtr") == "vtr"
    assert G.node("sim").input("cmd/arm").tick and G.node("base").input("vtr").latest
    decl = tuple(dataclasses.replace(n, name="arm_{arm}", inputs=(G.Input("vtr/{arm}", latest=True, tick=True),),
                                     outputs=("cmd/arm/{arm}",)) if n.name == G.ARM else n for n in G.DECLARED)
    nodes = G.expand(decl)
    per = [n for n in nodes if n.arm]
    assert [(n.name, n.inputs[0].stream, n.outputs) for n in per] == [
        (f"arm_{a}", f"vtr/{a}", (f"cmd/arm/{a}",)) for a in ARMS]


@pytest.fixture
def vtr_shell():
    port = free_port()
    g = msgspec.convert({"zenoh": {"connect": [], "listen": [f"tcp/127.0.0.1:{port}"]}}, GraphConfig)
    svc = Service("vtr", g)  # the shell alone, under a declared name (no VtrService core)
    yield svc
    svc.stop_event.set()
    svc.session.close()


def test_a_declared_service_may_subscribe_and_publish_only_what_it_declares(vtr_shell):
    """Refused with `Undeclared`, a LocomanError: `Service.run` logs its message and exits 2 (no traceback)."""
    assert issubclass(Undeclared, LocomanError)
    svc = vtr_shell
    # a service object made in this process (a real-time graph, a control-path node) leaves its scheduling alone:
    # only `Service.run`, a service process's own entry, raises it (tests/test_sched.py)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    svc.subscribe(svc.keys.state_joints, JointState, lambda m: None)  # declared, latest
    assert svc.declared_input("state/joints").latest
    svc.publisher(svc.keys.vtr).undeclare()
    with pytest.raises(Undeclared, match="does not declare among its inputs"):
        svc.subscribe(svc.keys.cmd_arm, ArmsCommand, lambda m: None)
    with pytest.raises(Undeclared, match="declared latest=True"):
        svc.subscribe(svc.keys.state_joints, JointState, lambda m: None, latest=False)
    with pytest.raises(Undeclared, match="does not declare among its outputs"):
        svc.publisher(svc.keys.cmd_base)
