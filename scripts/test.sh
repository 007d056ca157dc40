#!/usr/bin/env bash
# Every check of the project: Rust formatting, lints and tests, the wheel build and install,
# Python lints and tests. The README's test command and .ci/run both call this script.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-osmesa}"
export PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-osmesa}"

bash scripts/setup.sh
echo "== cargo fmt";    cargo fmt --all --check
echo "== cargo clippy"; cargo clippy --workspace --all-targets --quiet -- -D warnings
echo "== cargo test";   cargo test --workspace --quiet
echo "== ruff";         python3 -m ruff check python tests examples benches
echo "== pytest";       python3 -m pytest -q
