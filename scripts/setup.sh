#!/usr/bin/env bash
# Set up fourphase on a Debian machine: system packages, a venv in .venv, the package.
#   scripts/setup.sh          what `fourphase run` needs
#   scripts/setup.sh --test   plus the test tools and the AVR toolchain + simavr
# Idempotent: it installs only what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

pkgs=(python3 python3-venv python3-pip)
if [ "$want_test" = 1 ]; then
  pkgs+=(make gcc libc6-dev gcc-avr avr-libc simavr libsimavr-dev libelf-dev pkg-config)
  # unshare and ip: the CAN test that needs a network namespace without a multicast route
  pkgs+=(util-linux iproute2)
fi
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  sudo=""
  [ "$(id -u)" -ne 0 ] && sudo="sudo"
  $sudo apt-get update -q
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  python3 -m venv .venv
fi
extra=""
[ "$want_test" = 1 ] && extra="[test]"
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".${extra}"
echo "setup: ready ($(.venv/bin/python --version))"
