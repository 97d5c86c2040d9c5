"""The evaluation function F of a formation and its analytic gradient with respect to every vessel.

Criteria (all maximised), with w_j the target weights:
- ``"D"`` (default, paper eq. 10): F = sum_j w_j ln det FIM_j.
- ``"A"``: F = -sum_j w_j trace CRLB_j, in m^2.
- ``"E"``: F = sum_j w_j lambda_min(FIM_j).

A singular FIM_j (fewer than two informative vessels, or all of them collinear with the target)
makes F = -inf for the D and A criteria; such a target adds nothing to the gradient, which stays
finite (never NaN), so that the other targets still guide an optimiser.

The gradient uses dF = sum_j tr(W_j dFIM_j) with W_j = dF/dFIM_j held fixed, and the derivative of
one pair's term h = c(r) u^T W u / r^2 with respect to the vessel position p (u = q - p):
    dh/dp = -[(c'(r)/r^3 - 2 c(r)/r^4) (u^T W u) u + (c(r)/r^2) 2 W u].

References
----------
docs/math.md, "The per-target FIM", "The criteria" and "The gradient of F". Paper eq. (8)-(10).
"""

from __future__ import annotations

import numpy as np

from mission_planner.formation.fim import PairGeometry, _as_inputs, singular
from mission_planner.formation.noise import NoiseModel, information_weight
from protocol.vocabulary import CRITERIA, Criterion

__all__ = [
    "FormationObjective",
    "criterion_terms",
    "evaluate",
    "information_gradient",
    "objective_and_gradient",
    "target_weights",
]


def target_weights(weights: np.ndarray | None, m: int) -> np.ndarray:
    """The weights w_j of m targets (docs/math.md "The criteria"), checked: all 1 when None."""
    if weights is None:
        return np.ones(m)
    w = np.asarray(weights, dtype=float)
    if w.shape != (m,):
        raise ValueError(f"weights must have shape ({m},), got {w.shape}")
    if np.any(~np.isfinite(w)) or np.any(w <= 0.0):
        raise ValueError("weights must be finite and > 0")
    return w


def _criterion_values(
    a: np.ndarray, b: np.ndarray, e: np.ndarray, criterion: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(value, dvalue/da, dvalue/db, dvalue/de, singular) of each information matrix
    [[a, b], [b, e]]: the criterion's term per target, -inf (D, A) where singular, where the
    partials are 0."""
    bad = singular(a, b, e)
    # The masking only where some matrix is singular: an optimiser's evaluations rarely are.
    masked = bool(bad.any())
    det = a * e - b * b
    if masked:
        det = np.where(bad, 1.0, det)
    if criterion == "D":
        # d ln det = (e da - 2 b db + a de) / det
        value = np.log(det)
        fa, fb, fe = e / det, -2.0 * b / det, a / det
    elif criterion == "A":
        # trace M^-1 = (a + e) / det; d(-trace M^-1) = tr(M^-2 dM)
        value = -(a + e) / det
        det2 = det * det
        fa, fb, fe = (e * e + b * b) / det2, -2.0 * b * (a + e) / det2, (a * a + b * b) / det2
    elif criterion == "E":
        half_gap = np.sqrt(0.25 * (a - e) ** 2 + b * b)
        value = 0.5 * (a + e) - half_gap
        safe = np.where(half_gap > 0.0, half_gap, 1.0)
        # At a double eigenvalue lambda_min is not differentiable; take the mean of the two branches.
        fa = np.where(half_gap > 0.0, 0.5 - 0.25 * (a - e) / safe, 0.5)
        fe = np.where(half_gap > 0.0, 0.5 + 0.25 * (a - e) / safe, 0.5)
        fb = np.where(half_gap > 0.0, -b / safe, 0.0)
        return value, fa, fb, fe, np.zeros_like(bad)
    else:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if not masked:
        return value, fa, fb, fe, bad
    keep = np.where(bad, 0.0, 1.0)
    return np.where(bad, -np.inf, value), fa * keep, fb * keep, fe * keep, bad


def criterion_terms(
    a: np.ndarray, b: np.ndarray, e: np.ndarray, w: np.ndarray, criterion: str
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """F and its partials (dF/da, dF/db, dF/de) per information matrix [[a, b], [b, e]]; also the
    singular mask. ``a``, ``b``, ``e`` and the weights ``w`` broadcast together; F sums them all."""
    value, fa, fb, fe, bad = _criterion_values(a, b, e, criterion)
    total = float(np.sum(w * value)) if not np.any(bad) else -np.inf
    return total, fa * w, fb * w, fe * w, bad


class FormationObjective:
    """F of formations for fixed targets, and its gradient, as a callable (what the optimiser calls
    thousands of times: the inputs are checked once, here).

    The same F as :func:`objective_and_gradient` with the same keyword arguments; ``targets``
    (m, 2) and ``depth_m`` (m,) metres.
    """

    def __init__(
        self,
        targets: np.ndarray,
        depth_m: np.ndarray | float,
        noise: NoiseModel,
        *,
        criterion: Criterion = "D",
        weights: np.ndarray | None = None,
        full_gaussian: bool = False,
        max_range: float | None = None,
    ) -> None:
        _, targets, depth = _as_inputs(np.zeros((1, 2)), targets, np.asarray(depth_m))  # the checks
        if criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
        self.targets = targets
        self.depth_m = depth
        self.noise = noise
        self.criterion = criterion
        self.weights = target_weights(weights, targets.shape[0])
        self.full_gaussian = full_gaussian
        self.max_range = max_range
        self._targets_en = np.ascontiguousarray(targets.T)
        self._depth2 = depth * depth

    def __call__(self, vessels: np.ndarray, gradient: bool = True) -> tuple[float, np.ndarray]:
        """(F, dF/dvessels (n, 2)) of one formation ``vessels`` (n, 2); with ``gradient=False``
        the gradient is zeros.

        The pairs' products u_x^2, u_x u_y, u_y^2 are formed once and serve both F's sums and the
        gradient's u^T W u (the optimiser calls this thousands of times: each pass over the n x m
        pairs counts)."""
        vessels = np.asarray(vessels, dtype=float)
        u = self._targets_en[:, None, :] - vessels.T[:, :, None]  # q_j - p_i, (2, n, m)
        products = np.empty((3, *u.shape[1:]))
        np.multiply(u[0], u[0], out=products[0])
        np.multiply(u[0], u[1], out=products[1])
        np.multiply(u[1], u[1], out=products[2])
        r2 = products[0] + products[2]
        r2 += self._depth2
        r = np.sqrt(r2)
        c, dc = information_weight(
            r, self.noise, full_gaussian=self.full_gaussian, max_range=self.max_range
        )
        scale = c / r2
        a, b, e = np.einsum("ij,kij->kj", scale, products)  # FIM_j = sum_i scale_ij u_ij u_ij^T
        value, fa, fb, fe, bad = _criterion_values(a, b, e, self.criterion)
        total = -np.inf if bad.any() else float(self.weights @ value)
        if not gradient:
            return total, np.zeros_like(vessels)
        partials = np.array([fa, fb, fe])
        partials *= self.weights  # W_j = [[fa, fb/2], [fb/2, fe]]
        quadratic = np.einsum("kj,kij->ij", partials, products)  # u^T W u
        radial = dc / r
        radial -= 2.0 * scale
        radial *= quadratic
        radial /= r2  # (c'/r^3 - 2 c/r^4) u^T W u
        grad = np.einsum("ij,kij->ik", radial, u)
        # sum_j (c/r^2) W u: [scale u_x, scale u_y] times the columns (fa, fb, fe) of every target
        weighted = (scale * u) @ partials.T
        grad[:, 0] += 2.0 * weighted[0, :, 0] + weighted[1, :, 1]
        grad[:, 1] += weighted[0, :, 1] + 2.0 * weighted[1, :, 2]
        return total, -grad


def _gradient(
    ux: np.ndarray,
    uy: np.ndarray,
    r: np.ndarray,
    c: np.ndarray,
    dc: np.ndarray,
    fa: np.ndarray,
    fb: np.ndarray,
    fe: np.ndarray,
) -> np.ndarray:
    """dF/dp_i (..., n, 2) from the pairs' geometry and W_j = [[fa, fb/2], [fb/2, fe]]: per pair
    dh/dp = -[(c'/r^3 - 2 c/r^4) (u' W u) u + (c/r^2) 2 W u] (module docstring)."""
    inv_r2 = 1.0 / (r * r)
    scale = c * inv_r2
    # W u and k = u^T W u
    wux = fa * ux + 0.5 * fb * uy
    wuy = 0.5 * fb * ux + fe * uy
    k = ux * wux + uy * wuy
    radial = (dc / r - 2.0 * c * inv_r2) * inv_r2 * k
    grad = np.empty((*r.shape[:-1], 2))
    grad[..., 0] = -np.einsum("...ij->...i", radial * ux + 2.0 * scale * wux)
    grad[..., 1] = -np.einsum("...ij->...i", radial * uy + 2.0 * scale * wuy)
    return grad


def evaluate(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    *,
    criterion: Criterion = "D",
    weights: np.ndarray | None = None,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> float:
    """F of the formation ``vessels`` (n, 2) for ``targets`` (m, 2) at ``depth_m`` (docs/math.md, "The criteria")."""
    value, _ = objective_and_gradient(
        vessels,
        targets,
        depth_m,
        noise,
        criterion=criterion,
        weights=weights,
        full_gaussian=full_gaussian,
        max_range=max_range,
        gradient=False,
    )
    return value


def objective_and_gradient(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    *,
    criterion: Criterion = "D",
    weights: np.ndarray | None = None,
    full_gaussian: bool = False,
    max_range: float | None = None,
    gradient: bool = True,
) -> tuple[float, np.ndarray]:
    """(F, dF/dvessels): F as :func:`evaluate` and its gradient, shape (n, 2), per metre.

    With ``gradient=False`` the gradient returned is an array of zeros (no work is spent on it).
    """
    vessels, _, _ = _as_inputs(vessels, targets, depth_m)
    objective = FormationObjective(
        targets,
        depth_m,
        noise,
        criterion=criterion,
        weights=weights,
        full_gaussian=full_gaussian,
        max_range=max_range,
    )
    return objective(vessels, gradient=gradient)


def information_gradient(
    geometry: PairGeometry,
    c: np.ndarray,
    dc: np.ndarray,
    fa: np.ndarray,
    fb: np.ndarray,
    fe: np.ndarray,
) -> np.ndarray:
    """d/dp_i of sum_j tr(W_j FIM_j), shape (..., n, 2), for fixed W_j = [[fa, fb/2], [fb/2, fe]].

    FIM_j = sum_i c(r_ij) u_ij u_ij^T / r_ij^2 (:func:`fim_components`); ``c``, ``dc`` = c(r),
    c'(r) of every pair (..., n, m) and the W entries broadcast against them. Per pair (module
    docstring): dh/dp = -[(c'/r^3 - 2 c/r^4) (u^T W u) u + (c/r^2) 2 W u].
    """
    return _gradient(geometry.u[..., 0], geometry.u[..., 1], geometry.r, c, dc, fa, fb, fe)
