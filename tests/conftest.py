"""Test set-up shared by every test module."""

import os

# Offscreen rendering without a display: MuJoCo reads MUJOCO_GL when it is first imported, and
# the CLI and example subprocesses inherit it.
os.environ.setdefault("MUJOCO_GL", "osmesa")
