"""Per-target Fisher information of range-only localisation from surface vessels, and its CRLB.

Shapes: ``vessels`` (n, 2) east/north metres; ``targets`` (m, 2) east/north metres; ``depth_m`` (m,)
metres, positive down. Every function works on all n x m vessel-target pairs at once and takes the
same trailing keyword arguments (``full_gaussian``, ``max_range``).

References
----------
docs/math.md, "The per-target FIM". Paper eq. (2), (8), (9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission_planner.formation.noise import NoiseModel, information_weight

__all__ = [
    "SINGULAR_RTOL",
    "PairGeometry",
    "crlb",
    "crlb_rmse",
    "fim",
    "fim_components",
    "outer_sums",
    "pair_geometry",
    "singular",
]


@dataclass(frozen=True)
class PairGeometry:
    """Every vessel-target pair: ``u`` (n, m, 2) target minus vessel, ``r`` (n, m) slant range."""

    u: np.ndarray
    r: np.ndarray


def _as_inputs(
    vessels: np.ndarray, targets: np.ndarray, depth_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    vessels = np.asarray(vessels, dtype=float)
    targets = np.asarray(targets, dtype=float)
    depth = np.broadcast_to(np.asarray(depth_m, dtype=float), (targets.shape[0],))
    if vessels.ndim != 2 or vessels.shape[1] != 2:
        raise ValueError(f"vessels must have shape (n, 2), got {vessels.shape}")
    if targets.ndim != 2 or targets.shape[1] != 2:
        raise ValueError(f"targets must have shape (m, 2), got {targets.shape}")
    if np.any(depth <= 0.0):
        raise ValueError("every target depth must be > 0 m")
    return vessels, targets, depth


def pair_geometry(vessels: np.ndarray, targets: np.ndarray, depth_m: np.ndarray) -> PairGeometry:
    """u_ij = q_j - p_i (horizontal) and r_ij = sqrt(|u_ij|^2 + d_j^2) (paper eq. 2)."""
    vessels, targets, depth = _as_inputs(vessels, targets, depth_m)
    u = targets[None, :, :] - vessels[:, None, :]
    r = np.sqrt(np.einsum("ijk,ijk->ij", u, u) + depth[None, :] ** 2)
    return PairGeometry(u=u, r=r)


def fim_components(
    geometry: PairGeometry,
    noise: NoiseModel,
    *,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, e), each (m,): FIM_j = [[a, b], [b, e]] = sum_i c(r_ij) g_ij g_ij^T (docs/math.md, "The per-target FIM").

    g_ij = u_ij / r_ij is the horizontal gradient of r_ij with respect to the target (paper eq. 9).
    """
    c, _ = information_weight(geometry.r, noise, full_gaussian=full_gaussian, max_range=max_range)
    return outer_sums(geometry, c / (geometry.r * geometry.r))


def outer_sums(
    geometry: PairGeometry, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, e), each (..., m): sum_i scale_ij u_ij u_ij^T, the FIM when scale = c(r) / r^2.

    ``geometry.u`` may carry leading dimensions (..., n, m, 2), e.g. the steps of a horizon plan.
    """
    ux, uy = geometry.u[..., 0], geometry.u[..., 1]
    sx = scale * ux
    a = np.einsum("...ij,...ij->...j", sx, ux)
    b = np.einsum("...ij,...ij->...j", sx, uy)
    e = np.einsum("...ij,...ij->...j", scale * uy, uy)
    return a, b, e


def fim(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    *,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> np.ndarray:
    """FIM_j of every target, shape (m, 2, 2), in 1/m^2 (paper eq. 8 with the std of docs/math.md, "Range noise")."""
    a, b, e = fim_components(
        pair_geometry(vessels, targets, depth_m),
        noise,
        full_gaussian=full_gaussian,
        max_range=max_range,
    )
    return np.stack([np.stack([a, b], axis=-1), np.stack([b, e], axis=-1)], axis=-2)


SINGULAR_RTOL = 1e-12
"""det FIM <= SINGULAR_RTOL * trace^2 counts as singular (collinear geometry, rounding)."""


def singular(a: np.ndarray, b: np.ndarray, e: np.ndarray) -> np.ndarray:
    """True where [[a, b], [b, e]] carries no 2-D information (determinant ~ 0 against its trace)."""
    trace = a + e
    return (a * e - b * b) <= SINGULAR_RTOL * trace * trace


def crlb(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    *,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> np.ndarray:
    """CRLB_j = FIM_j^-1, shape (m, 2, 2), m^2; all-infinite where FIM_j is singular."""
    a, b, e = fim_components(
        pair_geometry(vessels, targets, depth_m),
        noise,
        full_gaussian=full_gaussian,
        max_range=max_range,
    )
    bad = singular(a, b, e)
    det = np.where(bad, 1.0, a * e - b * b)
    inverse = np.stack([np.stack([e, -b], axis=-1), np.stack([-b, a], axis=-1)], axis=-2)
    inverse = inverse / det[:, None, None]
    inverse[bad] = np.inf
    return inverse


def crlb_rmse(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    *,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> np.ndarray:
    """sqrt(trace CRLB_j) of every target, shape (m,), metres; inf where FIM_j is singular."""
    bound = crlb(vessels, targets, depth_m, noise, full_gaussian=full_gaussian, max_range=max_range)
    return np.sqrt(bound[:, 0, 0] + bound[:, 1, 1])
