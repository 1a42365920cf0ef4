"""The graph as data: every service of a robot's graph, declared once, as a dora-rs dataflow file declares its
nodes. Everything else about the wiring derives from `NODES`: the launcher's registry, start and stop order
(`locoman.registry`), the config section each service owns (`config.SECTIONS`), the sim's lockstep
participants, who publishes what (`publisher`), the benchmark's edges (`tick_edges`), and what a service may
subscribe to and publish (`Service.subscribe` / `Service.publisher` refuse a stream its node does not declare).

A node:
- `name`: the service name (`diag/<name>`, `params/<name>`, `@alive/<name>`, `[launch.<name>]`). A name with
  `{arm}` is one service per arm (`x_{arm}` -> `x_left`, `x_right`; none today): `{arm}` in its streams is its arm.
  In any other node, a stream with `{arm}` stands for one stream per arm.
- `impl`: `module:Class` of the service.
- `section`: the part of the graph file it owns and changes live through `params/<name>` (None: none).
- `inputs`: the streams it subscribes to, each `latest` (the newest sample only: a ring of one, the superseded
  ones counted as skipped) or all (every sample, in order); `tick` marks the inputs it acts on once per
  control tick (in lockstep it waits for each tick's), `operator_rate` those it acts on once per operator tick
  only (in real time it takes them from their operator-rate copy, `@op/<stream>`: the messages of operator ticks
  only, which their publisher puts there too), `watch` those it reads only for their freshness (in real time
  from their watch copy, `@watch/<stream>`, at most `WATCH_HZ`; in lockstep not at all).
- `outputs`: the streams it publishes.
- `lockstep`: its part in a lockstep run: `clock` (steps tick k -> k+1 once the participants' commands for k
  are in), `participant` (the clock waits for its command of each tick), `operator` (the controllers wait
  for its input of each operator tick while it is alive), `relay` (answers every tick, waits for nothing
  but its input); "" none.
- `realtime`: on the control path (the clock, the controllers and the operator's input): in a real-time graph
  every thread of it runs SCHED_FIFO at `GraphConfig.rt_priority`, above everything else on the machine (the
  recorder, the displays, the router), so those take only what the loop leaves (`shell/sched.py`).
- `enabled`: started unless the graph file's `[launch.<name>]` says `enabled = false` (and the reverse).
- `stop`: `first` (the operator side: no new input while the rest stops; in start order), `last` (the clock,
  the recorder and the router, so the recording is complete; in reverse start order), or "" (in reverse
  start order, between the two).
The start order is the order of `NODES`.

Every service also reads `estop` and `estop/operator`, publishes `diag/<name>`, `params/<name>/applied` and its
liveliness token `@alive/<name>`, and answers `params/<name>` queries (`COMMON_INPUTS`, `COMMON_OUTPUTS`).
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, replace
from typing import Literal

from .keys import (
    ALIVE,
    ARMS,
    CMD_ARM,
    CMD_BASE,
    DIAG,
    ESTOP,
    ESTOP_OPERATOR,
    MODE,
    OBJECT_VELOCITY,
    OPERATOR_FORCE,
    OPERATOR_RAW,
    OPERATOR_VELOCITY,
    PARAMS,
    PARAMS_APPLIED,
    STATE_JOINTS,
    STATE_SCENE,
    VIEWED_STREAMS,
    VTR,
    pattern,
)

Lockstep = Literal["clock", "participant", "operator", "relay", ""]


@dataclass(frozen=True)
class Input:
    stream: str  # a stream name of schemas/keys.py (its `{arm}` / `{service}` fields as above)
    latest: bool = False  # True: the newest sample only; False: every sample, in order
    tick: bool = False  # acted on once per control tick (lockstep waits for each tick's)
    # acted on once per operator tick (ingest.rate_hz): in a real-time graph with operator copies
    # (`GraphConfig.operator_copies`) taken from the stream's operator-rate copy `@op/<stream>` (schemas/keys.py),
    # which its publisher puts the messages of operator ticks on, so the others never reach this service
    operator_rate: bool = False
    # read only for its freshness (is its publisher still working?): in real time (`GraphConfig.watch_copies`)
    # taken from the stream's watch copy `@watch/<stream>`, which its publisher puts the newest message on at most
    # `WATCH_HZ`; in lockstep not taken (the clock waits for every participant's command of each tick: a
    # publisher that stops stops the graph)
    watch: bool = False


WATCH_HZ = 50.0  # [Hz] a `watch` input's rate in real time: its freshness to 20 ms (input timeouts are 100 ms)


@dataclass(frozen=True)
class Node:
    name: str
    impl: str
    section: str | None = None
    inputs: tuple[Input, ...] = ()
    outputs: tuple[str, ...] = ()
    lockstep: Lockstep = ""
    realtime: bool = False
    enabled: bool = True
    stop: Literal["first", "", "last"] = ""
    arm: str | None = None  # set on the per-arm services `expand` makes

    def input(self, stream: str) -> Input | None:
        """The declared input that `stream` (a concrete stream, or a pattern with `*`) is, else None."""
        return next((i for i in (*self.inputs, *COMMON_INPUTS) if pattern(i.stream) == stream), None)

    def publishes(self, stream: str) -> bool:
        """Whether `stream` (concrete) is one of this node's outputs."""
        return any(fnmatch.fnmatchcase(stream, pattern(o)) for o in (*self.outputs, *COMMON_OUTPUTS))


COMMON_INPUTS = (Input(ESTOP), Input(ESTOP_OPERATOR))
COMMON_OUTPUTS = (DIAG, PARAMS_APPLIED, ALIVE)

# Service names other services address (launcher, shells).
ROUTER, RECORDER, SIM, VTR_SERVICE, BASE, INGEST, PANEL = "router", "recorder", "sim", "vtr", "base", "ingest", "panel"
FOXGLOVE = "foxglove"
ARM = "arm"  # the arm admittance controller of both arms

# The graph. Start order is this order.
DECLARED: tuple[Node, ...] = (
    Node(ROUTER, "locoman.router:RouterService", stop="last"),
    Node(RECORDER, "locoman.recorder.service:RecorderService", section="recorder", enabled=False, stop="last",
         inputs=(Input("**"),)),  # everything under locoman/<robot>/ (and the liveliness tokens)
    Node(SIM, "locoman.sim.service:SimService", section="sim", lockstep="clock", realtime=True, stop="last",
         inputs=(Input(CMD_ARM, tick=True), Input(CMD_BASE, tick=True)),
         outputs=(STATE_JOINTS, STATE_SCENE)),
    Node(VTR_SERVICE, "locoman.vtr.service:VtrService", section="vtr", lockstep="relay", realtime=True,
         # the operator's input only with vtr.blocked_arm (the direction it commands: in lockstep waited for)
         inputs=(Input(STATE_JOINTS, latest=True, tick=True), Input(OPERATOR_FORCE), Input(OPERATOR_VELOCITY),
                 Input(OBJECT_VELOCITY)),
         outputs=(VTR,)),
    Node(ARM, "locoman.arm.service:ArmService", section="arm", lockstep="participant", realtime=True,  # both arms
         inputs=(Input(VTR, latest=True, tick=True), Input(OPERATOR_FORCE, tick=True), Input(OPERATOR_VELOCITY),
                 Input(OBJECT_VELOCITY)),
         outputs=(CMD_ARM,)),
    Node(BASE, "locoman.base.service:BaseService", section="base", lockstep="participant", realtime=True,
         inputs=(Input(VTR, latest=True, tick=True), Input(OPERATOR_FORCE, tick=True), Input(OPERATOR_VELOCITY),
                 Input(OBJECT_VELOCITY), Input(CMD_ARM, watch=True)),  # (the arm controller at work?)
         outputs=(CMD_BASE,)),
    Node(INGEST, "locoman.ingest.service:IngestService", section="ingest", lockstep="operator", realtime=True,
         stop="first",
         inputs=(Input(STATE_JOINTS, latest=True, tick=True, operator_rate=True), Input(STATE_SCENE),
                 Input(OPERATOR_RAW)),
         outputs=(OPERATOR_FORCE, OPERATOR_VELOCITY, OBJECT_VELOCITY, MODE,
                  PARAMS.format(service=VTR_SERVICE))),  # a scenario phase's thresholds (a params put)
    # The panel reads its latest-value inputs from their view mirrors (`@view/<stream>`, schemas/keys.py).
    Node(PANEL, "locoman.panel.service:PanelService", section="panel", enabled=False, stop="first",
         inputs=(*(Input(s, latest=True) for s in VIEWED_STREAMS), Input(DIAG), Input(PARAMS_APPLIED)),
         outputs=(ESTOP_OPERATOR, OPERATOR_RAW, *(PARAMS.format(service=s) for s in (VTR_SERVICE, BASE, INGEST)))),
    # Foxglove's live view (a WebSocket server): like the panel, only the view mirrors, and nothing back.
    Node(FOXGLOVE, "locoman.foxglove_view.service:FoxgloveService", section="foxglove", enabled=False, stop="first",
         inputs=tuple(Input(s, latest=True) for s in VIEWED_STREAMS)),
)


def _per_arm(stream: str, arm: str) -> str:
    return stream.replace("{arm}", arm)


def expand(nodes: tuple[Node, ...] = DECLARED, arms: tuple[str, ...] = ARMS) -> tuple[Node, ...]:
    """The services: a per-arm node (`{arm}` in its name) becomes one node per arm of `arms`, with `{arm}` in its
    name and streams filled in; in the other nodes, a per-arm stream becomes one stream per arm."""
    out = []
    for n in nodes:
        if "{arm}" in n.name:
            out += [replace(n, name=_per_arm(n.name, a), arm=a,
                            inputs=tuple(replace(i, stream=_per_arm(i.stream, a)) for i in n.inputs),
                            outputs=tuple(_per_arm(o, a) for o in n.outputs)) for a in arms]
        else:
            out.append(replace(n, inputs=tuple(replace(i, stream=_per_arm(i.stream, a)) for i in n.inputs
                                               for a in (arms if "{arm}" in i.stream else ("",))),
                               outputs=tuple(_per_arm(o, a) for o in n.outputs
                                             for a in (arms if "{arm}" in o else ("",)))))
    return tuple(out)


NODES: tuple[Node, ...] = expand()
BY_NAME: dict[str, Node] = {n.name: n for n in NODES}
LOCKSTEP_PARTICIPANTS: tuple[str, ...] = tuple(n.name for n in NODES if n.lockstep == "participant")
OPERATOR: str = next(n.name for n in NODES if n.lockstep == "operator")  # whose input the controllers wait for
# the streams with an operator-rate copy (`@op/<stream>`): some service's `operator_rate` input
OPERATOR_RATE_STREAMS: frozenset[str] = frozenset(i.stream for n in NODES for i in n.inputs if i.operator_rate)
# the streams with a watch copy (`@watch/<stream>`): some service's `watch` input
WATCH_STREAMS: frozenset[str] = frozenset(i.stream for n in NODES for i in n.inputs if i.watch)


def node(name: str) -> Node | None:
    """The declared service `name`, or None (a tool's own service, e.g. `record-<pid>`)."""
    return BY_NAME.get(name)


def publisher(stream: str, nodes: tuple[Node, ...] = NODES) -> str:
    """The one service that publishes `stream` (concrete, e.g. `operator/left/force`); ValueError if none or several."""
    who = [n.name for n in nodes if any(fnmatch.fnmatchcase(stream, pattern(o)) for o in n.outputs)]
    if len(who) != 1:
        raise ValueError(f"stream {stream!r} has {len(who)} publishers in the graph ({who}), not one")
    return who[0]


@dataclass(frozen=True)
class Edge:
    src: str  # publishing service
    dst: str  # subscribing service
    stream: str

    @property
    def label(self) -> str:
        return f"{self.src} -> {self.dst} ({self.stream})"


def tick_edges(arms: tuple[str, ...] = ARMS) -> list[Edge]:
    """The control loop's edges, the `tick` inputs of the services of `arms`, in the order a tick flows: from the
    clock's state out to the commands back (by hops from the clock, then start order, then input order)."""
    nodes = expand(arms=arms)
    edges = [(n, Edge(publisher(i.stream, nodes), n.name, i.stream)) for n in nodes for i in n.inputs if i.tick]
    clock = next(n.name for n in nodes if n.lockstep == "clock")
    hops, frontier, k = {clock: 0}, {clock}, 0
    while frontier:
        k += 1
        frontier = {e.dst for _, e in edges if e.src in frontier and e.dst not in hops}
        hops |= dict.fromkeys(frontier, k)
    order = {n.name: i for i, n in enumerate(nodes)}
    ranked = sorted(enumerate(edges), key=lambda x: (hops[x[1][1].src], order[x[1][1].dst], x[0]))
    return [e for _, (_, e) in ranked]
