#!/usr/bin/env bash
# Set up locoman on a fresh machine with Python >= 3.11: the Python package (and, with --dev, the test tools
# and Debian's chromium for the browser-panel tests). Idempotent.
#   deploy/setup.sh         # to run graphs
#   deploy/setup.sh --dev   # to run the tests too
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-python3}"
extra=""
if [ "${1:-}" = "--dev" ]; then
  extra="[dev]"
  if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = "0" ]; then
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium
    else
      sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium
    fi
  fi
fi
"$py" -m pip install -q --disable-pip-version-check -e "$here$extra"
echo "locoman installed: $(command -v locoman)"
