#!/usr/bin/env bash
# Set up locoman on a fresh machine with Python >= 3.11: a project virtual environment in .venv (PEP 668:
# a stock Debian/Ubuntu Python refuses `pip install` outside one) holding the package, and, with --dev, the
# test tools, Debian's chromium for the browser-panel tests and, as root, iproute2 and nftables for the
# network-namespace tests. Idempotent.
#   bash deploy/setup.sh         # to run graphs:    deploy/launch.sh, or .venv/bin/locoman ...
#   bash deploy/setup.sh --dev   # to run the tests: .venv/bin/python -m pytest -q
# PYTHON=/path/to/python3 picks the interpreter the environment is made from (default: python3 on PATH);
# LOCOMAN_VENV=DIR puts the environment elsewhere.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-python3}"
venv="${LOCOMAN_VENV:-$here/.venv}"
dev=0
[ "${1:-}" = "--dev" ] && dev=1

as_root() { if [ "$(id -u)" = "0" ]; then "$@"; else sudo "$@"; fi; }
apt_install() { as_root apt-get update -qq && as_root env DEBIAN_FRONTEND=noninteractive \
  apt-get install -y -qq --no-install-recommends "$@"; }

"$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
  echo "setup: locoman needs Python >= 3.11; $py is $("$py" --version 2>&1)" >&2; exit 2; }

# Debian/Ubuntu ship venv's ensurepip in a package of its own (python3.X-venv).
if [ ! -x "$venv/bin/python" ]; then
  if ! "$py" -c 'import ensurepip, venv' >/dev/null 2>&1; then
    command -v apt-get >/dev/null 2>&1 || { echo "setup: $py has no venv/ensurepip module" >&2; exit 2; }
    ver="$("$py" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    apt_install "python$ver-venv" || apt_install python3-venv
  fi
  rm -rf "$venv"
  "$py" -m venv "$venv"
fi
vpy="$venv/bin/python"
"$vpy" -m pip install -q --disable-pip-version-check --upgrade pip

extra=""
if [ "$dev" = 1 ]; then
  extra="[dev]"
  command -v chromium >/dev/null 2>&1 || apt_install chromium
  # the two-host test runs each half in a network namespace (ip netns) and makes the link lossy (nft)
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    command -v ip >/dev/null 2>&1 || apt_install iproute2
    command -v nft >/dev/null 2>&1 || apt_install nftables
  fi
fi
"$vpy" -m pip install -q --disable-pip-version-check -e "$here$extra"
echo "locoman installed in $venv: $venv/bin/locoman (python: $vpy)"
