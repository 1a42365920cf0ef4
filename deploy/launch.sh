#!/usr/bin/env bash
# The deploy script: launch a graph (default: deploy/local.toml) and supervise it until Ctrl-C.
#   deploy/launch.sh [GRAPH.toml] [--set key=value ...]
# The main job: the reaching task of the paper (scenarios/reaching.toml: its modelled operator and thresholds)
# performed over and over by the modelled operator, in real time at the graph's control rate (the default:
# CONTROL_RATE_HZ in schemas/config.py, the rate the reference machine holds; the launcher warns if this one does not).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
graph="$here/local.toml"
if [ $# -gt 0 ] && [[ "$1" != -* ]]; then graph="$1"; shift; fi
# The project environment deploy/setup.sh made (.venv, or LOCOMAN_VENV), else a locoman on PATH.
venv="${LOCOMAN_VENV:-$here/../.venv}"
locoman="locoman"
python="python3"
if [ -x "$venv/bin/locoman" ]; then locoman="$venv/bin/locoman"; python="$venv/bin/python"; fi
# The control rate: the one default (schemas/config.py CONTROL_RATE_HZ), not the scenario's own (250 Hz).
rate="$("$python" -c 'from locoman.schemas.config import CONTROL_RATE_HZ; print(CONTROL_RATE_HZ)')"
exec "$locoman" launch "$graph" --scenario "$here/../scenarios/reaching.toml" --set "rate_hz=$rate" \
    --set ingest.loop=true "$@"
