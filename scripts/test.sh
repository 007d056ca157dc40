#!/usr/bin/env bash
# Every check of the project: Rust formatting, lints and tests, the wheel build and install,
# Python lints and tests. The README's test command and .ci/run both call this script.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-osmesa}"
export PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-osmesa}"

bash scripts/setup.sh
# The optional extras have tests too (Ray backend, HDF5 logs): install their packages, as
# pyproject.toml lists them, without reinstalling pushrs.
echo "== extras: ray, hdf5"
python3 -c 'try: import tomllib
except ImportError: import tomli as tomllib  # Python 3.10: the test extra installs tomli
d = tomllib.load(open("pyproject.toml", "rb"))["project"]
print("\n".join(d["optional-dependencies"]["ray"] + d["optional-dependencies"]["hdf5"]))' \
  | xargs python3 -m pip install --quiet --disable-pip-version-check
echo "== cargo fmt";    cargo fmt --all --check
echo "== cargo clippy"; cargo clippy --workspace --all-targets --quiet -- -D warnings
echo "== cargo test";   cargo test --workspace --quiet
echo "== ruff";         python3 -m ruff check python tests examples benches
echo "== pytest";       python3 -m pytest -q
