"""`locoman record FILE [--graph G] [--set KEY=VALUE ...] [--duration S] [--force]`: record a running graph
(everything under `locoman/<robot>/**`) into FILE until Ctrl-C, SIGTERM or `--duration` seconds.

It runs the recorder service standalone as `record-<pid>` (so it can run beside the graph's own recorder)
with the graph's `[recorder]` section (flush_s, split_mb, split_s, exclude: change them with --set).
Prints the per-channel counts and every sequence gap at the end; exit code 0, or 1 if messages were lost.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
from pathlib import Path


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman record", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file", help="output MCAP file (split files get _001, _002, ... before the suffix)")
    ap.add_argument("--graph", default=None, help="graph file (TOML/JSON); default deploy/local.toml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a graph field, e.g. --set recorder.flush_s=0.2 --set zenoh.connect='[...]'")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds [s]")
    ap.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    args = ap.parse_args(argv)

    from locoman.launch import parse_sets
    from locoman.schemas.config import load_graph
    from locoman.shell.service import setup_logging

    from .service import RecorderService

    out = Path(args.file)
    if out.exists() and not args.force:
        print(f"locoman record: {out} exists; pass --force to overwrite it", file=sys.stderr)
        return 2
    try:
        g = load_graph(args.graph, parse_sets(args.set))
    except (ValueError, OSError) as e:
        print(f"locoman record: {e}", file=sys.stderr)
        return 2
    name = f"record-{os.getpid()}"
    setup_logging(name)
    svc = RecorderService(name, g, out, overwrite=True)
    if args.duration is not None:
        threading.Timer(args.duration, svc.stop).start() if args.duration > 0 else svc.stop()
    svc.run()
    print(svc.summary, flush=True)
    return 1 if svc.writer is not None and svc.writer.gaps else 0
