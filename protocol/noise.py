"""The acoustic range-noise model every tool shares: s(r) = sigma * (1 + eta * r^gamma).

The scenario's [noise] table, the planner's Fisher information, the simulator's ranging and its
EKF's measurement noise all use this one standard deviation (docs/math.md, "Range noise": the paper writes it as a
variance factor, but its FIM divides by the std, so the std form is used everywhere).

References
----------
docs/math.md, "Range noise". Paper eq. (3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NoiseModel", "range_std"]


@dataclass(frozen=True)
class NoiseModel:
    """s(r) = sigma * (1 + eta * r^gamma): the standard deviation of a range, metres (docs/math.md, "Range noise")."""

    sigma: float = 0.1
    eta: float = 0.05
    gamma: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.sigma) and self.sigma > 0.0):
            raise ValueError(f"sigma must be finite and > 0, got {self.sigma!r}")
        if not (np.isfinite(self.eta) and self.eta >= 0.0):
            raise ValueError(f"eta must be finite and >= 0, got {self.eta!r}")
        if not (np.isfinite(self.gamma) and self.gamma >= 0.0):
            raise ValueError(f"gamma must be finite and >= 0, got {self.gamma!r}")


def range_std(range_m: np.ndarray | float, noise: NoiseModel) -> np.ndarray:
    """s(r) = sigma (1 + eta r^gamma), metres, elementwise over ``range_m`` (docs/math.md, "Range noise"; paper eq. 3)."""
    r = np.asarray(range_m, dtype=float)
    return noise.sigma * (1.0 + noise.eta * r**noise.gamma)
