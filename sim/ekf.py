"""Range-only extended Kalman filter of one AUV, as pure functions and as small stateful classes.

State x = [east, north, ve, vn] (m, m/s), covariance P (4 x 4); the depth is known (positive down).
Motion: constant velocity driven by white acceleration of spectral density q (m^2/s^3). Measurement:
the slant range from a surface vessel at its GPS position when the ping was sent,
h(x) = sqrt((x - x_i)^2 + (y - y_i)^2 + d^2), with standard deviation s(h(x)) from the shared noise
model; one scalar update per range, gated by its NIS.

Every pure function is vectorised over leading dimensions: ``x`` (..., 4) and ``P`` (..., 4, 4)
hold one filter or a whole batch of Monte Carlo runs and targets, and the other arguments broadcast
against ``x[..., 0]``. No function writes into its inputs.

The work is done on a packed state (:func:`pack`): one array (14, ...) whose rows are x and the ten
entries of P's upper triangle, one row per component across the whole batch. A predict or a range
update is then some thirty array operations on rows, whatever the batch's size, and P stays exactly
symmetric. :func:`predict_packed` and :func:`range_update_packed` are the filter;
:func:`predict` and :func:`range_update` the same on (x, P).

:class:`BatchedRangeEkf` runs a batch of filters that hear the same vessel at the same time (Monte
Carlo runs, targets) as array operations; :class:`RangeEkf` is the one-filter form the simulator
uses. Both buffer their first ranges until they give an unambiguous multilateration fix, and
start from it (never from the truth).

A filter whose gate has refused ranges for ``lost_after_s`` seconds, never taking three in a row,
has lost its target (a manoeuvre its motion model did not allow, a start on the wrong side): its
gate would refuse for ever the ranges that could bring it back, and it would coast on. The
trackers keep each filter's streak of refused ranges (:class:`RefusalStreak`), find the lost ones
and start them again from their latest round of ranges (:func:`reinitialise`): track
re-initiation, as a tracker does after a manoeuvre alarm.

References
----------
docs/math.md, "The EKF", "Target motion" and "Range noise".
Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to Tracking and Navigation* (2001):
discretised continuous white-noise acceleration model (sec. 6.2.2), Joseph form (eq. 5.2.3-18),
NIS gating and consistency tests (sec. 5.4).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from statistics import NormalDist

import numpy as np

from protocol.noise import NoiseModel, range_std

__all__ = [
    "CLOSED_FORM_MAX_DOF",
    "COLLINEAR_RTOL",
    "DEFAULT_GATE_PROBABILITY",
    "DEFAULT_LOST_AFTER_S",
    "DEFAULT_START_BUFFER_SIZE",
    "MIN_REFUSED_RANGES",
    "RECOVERED_AFTER_RANGES",
    "ROUND_WINDOW_S",
    "START_PROBABILITY",
    "STATE_ROWS",
    "BatchedRangeEkf",
    "RangeEkf",
    "RefusalStreak",
    "can_multilaterate",
    "chi2_quantile",
    "covariance_update_packed",
    "gate_threshold",
    "mirror_ambiguity",
    "multilaterate",
    "pack",
    "position_covariance",
    "predict",
    "predict_packed",
    "process_noise_matrix",
    "range_jacobian",
    "range_update",
    "range_update_packed",
    "reinitialise",
    "transition_packed",
    "unpack",
]

DEFAULT_GATE_PROBABILITY = 0.999
"""A range whose NIS exceeds the chi-square(1) quantile at this probability is an outlier."""

START_PROBABILITY = 0.999
"""The confidence of a filter's two start tests: its fix explains its ranges (chi-square(k - 2)),
and its mirror image fits worse by more than the chi-square(1) quantile."""

COLLINEAR_RTOL = 1e-9
"""Vessel positions whose spread across their best-fit line is below this fraction of the spread
along it are on one line: the ranges leave a mirror ambiguity that no estimator can resolve."""

DEFAULT_START_BUFFER_SIZE = 64
"""Ranges a filter keeps while it waits for an unambiguous start; when they are all ambiguous it
starts from their most likely fix (a random formation of the paper's example needs up to ~60)."""

DEFAULT_LOST_AFTER_S = 5.0
"""A filter whose gate has refused ranges for this long (s), never taking a few in a row, has lost
its target: five rounds of pings at 1 Hz. An AUV at 1.5 m/s moves 7.5 m in that time, still
within reach of a fresh start; a run of outliers that long is no longer an outlier."""

MIN_REFUSED_RANGES = 3
"""...and has refused at least this many of them (one refused range is an outlier, whatever its
age)."""

RECOVERED_AFTER_RANGES = 3
"""A streak of refused ranges ends when the gate takes this many in a row."""

ROUND_WINDOW_S = 0.5
"""Ranges heard less than this many seconds before a filter's newest one are one round of pings:
what a re-initialisation multilaterates (the AUV moves under a metre in it)."""

CLOSED_FORM_MAX_DOF = 100
"""Up to this many degrees of freedom (and probabilities of at least 1/2) :func:`chi2_quantile`
sums the survival function's closed form; beyond, scipy.special (imported then)."""

CLOSED_FORM_ITERATIONS = 50
"""Upper bound on the Newton steps of :func:`chi2_quantile`'s closed form (it takes a handful)."""

GAUSS_NEWTON_ITERATIONS = 50
"""Upper bound on the multilateration's Gauss-Newton steps (it converges in a handful)."""

BACKTRACKING_STEPS = 16
"""Step fractions 1, 1/2, ..., 2^-15 tried along each Gauss-Newton direction."""

COST_RTOL = 1e-9
"""A step that raises the fit's cost by less than this fraction still counts as a descent."""

GAUSS_NEWTON_TOLERANCE_M = 1e-9
"""The multilateration stops when no position moves by more than this, metres."""

_POSITION = slice(0, 2)
_VELOCITY = slice(2, 4)

_PAIRS = ((0, 0), (1, 1), (0, 2), (1, 3), (0, 3), (1, 2), (0, 1), (2, 2), (3, 3), (2, 3))
STATE_ROWS = 4 + len(_PAIRS)
"""Rows of a packed state: x = [east, north, ve, vn], then P00, P11, P02, P13, P03, P12, P01,
P22, P33, P23: ordered so that what the predict and the update combine are neighbouring rows."""

# The pairs of rows the closed forms below work on (east and north side by side).
_P_POSITION = slice(4, 6)  # P00, P11
_P_OWN_VELOCITY = slice(6, 8)  # P02, P13: a position with its own velocity
_P_OTHER_VELOCITY = slice(8, 10)  # P03, P12: a position with the other axis's velocity
_P01 = 10
_P_VELOCITY = slice(11, 13)  # P22, P33
_P23 = 13
# An update adds u[_LEFT] * factor to the packed rows: u_i K-scaled on x, -u_a (u_b / S) on P_ab.
_LEFT = np.array([0, 1, 2, 3, *(a for a, _ in _PAIRS)])
_RIGHT = np.array([b for _, b in _PAIRS])
# u = P H' for H = [g0, g1, 0, 0]: u_a = P_a0 g0 + P_a1 g1, the rows of P_a0 and of P_a1.
_U_EAST = np.array([4, 10, 6, 8])  # P00, P01, P02, P03
_U_NORTH = np.array([10, 5, 9, 7])  # P01, P11, P12, P13


def position_covariance(state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P00, P01, P11): the position block of a packed state's covariance, m^2 (views)."""
    return state[4], state[_P01], state[5]


def pack(x: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The packed state (14, ...) of ``x`` (..., 4) and ``P`` (..., 4, 4) (P's upper triangle)."""
    x = np.asarray(x, dtype=float)
    P = np.asarray(P, dtype=float)
    state = np.empty((STATE_ROWS, *x.shape[:-1]))
    state[:4] = np.moveaxis(x, -1, 0)
    for k, (i, j) in enumerate(_PAIRS):
        state[4 + k] = P[..., i, j]
    return state


def unpack(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x (..., 4), P (..., 4, 4)) of a packed state (14, ...); new arrays."""
    x = np.moveaxis(state[:4], 0, -1).copy()
    P = np.empty((*state.shape[1:], 4, 4))
    for k, (i, j) in enumerate(_PAIRS):
        P[..., i, j] = P[..., j, i] = state[4 + k]
    return x, P


def process_noise_matrix(dt_s: np.ndarray | float, q: np.ndarray | float) -> np.ndarray:
    """Q, shape dt.shape + (4, 4): the process noise over ``dt_s`` seconds of density ``q``.

    Per axis Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]] (Bar-Shalom et al. eq. 6.2.2-12), the
    discretised continuous white-noise acceleration of ``q`` m^2/s^3: m^2, m^2/s and m^2/s^2 in
    its position, cross and velocity blocks.
    """
    dt = np.asarray(dt_s, dtype=float)
    q = np.asarray(q, dtype=float)
    position = q * dt**3 / 3.0
    cross = q * dt**2 / 2.0
    velocity = q * dt
    Q = np.zeros((*position.shape, 4, 4))
    for axis in range(2):
        Q[..., axis, axis] = position
        Q[..., axis, axis + 2] = cross
        Q[..., axis + 2, axis] = cross
        Q[..., axis + 2, axis + 2] = velocity
    return Q


def predict_packed(state: np.ndarray, dt_s: np.ndarray | float, q: float) -> np.ndarray:
    """The packed state (14, ...) predicted ``dt_s`` >= 0 seconds ahead (constant velocity, white
    acceleration of density ``q`` m^2/s^3); ``dt_s`` broadcasts against the batch. A new array.

    x' = F x, P' = F P F' + Q with F = [[I, dt I], [0, I]] and Q of
    :func:`process_noise_matrix` (Bar-Shalom et al. eq. 6.2.2-12), by unique entries:
    P00' = P00 + 2 dt P02 + dt^2 P22 + q dt^3/3, P02' = P02 + dt P22 + q dt^2/2,
    P03' = P03 + dt P23, P01' = P01 + dt (P03 + P12) + dt^2 P23, P22' = P22 + q dt, P23' = P23,
    and the same with the axes swapped.
    """
    dt_array = np.asarray(dt_s, dtype=float)
    if (dt_array < 0.0).any():
        raise ValueError(f"dt_s must be >= 0 (the filter does not predict backwards), got {dt_s!r}")
    # a scalar as a Python float: the products below stay Python floats
    dt: np.ndarray | float = float(dt_array) if dt_array.ndim == 0 else dt_array
    new = state.copy()
    new[_POSITION] += dt * state[_VELOCITY]  # x = F x
    new[_P_POSITION] += (2.0 * dt) * state[_P_OWN_VELOCITY] + (dt * dt) * state[_P_VELOCITY]
    new[_P_OWN_VELOCITY] += dt * state[_P_VELOCITY]
    new[_P_OTHER_VELOCITY] += dt * state[_P23]
    new[_P01] += dt * (state[8] + state[9]) + (dt * dt) * state[_P23]
    if q != 0.0:
        new[_P_POSITION] += q * dt**3 / 3.0
        new[_P_OWN_VELOCITY] += q * dt**2 / 2.0
        new[_P_VELOCITY] += q * dt
    return new


def transition_packed(dt_s: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    """(M, c): :func:`predict_packed` as an affine map of one filter's packed state, for each
    ``dt_s`` >= 0 (s) of an array (...): the state s (14,) predicted is M s + c, with M
    (..., 14, 14) and c (..., 14), equal to predict_packed's to rounding (the same sums in
    another order). Built at once for many steps of many filters, a predict is one matrix
    product per step (``numpy.matmul`` over the filters), where predict_packed is some twenty
    array operations: for the simulator's handful of targets, the operations' count is the cost.
    """
    dt = np.asarray(dt_s, dtype=float)
    if (dt < 0.0).any():
        raise ValueError("dt_s must be >= 0 (the filter does not predict backwards)")
    M = np.zeros((*dt.shape, STATE_ROWS, STATE_ROWS))
    rows = np.arange(STATE_ROWS)
    M[..., rows, rows] = 1.0
    dt2 = dt * dt
    # predict_packed's equations, entry by entry (row <- coefficient x column)
    for row, column, coefficient in (
        (0, 2, dt),  # east += dt ve
        (1, 3, dt),
        (4, 6, 2.0 * dt),  # P00 += 2 dt P02 + dt^2 P22
        (4, 11, dt2),
        (5, 7, 2.0 * dt),
        (5, 12, dt2),
        (6, 11, dt),  # P02 += dt P22
        (7, 12, dt),
        (8, 13, dt),  # P03 += dt P23
        (9, 13, dt),
        (10, 8, dt),  # P01 += dt (P03 + P12) + dt^2 P23
        (10, 9, dt),
        (10, 13, dt2),
    ):
        M[..., row, column] = coefficient
    c = np.zeros((*dt.shape, STATE_ROWS))
    c[..., _P_POSITION] = (q * dt**3 / 3.0)[..., None]
    c[..., _P_OWN_VELOCITY] = (q * dt2 / 2.0)[..., None]
    c[..., _P_VELOCITY] = (q * dt)[..., None]
    return M, c


def predict(
    x: np.ndarray, P: np.ndarray, dt_s: np.ndarray | float, q: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """(x, P) predicted ``dt_s`` >= 0 seconds ahead under constant velocity with white acceleration.

    x (..., 4) [m, m, m/s, m/s]; P (..., 4, 4); ``dt_s`` (s) broadcasts against x[..., 0], ``q``
    (m^2/s^3) is one density. :func:`predict_packed` on (x, P); returns new arrays.
    """
    return unpack(predict_packed(pack(x, P), dt_s, float(q)))


def range_jacobian(
    x: np.ndarray, vessel_en: np.ndarray, depth_m: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """(h, H): the predicted slant range h(x) (...,) in metres and its Jacobian H = dh/dx (..., 4).

    h(x) = sqrt((x - x_i)^2 + (y - y_i)^2 + d^2) (docs/math.md, "The EKF"); H = [(x - x_i)/h, (y - y_i)/h, 0, 0].
    ``vessel_en`` (..., 2) east/north metres and ``depth_m`` (metres, > 0) broadcast against x.
    """
    x = np.asarray(x, dtype=float)
    offset = x[..., _POSITION] - np.asarray(vessel_en, dtype=float)
    square = offset * offset
    h = np.sqrt(square[..., 0] + square[..., 1] + np.asarray(depth_m, dtype=float) ** 2)
    gradient = offset / h[..., None]
    H = np.zeros((*gradient.shape[:-1], 4))
    H[..., _POSITION] = gradient
    return h, H


def chi2_quantile(probability: np.ndarray | float, dof: np.ndarray | float) -> np.ndarray:
    """The chi-square quantile of ``dof`` degrees of freedom at ``probability``, elementwise.

    For integer ``dof`` up to :data:`CLOSED_FORM_MAX_DOF` and every probability at least 1/2 (the
    filters' gates and start tests) from the survival function's closed form
    (:func:`_chi2_upper_quantile`), equal to scipy.stats.chi2.ppf to rounding, without importing
    scipy.special (a tenth of a second of the simulator's start-up); otherwise
    2 gammaincinv(dof / 2, p), what scipy.stats.chi2.ppf computes, to the last bit.
    """
    p = np.asarray(probability, dtype=float)
    k = np.asarray(dof, dtype=float)
    if (
        p.size
        and k.size
        and bool(np.all((p >= 0.5) & (p <= 1.0)))
        and bool(np.all((k == np.round(k)) & (k >= 1) & (k <= CLOSED_FORM_MAX_DOF)))
    ):
        p, k = np.broadcast_arrays(p, k)
        quantiles = [
            _chi2_upper_quantile(float(a), int(b)) for a, b in zip(p.flat, k.flat, strict=True)
        ]
        return np.array(quantiles).reshape(p.shape)
    from scipy.special import gammaincinv  # Monte Carlo's bounds of many samples' NEES

    return 2.0 * gammaincinv(k / 2.0, p)


@lru_cache(maxsize=256)
def _chi2_upper_quantile(probability: float, dof: int) -> float:
    """The chi-square(``dof``) quantile x at ``probability`` >= 1/2: Newton's method on the
    survival function, Q(x) = 1 - probability, from the Wilson-Hilferty approximation.

    For an integer dof Q is a finite sum (Abramowitz and Stegun 26.4.4 and 26.4.5), y = x / 2:
    even dof, Q = e^-y sum_{i < dof/2} y^i / i!; odd dof, Q = erfc(sqrt y) + e^-y
    sum_{i < (dof-1)/2} y^(i + 1/2) / Gamma(i + 3/2). Above the median Q is convex (the mode is
    below it): from the approximation's start Newton's steps close in on the root in a handful.
    """
    tail = 1.0 - probability  # exact for a probability in [1/2, 1]
    if tail == 0.0:
        return math.inf
    z = NormalDist().inv_cdf(probability)
    x = dof * (1.0 - 2.0 / (9.0 * dof) + z * math.sqrt(2.0 / (9.0 * dof))) ** 3
    log_normaliser = 0.5 * dof * math.log(2.0) + math.lgamma(0.5 * dof)
    for _ in range(CLOSED_FORM_ITERATIONS):
        y = 0.5 * x
        if dof % 2 == 0:
            term = survival = math.exp(-y)
            for i in range(1, dof // 2):
                term *= y / i
                survival += term
        else:
            survival = math.erfc(math.sqrt(y))
            term = 2.0 * math.sqrt(y / math.pi) * math.exp(-y)
            for i in range(dof // 2):
                survival += term
                term *= y / (i + 1.5)
        density = math.exp((0.5 * dof - 1.0) * math.log(x) - y - log_normaliser)
        step = (survival - tail) / density
        x = max(x + step, 0.5 * x)  # never past zero
        if abs(step) <= 1e-15 * x:
            break
    return x


@lru_cache(maxsize=64)
def gate_threshold(gate_probability: float) -> float:
    """The NIS above which a scalar range is rejected: chi-square(1 dof) quantile, dimensionless."""
    if not 0.0 < gate_probability <= 1.0:
        raise ValueError(f"gate_probability must be in (0, 1], got {gate_probability!r}")
    return float(chi2_quantile(gate_probability, 1))


def range_update_packed(
    state: np.ndarray,
    vessel_en: np.ndarray,
    depth_m: np.ndarray | float,
    range_m: np.ndarray | float,
    noise: NoiseModel,
    *,
    gate_probability: float = DEFAULT_GATE_PROBABILITY,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, nis, accepted) after one measured slant range ``range_m`` (metres), packed.

    ``state`` (14, ...); ``vessel_en`` (..., 2) east/north metres, ``depth_m`` and ``range_m``
    broadcast against the batch. The range is accepted when its NIS nu^2 / S is at most the
    chi-square(1) quantile at ``gate_probability`` (1.0 accepts everything); a rejected range, or a
    NaN range (none heard), leaves that filter unchanged. ``nis`` is returned for every range.

    With H = [g, 0, 0] (:func:`range_jacobian`) and u = P H': S = H u + R, K = u / S,
    x' = x + K nu, P' = P - u u' / S: for this gain, the Joseph form (I - K H) P (I - K H)' +
    K R K' (Bar-Shalom et al. eq. 5.2.3-18) multiplied out (docs/math.md, "The EKF"); on the
    unique entries of P it keeps P exactly symmetric. A new array.
    """
    vessel = np.asarray(vessel_en, dtype=float)
    if vessel.ndim > 1:  # (..., 2) to (2, ...)
        vessel = vessel.transpose(vessel.ndim - 1, *range(vessel.ndim - 1))
    # (2, ...), the batch's axes aligned from the right
    vessel = vessel.reshape(2, *(1,) * (state.ndim - vessel.ndim), *vessel.shape[1:])
    offset = state[_POSITION] - vessel
    square = offset * offset
    h = np.sqrt(square[0] + square[1] + np.square(depth_m))  # h(x) (docs/math.md, "The EKF")
    g = offset / h  # H = [g, 0, 0]
    s = range_std(h, noise)
    u = _covariance_times_jacobian(state, g)  # u = P H'
    gu = g * u[_POSITION]
    S = gu[0] + gu[1] + s * s  # S = H P H' + R, R = s(h(x))^2
    innovation = range_m - h  # nu = z - h(x)
    nis = innovation * innovation / S  # NIS = nu^2 / S
    accepted = nis <= gate_threshold(gate_probability)
    weight = accepted / S  # 1 / S, or 0 where the range is refused: K = u weight
    factor = np.empty_like(state)
    factor[:4] = np.where(accepted, innovation * weight, 0.0)  # x = x + K nu
    factor[4:] = (u * -weight).take(_RIGHT, axis=0)  # P = P - u u' / S, entry by entry
    new = state + u.take(_LEFT, axis=0) * factor
    return new, nis, accepted


def covariance_update_packed(
    state: np.ndarray, gradient: np.ndarray, variance_m2: np.ndarray
) -> np.ndarray:
    """The packed state after a range of Jacobian H = [g, 0, 0] and variance R: x unchanged,
    P' = P - u u' / (H u + R) with u = P H' (the information update (P^-1 + H' R^-1 H)^-1).

    ``gradient`` (2, ...) is g, the unit horizontal direction from the vessel divided by the slant
    range (:func:`range_jacobian`); ``variance_m2`` broadcasts against the batch. A new array.
    """
    u = _covariance_times_jacobian(state, gradient)
    gu = gradient * u[_POSITION]
    new = state.copy()
    new[4:] += u.take(_LEFT[4:], axis=0) * (u * (-1.0 / (gu[0] + gu[1] + variance_m2))).take(
        _RIGHT, axis=0
    )
    return new


def _covariance_times_jacobian(state: np.ndarray, g: np.ndarray) -> np.ndarray:
    """u = P H' (4, ...) for H = [g, 0, 0]: u_a = P_a0 g0 + P_a1 g1, as two gathers of rows."""
    return state.take(_U_EAST, axis=0) * g[0] + state.take(_U_NORTH, axis=0) * g[1]


def range_update(
    x: np.ndarray,
    P: np.ndarray,
    vessel_en: np.ndarray,
    depth_m: np.ndarray | float,
    range_m: np.ndarray | float,
    noise: NoiseModel,
    *,
    gate_probability: float = DEFAULT_GATE_PROBABILITY,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, P, nis, accepted) after one measured slant range ``range_m`` (metres).

    Shapes: x (..., 4), P (..., 4, 4); the rest broadcast against x[..., 0].
    :func:`range_update_packed` on (x, P); returns new arrays.
    """
    state, nis, accepted = range_update_packed(
        pack(x, P), vessel_en, depth_m, range_m, noise, gate_probability=gate_probability
    )
    return *unpack(state), nis, accepted


def can_multilaterate(vessel_en: np.ndarray) -> bool:
    """True when ranges from these positions (k, 2) fix a horizontal position: k >= 3, not on a line.

    With every position on one line, a range-only fix at known depth has a mirror image across that
    line which fits the ranges exactly as well: nothing in the data can choose between them.
    """
    positions = np.asarray(vessel_en, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"vessel_en must have shape (k, 2), got {positions.shape}")
    if positions.shape[0] < 3:
        return False
    spread = np.linalg.svd(positions - positions.mean(axis=0), compute_uv=False)
    return bool(spread[0] > 0.0 and spread[1] > COLLINEAR_RTOL * spread[0])


def _fit_cost(
    position: np.ndarray,
    vessel_en: np.ndarray,
    range_m: np.ndarray,
    depth: np.ndarray,
    weight: np.ndarray,
) -> np.ndarray:
    """sum_i w_i (z_i - h_i(q))^2 over the last axis of the ranges, at ``position`` (..., 2)."""
    offset = position[..., None, :] - vessel_en
    residual = range_m - np.sqrt(np.sum(offset * offset, axis=-1) + depth[..., None] ** 2)
    return np.sum(weight * residual * residual, axis=-1)


def _gauss_newton(
    position: np.ndarray,
    vessel_en: np.ndarray,
    range_m: np.ndarray,
    depth: np.ndarray,
    weight: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares on the horizontal position: (position (..., 2), cost (...,)).

    Gauss-Newton with backtracking: of the steps 1, 1/2, 1/4, ... along the Gauss-Newton direction
    the longest that does not raise the cost is taken (a full step can overshoot far from a poor
    start). Each fit of a batch stops by itself once its step is below GAUSS_NEWTON_TOLERANCE_M.
    """
    cost = _fit_cost(position, vessel_en, range_m, depth, weight)
    # Each fit stops on its own, so that a fit in a batch takes the same steps as alone.
    active = np.ones(cost.shape, dtype=bool)
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        offset = position[..., None, :] - vessel_en  # (..., k, 2)
        h = np.sqrt(np.sum(offset * offset, axis=-1) + depth[..., None] ** 2)
        J = offset / h[..., None]  # dh_i/dq
        JtW = np.swapaxes(J * weight[..., None], -1, -2)  # J' W
        # Gauss-Newton direction: (J' W J) dq = J' W (z - h)
        direction = np.linalg.solve(JtW @ J, JtW @ (range_m - h)[..., None])[..., 0]
        fraction = np.where(active, 1.0, 0.0)
        for _ in range(BACKTRACKING_STEPS):
            trial_cost = _fit_cost(
                position + fraction[..., None] * direction, vessel_en, range_m, depth, weight
            )
            # At the minimum rounding blurs the cost: a step that raises it by less is no overshoot.
            overshoot = trial_cost > cost * (1.0 + COST_RTOL)
            if not overshoot.any():
                break
            fraction = np.where(overshoot, 0.5 * fraction, fraction)
        moves = ~overshoot & (fraction > 0.0)
        step = np.where(moves[..., None], fraction[..., None] * direction, 0.0)
        position = position + step
        cost = np.where(moves, trial_cost, cost)
        active = moves & (np.max(np.abs(step), axis=-1) > GAUSS_NEWTON_TOLERANCE_M)
        if not active.any():
            break
    return position, cost


def _fit_information(
    fix: np.ndarray, vessel_en: np.ndarray, depth: np.ndarray, noise: NoiseModel
) -> np.ndarray:
    """J' W J (..., 2, 2) at a fix, W = diag(1 / s(h_i)^2): the information of its ranges."""
    offset = fix[..., None, :] - vessel_en
    h = np.sqrt(np.sum(offset * offset, axis=-1) + depth[..., None] ** 2)
    J = offset / h[..., None]
    return np.swapaxes(J, -1, -2) @ (J / range_std(h, noise)[..., None] ** 2)


def _multilaterate(
    vessel_en: np.ndarray, range_m: np.ndarray, depth_m: np.ndarray | float, noise: NoiseModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(fix, information, ambiguity, cost) of :func:`multilaterate` and :func:`mirror_ambiguity`;
    ``cost`` is the fit's sum_i (z_i - h_i)^2 / s(z_i)^2, chi-square(k - 2) for a consistent fit."""
    vessel_en = np.asarray(vessel_en, dtype=float)
    range_m = np.asarray(range_m, dtype=float)
    if not can_multilaterate(vessel_en):
        raise ValueError(
            "multilaterate needs ranges from at least 3 vessel positions not all on one line, "
            f"got {vessel_en.shape[0]} position(s): {vessel_en.tolist()}"
        )
    if range_m.shape[-1] != vessel_en.shape[0]:
        raise ValueError(
            f"range_m has {range_m.shape[-1]} ranges for {vessel_en.shape[0]} vessel positions"
        )
    depth = np.broadcast_to(np.asarray(depth_m, dtype=float), range_m.shape[:-1])
    if np.any(depth <= 0.0):
        raise ValueError("depth_m must be > 0 (metres, positive down)")
    # |q - p_i|^2 = z_i^2 - d^2, differenced against the mean equation, is linear in q:
    # -2 (p_i - mean p)' q = (rho_i^2 - mean rho^2) - (|p_i|^2 - mean |p|^2)
    rho2 = np.maximum(range_m**2 - depth[..., None] ** 2, 0.0)
    norm2 = np.sum(vessel_en * vessel_en, axis=-1)
    A = -2.0 * (vessel_en - vessel_en.mean(axis=0))
    b = (rho2 - rho2.mean(axis=-1, keepdims=True)) - (norm2 - norm2.mean())
    linear = (np.linalg.pinv(A) @ b[..., None])[..., 0]
    weight = 1.0 / range_std(range_m, noise) ** 2
    fix, cost = _gauss_newton(linear, vessel_en, range_m, depth, weight)
    centre = vessel_en.mean(axis=0)
    direction = np.linalg.svd(vessel_en - centre)[2][0]  # the best-fit line's direction
    along = (fix - centre) @ direction
    mirror = 2.0 * (centre + along[..., None] * direction) - fix
    other, other_cost = _gauss_newton(mirror, vessel_en, range_m, depth, weight)
    swap = other_cost < cost
    fix, other = np.where(swap[..., None], other, fix), np.where(swap[..., None], fix, other)
    cost, other_cost = np.where(swap, other_cost, cost), np.where(swap, cost, other_cost)
    information = _fit_information(fix, vessel_en, depth, noise)
    # Two minima less than one standard deviation apart are one estimate.
    apart = other - fix
    distinct = np.einsum("...i,...ij,...j->...", apart, information, apart) > 1.0
    ambiguity = np.where(distinct & np.isfinite(other_cost), other_cost - cost, np.inf)
    return fix, information, ambiguity, cost


def multilaterate(
    vessel_en: np.ndarray,
    range_m: np.ndarray,
    depth_m: np.ndarray | float,
    noise: NoiseModel,
) -> tuple[np.ndarray, np.ndarray]:
    """(position, covariance): the maximum-likelihood horizontal fix from slant ranges, known depth.

    ``vessel_en`` (k, 2) east/north metres of the vessels when they pinged, shared by the batch;
    ``range_m`` (..., k) metres; ``depth_m`` (...,) metres, positive down. Returns position
    (..., 2) metres and its covariance (J' W J)^-1 (..., 2, 2) m^2 at the fix, with
    W = diag(1 / s(h_i)^2).

    Method: the linear least-squares solution of the range equations differenced against their mean
    (exact for noise-free ranges), then Gauss-Newton with backtracking on
    sum_i (z_i - h_i)^2 / s(z_i)^2. The same is
    repeated from that fix's mirror image across the vessels' best-fit line, and the fix with the
    lower cost is kept: the two can both be local minima (:func:`mirror_ambiguity`).
    Raises ValueError when the positions cannot fix a position (:func:`can_multilaterate`).
    """
    fix, information, _, _ = _multilaterate(vessel_en, range_m, depth_m, noise)
    return fix, np.linalg.inv(information)


def mirror_ambiguity(
    vessel_en: np.ndarray,
    range_m: np.ndarray,
    depth_m: np.ndarray | float,
    noise: NoiseModel,
) -> np.ndarray:
    """How much worse the second local minimum of :func:`multilaterate`'s fit is, (...,).

    The weighted least-squares cost of the other fix minus that of the best one, chi-square units
    (twice the log-likelihood ratio of the two); inf when the fit has one minimum only (the two
    searches meet within one standard deviation). Small values mean the ranges cannot yet tell the
    target from its mirror image; with vessels that stay put it grows with every round of ranges.
    Same arguments as :func:`multilaterate`.
    """
    return _multilaterate(vessel_en, range_m, depth_m, noise)[2]


@dataclass(frozen=True)
class RefusalStreak:
    """Each filter's streak of refused ranges, elementwise over a batch of filters.

    A streak starts at a filter's first refused range (``since_s``, s; NaN: none), counts the
    ranges it refuses (``refused``) and ends only once the gate has taken
    :data:`RECOVERED_AFTER_RANGES` ranges in a row (``taken``: how many it has): a filter that
    overshot a turn still takes the odd range whose line of sight is across its error and
    refuses the rest, and an outlier among good ranges is over at the next few. A filter whose
    streak is ``lost_after_s`` long has lost its target (:meth:`lost`). Every method returns new
    arrays.
    """

    since_s: np.ndarray
    refused: np.ndarray
    taken: np.ndarray

    @classmethod
    def none(cls, shape: tuple[int, ...]) -> RefusalStreak:
        """No streak anywhere in a batch of ``shape``."""
        return cls(np.full(shape, np.nan), np.zeros(shape, dtype=int), np.zeros(shape, dtype=int))

    def after(
        self, time_s: np.ndarray | float, heard: np.ndarray, accepted: np.ndarray
    ) -> RefusalStreak:
        """The streaks after one range per filter at ``time_s`` where ``heard``, taken by the
        gate where ``accepted`` (no range: no change)."""
        refused = heard & ~accepted
        on = np.isfinite(self.since_s)
        taken = np.where(refused, 0, self.taken + (heard & accepted & on))
        over = taken >= RECOVERED_AFTER_RANGES
        since = np.where(refused & ~on, time_s, self.since_s)
        return RefusalStreak(
            np.where(over, np.nan, since),
            np.where(over, 0, self.refused + refused),
            np.where(over, 0, taken),
        )

    def lost(
        self, time_s: np.ndarray | float, lost_after_s: float = DEFAULT_LOST_AFTER_S
    ) -> np.ndarray:
        """Where a filter has lost its target at ``time_s``: its streak is ``lost_after_s`` s
        long or more and has refused at least :data:`MIN_REFUSED_RANGES` ranges."""
        with np.errstate(invalid="ignore"):
            return (self.refused >= MIN_REFUSED_RANGES) & (time_s - self.since_s >= lost_after_s)

    def ended(self, where: np.ndarray) -> RefusalStreak:
        """The streaks with those ``where`` ended (a filter started again)."""
        return RefusalStreak(
            np.where(where, np.nan, self.since_s),
            np.where(where, 0, self.refused),
            np.where(where, 0, self.taken),
        )


def reinitialise(
    x: np.ndarray,
    P: np.ndarray,
    vessel_en: np.ndarray,
    range_m: np.ndarray,
    depth_m: float,
    noise: NoiseModel,
    *,
    initial_velocity_std: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(x (4,), P (4, 4)): a filter that lost its target started again from its latest ranges.

    ``vessel_en`` (k, 2) east/north metres and ``range_m`` (k,) metres: one round of ranges (NaN:
    none heard). When they fix a position as a start would take it (:func:`can_multilaterate`,
    the fix explaining its ranges and its mirror image unlikely, the tests of
    :class:`BatchedRangeEkf`'s start), the filter starts there as it first did: at the fix with
    its covariance (J' W J)^-1, velocity 0 with ``initial_velocity_std`` (m/s) per axis.
    Otherwise (one or two vessels, or an outlier among the ranges) it keeps its position and
    widens its covariance until the gate opens again: P_pos + max_i (nu_i / |g_i|)^2 I, with
    nu_i = z_i - h_i(x) the ranges' innovations and H_i = [g_i, 0, 0] (:func:`range_jacobian`),
    so that every NIS nu_i^2 / S_i is at most 1; the velocity starts again as above, and the
    next ranges pull it back onto their circles.
    """
    heard = np.isfinite(range_m)
    vessels, ranges = vessel_en[heard], range_m[heard]
    if not heard.any():
        raise ValueError("reinitialise needs at least one range heard")
    P_new = np.zeros((4, 4))
    P_new[_VELOCITY, _VELOCITY] = initial_velocity_std**2 * np.eye(2)
    if can_multilaterate(vessels):
        fix, information, ambiguity, cost = _multilaterate(vessels, ranges, depth_m, noise)
        consistent = cost <= chi2_quantile(START_PROBABILITY, len(ranges) - 2)
        if consistent and ambiguity >= chi2_quantile(START_PROBABILITY, 1):
            P_new[_POSITION, _POSITION] = np.linalg.inv(information)
            return np.concatenate([fix, np.zeros(2)]), P_new
    h, H = range_jacobian(x, vessels, depth_m)
    # The horizontal move that explains each innovation: nu / |g|, as the slant range's gradient
    # g is shorter than 1 by the depth.
    spread = float(np.max((ranges - h) ** 2 / np.sum(H * H, axis=-1)))
    P_new[_POSITION, _POSITION] = P[_POSITION, _POSITION] + spread * np.eye(2)
    return np.concatenate([x[_POSITION], np.zeros(2)]), P_new


def _same_rows(mask: np.ndarray) -> list[np.ndarray]:
    """The indices of the rows of a boolean ``mask`` (w, k) that are equal, one array per
    distinct row: each row's bits packed into 64-bit words, so that the grouping sorts integers
    (numpy's unique of boolean rows sorts them as raw bytes, 10x slower)."""
    bits = np.packbits(mask, axis=1)
    words = np.pad(bits, ((0, 0), (0, -bits.shape[1] % 8))).view(np.uint64)
    if words.shape[1] == 1:
        _, group = np.unique(words[:, 0], return_inverse=True)
    else:
        _, group = np.unique(words, axis=0, return_inverse=True)
    order = np.argsort(group.reshape(-1), kind="stable")
    return np.split(order, np.flatnonzero(np.diff(group.reshape(-1)[order])) + 1)


class BatchedRangeEkf:
    """A batch of range-only EKFs that hear the same vessel at the same times (runs x targets).

    Each :meth:`update` carries one range per filter of the batch, all from one vessel position.
    Ranges are buffered (the newest ``start_buffer_size``) until a filter can start: when the
    buffered positions can multilaterate (:func:`can_multilaterate`) and its fix both explains its
    ranges (cost within the chi-square(k - 2) quantile at ``START_PROBABILITY``: no outlier among
    them) and is unambiguous (its :func:`mirror_ambiguity` is at least the chi-square(1) quantile:
    the mirror image is that unlikely), or else when the buffer is full, from the most likely fix of
    the ranges it holds.
    A NaN range is no measurement (a vessel out of modem range, a lost ping): a filter fits only
    the positions it heard, and one that has not heard three not on one line does not start
    (a range that no waiting filter heard is not buffered).
    A filter starts at its fix with velocity 0 and covariance blockdiag(fix covariance,
    ``initial_velocity_std``^2 I); from then on each update predicts to its time and applies
    :func:`range_update`. Filters of a batch may start at different times; :attr:`started` says
    which have, and their x and P are NaN until then. Ranges must come in time order.

    ``depth_m`` broadcasts against ``batch_shape``; ``process_noise`` q is in m^2/s^3,
    ``initial_velocity_std`` in m/s (the scenario's [ekf] table).
    """

    def __init__(
        self,
        depth_m: np.ndarray | float,
        noise: NoiseModel,
        *,
        batch_shape: tuple[int, ...],
        process_noise: float = 1e-4,
        gate_probability: float = DEFAULT_GATE_PROBABILITY,
        initial_velocity_std: float = 0.5,
        start_buffer_size: int = DEFAULT_START_BUFFER_SIZE,
    ) -> None:
        self.batch_shape = tuple(batch_shape)
        self.depth_m = np.broadcast_to(np.asarray(depth_m, dtype=float), self.batch_shape)
        if np.any(self.depth_m <= 0.0):
            raise ValueError("depth_m must be > 0 (metres, positive down)")
        if not (np.isfinite(process_noise) and process_noise >= 0.0):
            raise ValueError(f"process_noise must be finite and >= 0, got {process_noise!r}")
        if not (np.isfinite(initial_velocity_std) and initial_velocity_std >= 0.0):
            raise ValueError(
                f"initial_velocity_std must be finite and >= 0, got {initial_velocity_std!r}"
            )
        if start_buffer_size < 3:
            raise ValueError(f"start_buffer_size must be >= 3, got {start_buffer_size!r}")
        self.noise = noise
        self.process_noise = float(process_noise)
        gate_threshold(gate_probability)  # refuses a bad probability now, not at the first range
        self.gate_probability = float(gate_probability)
        self.initial_velocity_std = float(initial_velocity_std)
        self._buffer: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=start_buffer_size)
        self.time_s: float | None = None
        self.started = np.zeros(self.batch_shape, dtype=bool)
        self.initialised = False
        """True once every filter of the batch has started from a multilateration fix."""
        self.state = np.full((STATE_ROWS, *self.batch_shape), np.nan)
        """The packed state (:func:`pack`) of every filter; NaN where not started."""
        self.nis = np.full(self.batch_shape, np.nan)
        self._accepted = np.ones(self.batch_shape, dtype=bool)

    @property
    def x(self) -> np.ndarray:
        """The states (..., 4) at :attr:`time_s`; NaN where not started."""
        return unpack(self.state)[0]

    @property
    def P(self) -> np.ndarray:  # noqa: N802 (the covariance's name in every reference)
        """The covariances (..., 4, 4) at :attr:`time_s`; NaN where not started."""
        return unpack(self.state)[1]

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(x (..., 4), P (..., 4, 4)) at :attr:`time_s`, new arrays; NaN where not started."""
        return unpack(self.state)

    def update(
        self, time_s: float, vessel_en: np.ndarray, range_m: np.ndarray | float
    ) -> np.ndarray:
        """Take one range per filter from the vessel at ``vessel_en`` (2,) m, sent at ``time_s`` s.

        Returns ``accepted`` (batch_shape bool): False where the NIS gate rejected the range.
        Buffered ranges are accepted (there is no estimate yet to gate them against); ``nis`` is
        NaN for them. A NaN range is no measurement.
        """
        vessel = np.asarray(vessel_en, dtype=float)
        if vessel.shape != (2,):
            raise ValueError(f"vessel_en must have shape (2,), got {vessel.shape}")
        if self.time_s is not None and time_s < self.time_s:
            raise ValueError(
                f"range at t = {time_s} s is older than the filter's time {self.time_s} s"
            )
        if self.initialised:  # every filter tracks: the update alone
            self._track(time_s, vessel, range_m)
            return self._accepted
        ranges = np.broadcast_to(np.asarray(range_m, dtype=float), self.batch_shape)
        accepted = np.ones(self.batch_shape, dtype=bool)
        self.nis = np.full(self.batch_shape, np.nan)
        if self.started.any():
            # Filters that have not started hold NaN, which predict and the update carry along.
            self._track(time_s, vessel, ranges)
            accepted = np.where(self.started, self._accepted, True)
        self.time_s = float(time_s)
        # A range no waiting filter heard (a vessel out of every one's modem range) fixes nothing.
        if not np.isnan(ranges[~self.started]).all():
            self._buffer.append((vessel, ranges.copy()))
            self._start()
        return accepted

    def _track(self, time_s: float, vessel: np.ndarray, ranges: np.ndarray | float) -> None:
        if self.time_s is not None and time_s > self.time_s:
            self.state = predict_packed(self.state, time_s - self.time_s, self.process_noise)
        self.state, self.nis, self._accepted = range_update_packed(
            self.state,
            vessel,
            self.depth_m,
            ranges,
            self.noise,
            gate_probability=self.gate_probability,
        )
        self.time_s = float(time_s)

    def _start(self) -> None:
        """Start every waiting filter whose buffered ranges give an unambiguous fix.

        A filter fits only the ranges it heard (NaN: none): filters that heard different vessels
        fit from different positions, one fit for each set of them.
        """
        positions = np.stack([p for p, _ in self._buffer])
        waiting = ~self.started  # fit those only: after the first rounds they are few
        ranges = np.stack([r for _, r in self._buffer], axis=-1)[waiting]
        depth = self.depth_m[waiting]
        heard = ~np.isnan(ranges)
        if heard.all():  # every filter heard every range: one fit
            ready, start = self._fixes(positions, ranges, depth)
        else:
            ready = np.zeros(len(ranges), dtype=bool)
            start = np.full((STATE_ROWS, len(ranges)), np.nan)
            for members in _same_rows(heard):
                pattern = heard[members[0]]
                ready[members], start[:, members] = self._fixes(
                    positions[pattern], ranges[members][:, pattern], depth[members]
                )
        if not ready.any():
            return
        self.state[:, waiting] = np.where(ready, start, self.state[:, waiting])
        self.started[waiting] = ready
        if self.started.all():
            self.initialised = True
            self._buffer.clear()

    def _fixes(
        self, positions: np.ndarray, ranges: np.ndarray, depth: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(ready (w,), packed start states (14, w)) of w waiting filters that heard ``ranges``
        (w, k) from ``positions`` (k, 2): the fix and its covariance where it is ready (it
        explains its ranges and is unambiguous, or the buffer is full); nothing is ready where
        the positions cannot fix a target."""
        if not can_multilaterate(positions):
            return np.zeros(len(ranges), dtype=bool), np.full((STATE_ROWS, len(ranges)), np.nan)
        fix, information, ambiguity, cost = _multilaterate(positions, ranges, depth, self.noise)
        consistent = cost <= chi2_quantile(START_PROBABILITY, ranges.shape[-1] - 2)
        unambiguous = ambiguity >= chi2_quantile(START_PROBABILITY, 1)
        full = len(self._buffer) == self._buffer.maxlen
        ready = (consistent & unambiguous) | full
        if not ready.any():
            return ready, np.full((STATE_ROWS, len(ranges)), np.nan)
        x = np.concatenate([fix, np.zeros_like(fix)], axis=-1)
        P = np.zeros((len(fix), 4, 4))
        P[:, _POSITION, _POSITION] = np.linalg.inv(information)
        P[:, _VELOCITY, _VELOCITY] = self.initial_velocity_std**2 * np.eye(2)
        return ready, pack(x, P)


class RangeEkf:
    """One AUV's range-only EKF: buffer the first ranges, start from multilateration, then track.

    ``depth_m`` metres (positive down); ``process_noise`` q in m^2/s^3; ``gate_probability`` of the
    NIS gate; ``initial_velocity_std`` in m/s. When it starts and how: :class:`BatchedRangeEkf`.
    Ranges must come in time order (:meth:`update`).
    """

    def __init__(
        self,
        depth_m: float,
        noise: NoiseModel,
        *,
        process_noise: float = 1e-4,
        gate_probability: float = DEFAULT_GATE_PROBABILITY,
        initial_velocity_std: float = 0.5,
        start_buffer_size: int = DEFAULT_START_BUFFER_SIZE,
    ) -> None:
        self._filter = BatchedRangeEkf(
            depth_m,
            noise,
            batch_shape=(),
            process_noise=process_noise,
            gate_probability=gate_probability,
            initial_velocity_std=initial_velocity_std,
            start_buffer_size=start_buffer_size,
        )

    @property
    def initialised(self) -> bool:
        """True once the filter has started from a multilateration fix."""
        return self._filter.initialised

    @property
    def time_s(self) -> float | None:
        """The time of the estimate (the last range's send time), seconds; None before any range."""
        return self._filter.time_s

    @property
    def nis(self) -> float:
        """The NIS of the last range, dimensionless; NaN while the filter buffers its start."""
        return float(self._filter.nis)

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(x (4,), P (4, 4)) at :attr:`time_s`, copies; raises RuntimeError before the start."""
        if not self.initialised:
            raise RuntimeError("the filter has not started yet: it needs more ranges")
        return self._filter.estimate()

    def update(self, time_s: float, vessel_en: np.ndarray, range_m: float) -> bool:
        """Take one range (metres) from the vessel at ``vessel_en`` (east, north m) at ``time_s`` s.

        Returns False when the NIS gate rejected it as an outlier, True otherwise (ranges buffered
        for the start included).
        """
        return bool(self._filter.update(time_s, vessel_en, range_m))
