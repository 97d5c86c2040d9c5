"""Shared test set-up: MAVLink 2 before any pymavlink import (DESIGN.md, known pitfalls)."""

import os

os.environ.setdefault("MAVLINK20", "1")
