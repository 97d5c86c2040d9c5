"""Shared test set-up: MAVLink 2 before any pymavlink import (DESIGN.md, known pitfalls), and
hypothesis derandomised so that every run tries the same cases."""

import os

from hypothesis import settings

os.environ.setdefault("MAVLINK20", "1")

settings.register_profile("auvloc", derandomize=True, deadline=None, database=None)
settings.load_profile("auvloc")
