"""The information one range carries, under the shared noise model of protocol.noise.

Every function is elementwise over an array of slant ranges ``range_m`` (metres, > 0) and takes the
same trailing keyword arguments.

References
----------
docs/math.md, "Range noise", "The per-target FIM", "The full-Gaussian term" and "Modem range".
Paper eq. (3) and (9).
"""

from __future__ import annotations

import numpy as np

from protocol.noise import NoiseModel, range_std

__all__ = [
    "TAPER_FRACTION",
    "NoiseModel",
    "information_weight",
    "range_std",
    "range_taper",
]

TAPER_FRACTION = 0.05
"""Information fades to zero over the last 5 % of ``max_range``, so that F stays differentiable."""


def _std_derivatives(
    r: np.ndarray, noise: NoiseModel, *, second: bool
) -> tuple[np.ndarray, np.ndarray | float, np.ndarray | float | None]:
    """s, ds/dr and (when ``second``) d2s/dr2 of s(r) = sigma (1 + eta r^gamma); for the paper's
    gamma = 1 the derivatives are the constants sigma eta and 0 (no power of r to take)."""
    k = noise.sigma * noise.eta * noise.gamma
    if noise.gamma == 1.0:
        return noise.sigma + k * r, k, 0.0 if second else None
    power = r**noise.gamma
    s = noise.sigma * (1.0 + noise.eta * power)
    ds = k * power / r
    return s, ds, k * (noise.gamma - 1.0) * power / (r * r) if second else None


def range_taper(range_m: np.ndarray, max_range: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(tau, dtau/dr): 1 within range, 0 beyond ``max_range``, a C1 smoothstep between.

    tau = 3u^2 - 2u^3 with u = clip((R - r) / (TAPER_FRACTION R), 0, 1) (docs/math.md, "Modem range").
    """
    r = np.asarray(range_m, dtype=float)
    if max_range is None:
        return np.ones_like(r), np.zeros_like(r)
    width = TAPER_FRACTION * max_range
    u = np.clip((max_range - r) / width, 0.0, 1.0)
    tau = u * u * (3.0 - 2.0 * u)
    dtau = -6.0 * u * (1.0 - u) / width
    return tau, dtau


def information_weight(
    range_m: np.ndarray,
    noise: NoiseModel,
    *,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(c, dc/dr): the Fisher information per unit squared gradient that one range carries.

    Paper form (default), paper eq. (8)-(9): c = 1 / s^2.
    Full Gaussian (docs/math.md, "The full-Gaussian term"): c = 1 / s^2 + 2 (ds/dr)^2 / s^2, the second term being the information
    in the range-dependence of the variance itself.
    Both are multiplied by the modem taper of :func:`range_taper` when ``max_range`` is given.
    """
    r = np.asarray(range_m, dtype=float)
    s, ds, d2s = _std_derivatives(r, noise, second=full_gaussian)
    inv_s = 1.0 / s
    inv_s2 = inv_s * inv_s
    if full_gaussian:
        assert d2s is not None
        numerator = 1.0 + 2.0 * ds * ds
        c = numerator * inv_s2
        # d/dr [(1 + 2 s'^2) / s^2] = 4 s' s'' / s^2 - 2 (1 + 2 s'^2) s' / s^3
        dc = (4.0 * ds * d2s - 2.0 * numerator * ds * inv_s) * inv_s2
    else:
        c = inv_s2
        dc = (-2.0 * ds) * inv_s2 * inv_s  # d/dr s^-2 = -2 s' / s^3
    if max_range is not None:
        tau, dtau = range_taper(r, max_range)
        c, dc = c * tau, dc * tau + c * dtau
    return c, dc
