"""The physical ranges every number of the project's files and messages is held to.

What is meaningful for a fleet of surface vessels ranging to AUVs, with room to spare: a value
outside is an error naming the key (or a refused message), so that nothing downstream meets
1e308. README.md, "Scenario format", gives each key's range beside it.
"""

from __future__ import annotations

__all__ = [
    "MAX_DEPTH_M",
    "MAX_HORIZON_STEPS",
    "MAX_OFFSET_M",
    "MAX_PING_ROUNDS",
    "MAX_RADIUS_M",
    "MAX_SEED",
    "MAX_STARTS",
    "MAX_TARGETS",
    "MAX_TARGET_SPEED_M_S",
    "MAX_VESSEL_SPEED_M_S",
    "MAX_WEIGHT",
]

MAX_OFFSET_M = 100_000.0
"""Farthest east/north offset from the datum, m (the ENU plane is a local approximation, and no
acoustic modem reaches farther)."""
MAX_DEPTH_M = 11_000.0
"""The deepest ocean, m."""
MAX_TARGET_SPEED_M_S = 20.0
"""Faster than any AUV (they cruise at 1-2 m/s), m/s."""
MAX_VESSEL_SPEED_M_S = 30.0
"""Faster than any survey vessel, m/s."""
MAX_RADIUS_M = 1000.0
"""Largest acceptance or loiter radius, m."""
MAX_HORIZON_STEPS = 120
"""Most steps of a receding-horizon plan (its solve grows with vessels x targets x steps)."""
MAX_PING_ROUNDS = 1_000_000
"""Most ping rounds of one Monte Carlo or policy study (11.6 days at 1 s; a survey runs hours):
its per-round sums grow with the rounds, and a mistyped duration should not run for days or ask
for terabytes."""
MAX_SEED = 2**32 - 1
MAX_STARTS = 256
"""Most local solves of the global method (each a few ms to tens of ms)."""
MAX_WEIGHT = 1000.0
"""Largest target weight w_j in F (weights are relative)."""
MAX_TARGETS = 1000
