#!/usr/bin/env bash
# The deploy script: launch a graph (default: deploy/local.toml) and supervise it until Ctrl-C.
#   deploy/launch.sh [GRAPH.toml] [--set key=value ...]
# The main job: the reaching task of the paper (scenarios/reaching.toml: its modelled operator and thresholds)
# performed over and over by the modelled operator, at the graph's control rate of 1 kHz in real time.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
graph="$here/local.toml"
if [ $# -gt 0 ] && [[ "$1" != -* ]]; then graph="$1"; shift; fi
# The project environment deploy/setup.sh made (.venv, or LOCOMAN_VENV), else a locoman on PATH.
venv="${LOCOMAN_VENV:-$here/../.venv}"
locoman="locoman"
if [ -x "$venv/bin/locoman" ]; then locoman="$venv/bin/locoman"; fi
exec "$locoman" launch "$graph" --scenario "$here/../scenarios/reaching.toml" --set rate_hz=1000 --set ingest.loop=true "$@"
