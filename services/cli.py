"""The `locoman` command line. `locoman --help` lists the commands."""

from __future__ import annotations

import argparse
import importlib
import sys

import msgspec


def _graph_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--graph", default=None, help="graph file (TOML/JSON); default deploy/local.toml")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a graph field, e.g. --set clock=lockstep --set vtr.normalised=true")


def _load(args):
    from locoman.launch import parse_sets
    from locoman.schemas.config import load_graph
    return load_graph(args.graph, parse_sets(args.set))


def cmd_service(args) -> int:
    from locoman.registry import service_class
    from locoman.shell.service import setup_logging
    g = _load(args)
    setup_logging(args.name)
    return service_class(args.name)(args.name, g).run()


def scenario_overrides(path: str, sets: dict) -> dict:
    """`launch --scenario FILE`: the scenario's [graph] settings, its task for the modelled operator, then
    `sets` (the --set overrides) on top."""
    from locoman.ingest.scenario import load_scenario
    from locoman.schemas.config import merge
    sc = load_scenario(path)
    return merge(merge(sc.graph, {"ingest": {"source": "script", "script": str(path)}}), sets)


def cmd_launch(args) -> int:
    from locoman.launch import Launcher, parse_sets
    ov = parse_sets(args.set)
    if args.scenario:
        try:
            ov = scenario_overrides(args.scenario, ov)
        except (OSError, ValueError) as e:
            print(f"locoman launch: {e}", file=sys.stderr)
            return 2
    if args.duration is not None:
        ov.setdefault("sim", {})["duration_s"] = args.duration
    return Launcher(args.graph_file or args.graph, ov, host=args.host).run(watch=not args.quiet)


def cmd_estop(args) -> int:
    from locoman.tools import send_estop
    return send_estop(_load(args), engaged=not args.clear, reason=args.reason, operator=args.operator)


def cmd_params(args) -> int:
    from locoman.tools import params
    return params(_load(args), args.service, args.change)


def cmd_echo(args) -> int:
    from locoman.tools import echo
    return echo(_load(args), args.stream, args.count)


DELEGATES = {
    "bench": ("locoman.bench", "benchmarks: math | graph | record"),
    "record": ("locoman.recorder.cli", "record a running graph to MCAP"),
    "recover": ("locoman.recorder.recover", "rewrite a truncated MCAP into a complete, indexed one"),
    "replay": ("locoman.sessions.replay", "republish a recorded MCAP session"),
    "resim": ("locoman.sessions.resim", "re-simulate a recorded session in lockstep and compare"),
    "report": ("locoman.sessions.report", "figures (paper Fig. 6, 7/9/11) and a summary of a session"),
    "eval": ("locoman.eval.runner", "run scenarios in shared and baseline mode and compare"),
    "export": ("locoman.foxglove_view.export", "a recorded session for Foxglove's 3D panel (--foxglove OUT.mcap)"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in DELEGATES:  # these parse their own arguments (and --help)
        return int(importlib.import_module(DELEGATES[argv[0]][0]).run(argv[1:]) or 0)
    ap = argparse.ArgumentParser(prog="locoman", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("launch", help="start a graph (default: deploy/local.toml) and supervise it")
    p.add_argument("graph_file", nargs="?", default=None)
    _graph_args(p)
    p.add_argument("--host", default="local", help="start only the services placed on this host label")
    p.add_argument("--duration", type=float, default=None, help="stop after this much sim time [s]")
    p.add_argument("--quiet", action="store_true", help="no status line every 2 s")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="run a scenario (scenarios/*.toml) live: its [graph] settings, then --set, apply on top "
                        "of the graph, and the modelled operator performs its task")
    p.set_defaults(fn=cmd_launch)

    p = sub.add_parser("service", help="run one service of a graph (the launcher uses this)")
    p.add_argument("name")
    _graph_args(p)
    p.set_defaults(fn=cmd_service)

    p = sub.add_parser("estop", help="engage (or --clear) the e-stop of a running graph")
    _graph_args(p)
    p.add_argument("--clear", action="store_true")
    p.add_argument("--reason", default="cli")
    p.add_argument("--operator", action="store_true",
                   help="as the operator, on estop/operator (what an operator host may send; its clear counts only "
                   "where the graph has operator_clears_estop)")
    p.set_defaults(fn=cmd_estop)

    p = sub.add_parser("params", help="read (or change, with a JSON object) a service's params")
    _graph_args(p)
    p.add_argument("service")
    p.add_argument("change", nargs="?", default=None, help='e.g. \'{"thresholds": {"left": {"d": [...]}}}\'')
    p.set_defaults(fn=cmd_params)

    p = sub.add_parser("echo", help="print messages of a stream, e.g. vtr or diag/*")
    _graph_args(p)
    p.add_argument("stream")
    p.add_argument("-n", "--count", type=int, default=0, help="stop after N messages (0: until Ctrl-C)")
    p.set_defaults(fn=cmd_echo)

    for name, (_, hlp) in DELEGATES.items():
        sub.add_parser(name, help=hlp + " (see: locoman " + name + " --help)")

    args = ap.parse_args(argv)
    from locoman.launch import SetError
    try:
        return int(args.fn(args) or 0)
    except (msgspec.ValidationError, msgspec.DecodeError, SetError) as e:  # a graph file or --set that does not fit
        print(f"locoman: invalid graph configuration: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
