"""The posterior CRLB of tracked targets along planned vessel paths, and its exact gradient.

Each target j is a constant-velocity state X = [east, north, ve, vn] (m, m/s) driven by white
acceleration of density q (m^2/s^3). Over a step of T seconds (docs/math.md, "Target motion"):

    F_T = [[I, T I], [0, I]],   Q_T = q [[T^3/3 I, T^2/2 I], [T^2/2 I, T I]].

The posterior CRLB (Tichavsky et al. 1998) of the tracker at the steps k = 1..K of a plan, from
J(0) = P(0)^-1 (docs/math.md, "The posterior CRLB"):

    J(k+1) = (F_T J(k)^-1 F_T' + Q_T)^-1 + E M_j(k+1) E',   E = [I, 0]',

with M_j(k) = rho sum_i c(r_ij(k)) u_ij u_ij' / r_ij^2 the 2x2 range information at step k from
every vessel at its planned position p_i(k) and the target at its predicted position (the same pair
information as the static FIM, :func:`~mission_planner.formation.fim.fim_components`), rho the
ranges each vessel gets per step. The objective is the criterion (D, A or E of
:mod:`~mission_planner.formation.objective`) of the position information Jpos_j(k) =
([J_j(k)^-1]_pos)^-1, summed over the steps and weighted over the targets (docs/math.md,
"The horizon objective"):

    Phi = sum_j w_j sum_{k=1..K} phi(Jpos_j(k)),   phi_D = ln det, phi_A = -tr (.)^-1, phi_E = lambda_min.

The gradient is the recursion's adjoint (reverse mode, docs/math.md, "The horizon gradient"): with
P = J^-1, Y = (F P F' + Q)^-1 and the bar of a quantity the derivative of Phi with respect to it,
going back from k = K,

    Pbar(k) += -Jpos W Jpos (position block),   Jbar(k) = -P(k) Pbar(k) P(k),
    Mbar(k) = Jbar(k)_pos,   Pbar(k-1) = -F' Y(k-1) Jbar(k) Y(k-1) F,

with W = dphi/dJpos, and Mbar(k) taken to the vessels by
:func:`~mission_planner.formation.objective.information_gradient`.

Shapes: ``paths`` (K, n, 2) the vessels at steps 1..K; ``tracks`` (K + 1, m, 2) the targets'
predicted positions at steps 0..K; ``covariance`` (m, 4, 4) P(0); ``depth_m`` (m,). ENU metres.

References
----------
docs/math.md, "Target motion", "The posterior CRLB", "The horizon objective", "The horizon gradient".
Tichavsky, Muravchik, Nehorai, "Posterior Cramer-Rao bounds for discrete-time nonlinear
filtering", IEEE Trans. Signal Processing 46(5), 1998 (the linear-Gaussian dynamics case).
Bar-Shalom, Li, Kirubarajan (2001), eq. 6.2.2-12 (the discretised white-acceleration model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission_planner.formation.fim import PairGeometry, outer_sums
from mission_planner.formation.noise import NoiseModel, information_weight
from mission_planner.formation.objective import (
    criterion_terms,
    information_gradient,
    target_weights,
)
from protocol.vocabulary import Criterion

__all__ = [
    "HorizonBound",
    "constant_velocity_model",
    "horizon_objective_and_gradient",
    "position_bounds",
    "predict_states",
]


def constant_velocity_model(step_s: float, process_noise: float) -> tuple[np.ndarray, np.ndarray]:
    """(F_T, Q_T), each (4, 4): one step of ``step_s`` seconds of the tracker's motion model.

    State [east, north, ve, vn]; ``process_noise`` q in m^2/s^3 (docs/math.md, "Target motion";
    Bar-Shalom et al. eq. 6.2.2-12). The same model as the simulator's EKF.
    """
    T = float(step_s)
    identity = np.eye(2)
    F = np.block([[identity, T * identity], [np.zeros((2, 2)), identity]])
    Q = process_noise * np.block(
        [[T**3 / 3.0 * identity, T**2 / 2.0 * identity], [T**2 / 2.0 * identity, T * identity]]
    )
    return F, Q


def predict_states(
    states: np.ndarray, covariance: np.ndarray, dt_s: np.ndarray | float, process_noise: float
) -> tuple[np.ndarray, np.ndarray]:
    """(states, covariance) of targets (m, 4) and (m, 4, 4) ``dt_s`` >= 0 seconds ahead.

    X = F X, P = F P F' + Q per target; ``dt_s`` scalar or (m,). Returns new arrays.
    """
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), (states.shape[0],))
    models = [constant_velocity_model(float(t), process_noise) for t in dt]
    F = np.stack([f for f, _ in models])
    Q = np.stack([q for _, q in models])
    return np.einsum("mab,mb->ma", F, states), F @ covariance @ np.swapaxes(F, -1, -2) + Q


@dataclass(frozen=True)
class _Forward:
    """What the backward pass needs from the forward recursion (index k - 1 holds step k)."""

    geometry: PairGeometry
    c: np.ndarray  # (K, n, m) information weight of each pair, times the ranges per step
    dc: np.ndarray
    predicted_information: np.ndarray  # (K, m, 4, 4) Y(k-1) = (F P(k-1) F' + Q)^-1
    covariance: np.ndarray  # (K + 1, m, 4, 4) P(k) = J(k)^-1, k = 0..K
    position_information: tuple[np.ndarray, np.ndarray, np.ndarray]  # (K, m) each: Jpos(k)


def _inverse_2x2(
    a: np.ndarray, b: np.ndarray, e: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    det = a * e - b * b
    return e / det, -b / det, a / det


def _forward(
    paths: np.ndarray,
    tracks: np.ndarray,
    depth: np.ndarray,
    covariance: np.ndarray,
    noise: NoiseModel,
    F: np.ndarray,
    Q: np.ndarray,
    *,
    full_gaussian: bool,
    max_range: float | None,
    ranges_per_step: float,
) -> _Forward:
    u = tracks[1:, None, :, :] - paths[:, :, None, :]  # (K, n, m, 2): target minus vessel
    r = np.sqrt(np.einsum("...k,...k->...", u, u) + depth**2)
    geometry = PairGeometry(u=u, r=r)
    c, dc = information_weight(r, noise, full_gaussian=full_gaussian, max_range=max_range)
    c, dc = ranges_per_step * c, ranges_per_step * dc
    ma, mb, me = outer_sums(geometry, c / (r * r))  # M(k), (K, m) each
    steps = paths.shape[0]
    P = np.empty((steps + 1, *covariance.shape))
    Y = np.empty((steps, *covariance.shape))
    P[0] = covariance
    Ft = F.T
    for k in range(steps):
        Y[k] = np.linalg.inv(F @ P[k] @ Ft + Q)  # (F J^-1 F' + Q)^-1
        J = Y[k].copy()
        J[:, 0, 0] += ma[k]  # + E M E'
        J[:, 0, 1] += mb[k]
        J[:, 1, 0] += mb[k]
        J[:, 1, 1] += me[k]
        inverse = np.linalg.inv(J)
        P[k + 1] = 0.5 * (inverse + np.swapaxes(inverse, -1, -2))
    position = _inverse_2x2(P[1:, :, 0, 0], P[1:, :, 0, 1], P[1:, :, 1, 1])
    return _Forward(geometry, c, dc, Y, P, position)


def _inputs(
    paths: np.ndarray, tracks: np.ndarray, depth_m: np.ndarray, covariance: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    paths = np.asarray(paths, dtype=float)
    tracks = np.asarray(tracks, dtype=float)
    covariance = np.asarray(covariance, dtype=float)
    depth = np.broadcast_to(np.asarray(depth_m, dtype=float), (tracks.shape[1],))
    if paths.ndim != 3 or paths.shape[2] != 2:
        raise ValueError(f"paths must have shape (K, n, 2), got {paths.shape}")
    if tracks.shape != (paths.shape[0] + 1, tracks.shape[1], 2):
        raise ValueError(
            f"tracks must have shape (K + 1, m, 2) = ({paths.shape[0] + 1}, m, 2), got {tracks.shape}"
        )
    if covariance.shape != (tracks.shape[1], 4, 4):
        raise ValueError(f"covariance must have shape (m, 4, 4), got {covariance.shape}")
    return paths, tracks, depth, covariance


def horizon_objective_and_gradient(
    paths: np.ndarray,
    tracks: np.ndarray,
    depth_m: np.ndarray,
    covariance: np.ndarray,
    noise: NoiseModel,
    *,
    step_s: float,
    process_noise: float,
    criterion: Criterion = "D",
    weights: np.ndarray | None = None,
    full_gaussian: bool = False,
    max_range: float | None = None,
    ranges_per_step: float = 1.0,
    gradient: bool = True,
) -> tuple[float, np.ndarray]:
    """(Phi, dPhi/dpaths): the horizon objective of the module docstring and its gradient (K, n, 2).

    ``paths`` (K, n, 2) vessels at steps 1..K; ``tracks`` (K + 1, m, 2) targets at steps 0..K;
    ``covariance`` (m, 4, 4) the targets' P(0), positive definite; ``step_s`` seconds;
    ``process_noise`` m^2/s^3; ``ranges_per_step`` ranges per vessel and target in each step, all
    taken at the step's planned positions. -inf where a position information is singular (the
    gradient then stays finite). With ``gradient=False`` the gradient is zeros (no work spent on it).
    """
    paths, tracks, depth, covariance = _inputs(paths, tracks, depth_m, covariance)
    F, Q = constant_velocity_model(step_s, process_noise)
    forward = _forward(
        paths,
        tracks,
        depth,
        covariance,
        noise,
        F,
        Q,
        full_gaussian=full_gaussian,
        max_range=max_range,
        ranges_per_step=ranges_per_step,
    )
    m = tracks.shape[1]
    w = target_weights(weights, m)
    ja, jb, je = forward.position_information
    value, fa, fb, fe, _ = criterion_terms(ja, jb, je, w, criterion)
    if not gradient:
        return value, np.zeros_like(paths)
    # dPhi/dC = -Jpos W Jpos with W = [[fa, fb/2], [fb/2, fe]], C = Jpos^-1 the position bound.
    W = _symmetric(fa, 0.5 * fb, fe)
    Jpos = _symmetric(ja, jb, je)
    position_bar = -Jpos @ W @ Jpos  # (K, m, 2, 2)
    steps = paths.shape[0]
    information_bar = np.empty((steps, m, 2, 2))
    P_bar = np.zeros((m, 4, 4))
    for k in range(steps, 0, -1):
        P_bar[:, :2, :2] += position_bar[k - 1]
        P = forward.covariance[k]
        J_bar = -P @ P_bar @ P  # P = J^-1
        information_bar[k - 1] = J_bar[:, :2, :2]  # J = Y + E M E'
        Y = forward.predicted_information[k - 1]
        P_bar = -F.T @ (Y @ J_bar @ Y) @ F  # Y = (F P F' + Q)^-1
    mbar = information_bar[:, None, :, :, :]  # (K, 1, m, 2, 2) against the pairs (K, n, m)
    grad = information_gradient(
        forward.geometry,
        forward.c,
        forward.dc,
        mbar[..., 0, 0],
        mbar[..., 0, 1] + mbar[..., 1, 0],
        mbar[..., 1, 1],
    )
    return value, grad


def _symmetric(a: np.ndarray, b: np.ndarray, e: np.ndarray) -> np.ndarray:
    return np.stack([np.stack([a, b], axis=-1), np.stack([b, e], axis=-1)], axis=-2)


@dataclass(frozen=True)
class HorizonBound:
    """The posterior CRLB along a plan: ``position`` (K + 1, m, 2, 2) the position block of
    P(k) = J(k)^-1 (m^2; k = 0 is the present estimate), and ``rmse`` (K + 1, m) its
    sqrt(trace), metres."""

    position: np.ndarray
    rmse: np.ndarray


def position_bounds(
    paths: np.ndarray,
    tracks: np.ndarray,
    depth_m: np.ndarray,
    covariance: np.ndarray,
    noise: NoiseModel,
    *,
    step_s: float,
    process_noise: float,
    full_gaussian: bool = False,
    max_range: float | None = None,
    ranges_per_step: float = 1.0,
) -> HorizonBound:
    """The tracker's posterior CRLB at every step of a plan (arguments as
    :func:`horizon_objective_and_gradient`)."""
    paths, tracks, depth, covariance = _inputs(paths, tracks, depth_m, covariance)
    F, Q = constant_velocity_model(step_s, process_noise)
    forward = _forward(
        paths,
        tracks,
        depth,
        covariance,
        noise,
        F,
        Q,
        full_gaussian=full_gaussian,
        max_range=max_range,
        ranges_per_step=ranges_per_step,
    )
    position = forward.covariance[:, :, :2, :2].copy()
    return HorizonBound(position=position, rmse=np.sqrt(position[..., 0, 0] + position[..., 1, 1]))
