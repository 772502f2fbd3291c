"""Shared test setup: rendering backend and Ray defaults for this machine."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
