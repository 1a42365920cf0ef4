#!/usr/bin/env bash
# The deploy script: launch a graph (default: deploy/local.toml) and supervise it until Ctrl-C.
#   deploy/launch.sh [GRAPH.toml] [--set key=value ...]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
graph="${1:-$here/local.toml}"
[ $# -gt 0 ] && shift
exec locoman launch "$graph" "$@"
