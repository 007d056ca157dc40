#!/usr/bin/env bash
# Installs everything pushrs needs on a fresh Debian machine: the system library for offscreen
# rendering, then the package itself (Rust core built by maturin) with its test tools.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p | grep -q 'libOSMesa\.so'; then
  echo "setup: installing libosmesa6 (MuJoCo's CPU offscreen renderer)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq libosmesa6 >/dev/null
fi
if ! command -v cargo >/dev/null; then
  echo "setup: cargo not found; pushrs needs a Rust toolchain (rustup) to build its core" >&2
  exit 1
fi
echo "setup: building and installing pushrs (release build of the Rust core)"
python3 -m pip install --quiet --disable-pip-version-check ".[test]"
