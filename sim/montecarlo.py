"""The paper's Section 5 study, and further: Monte Carlo runs of the range-only EKF per formation.

Formations in, statistics out. For each formation of static vessels, ``runs`` independent filters
per target hear one range from every vessel every ``ping_interval_s`` for ``duration_s`` seconds,
all advanced together by :class:`sim.ekf.BatchedRangeEkf` (no Python loop over runs). Each filter
starts from the multilateration of its first ranges once that fix is unambiguous, never from the
truth, and is counted from its start. Every formation sees the
same standard-normal draws (common random numbers), so that differences between formations are
differences of geometry, not of luck.

Statistics per formation and target: the position error averaged over time and runs, the final
RMSE, the posterior CRLB of the filter's own motion model on the same measurement schedule
(:func:`posterior_crlb`), the average 2-dof position NEES and 1-dof NIS with their 95 % chi-square
bounds, and the D-optimal evaluation function F of the formation (:func:`evaluation_function`).

The information model here (one round's FIM, F, the CRLB, the optimal radius rho*) is the
simulator's own, written apart from mission_planner.formation on purpose: it is the independent
check of the planner's numbers, and `sim` never imports the planner anyway.
tests/unit/test_information_models.py holds the two to 1e-12 on random cases, so that a change to
one without the other fails.

References
----------
docs/math.md, "The EKF" and "The posterior CRLB"; README.md, "The paper's results, and ours" (Section 5 of the paper).
Tichavsky, Muravchik, Nehorai, "Posterior Cramer-Rao bounds for discrete-time nonlinear filtering",
IEEE Trans. Signal Processing 46(5), 1998: J_{k+1} = (Q + F J_k^-1 F')^-1 + E[H' R^-1 H].
Bar-Shalom, Li, Kirubarajan (2001), sec. 5.4: NEES and NIS chi-square tests over Monte Carlo runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from shapely.geometry import Polygon

from protocol.noise import NoiseModel, range_std
from protocol.scenario import Scenario, ScenarioError
from sim.ekf import BatchedRangeEkf, can_multilaterate, chi2_quantile, predict, range_jacobian

__all__ = [
    "NEES_DOF",
    "Comparison",
    "Formation",
    "FormationStats",
    "Study",
    "TargetStats",
    "chi2_bounds",
    "compare",
    "evaluation_function",
    "optimal_radius",
    "posterior_crlb",
    "random_formations",
    "run_formation",
    "study_from_scenario",
]

NEES_DOF = 2
"""The NEES is that of the horizontal position (east, north): the estimate the project publishes."""


@dataclass(frozen=True)
class Formation:
    """A named set of static vessel positions ``vessels_en`` (n, 2), ENU metres."""

    name: str
    vessels_en: np.ndarray

    def __post_init__(self) -> None:
        vessels = np.asarray(self.vessels_en, dtype=float)
        if vessels.ndim != 2 or vessels.shape[1] != 2 or not np.all(np.isfinite(vessels)):
            raise ValueError(
                f"formation {self.name!r}: vessels_en must be finite, shape (n, 2), got {vessels.shape}"
            )
        if not can_multilaterate(vessels):
            raise ValueError(
                f"formation {self.name!r}: static vessels need at least 3 positions not all on one "
                "line, or their ranges cannot fix a target (mirror ambiguity)"
            )
        object.__setattr__(self, "vessels_en", vessels)


@dataclass(frozen=True)
class Study:
    """What every formation is run against: the AUVs, the noise, the filter and the schedule.

    ``targets_en`` (m, 2) m and ``velocities_en`` (m, 2) m/s at t = 0; ``depth_m`` (m,) positive down;
    ``weights`` (m,) of F; ``process_noise`` m^2/s^3, ``initial_velocity_std`` m/s (the [ekf] table);
    pings at t = 0, ``ping_interval_s``, ... while t < ``duration_s``.
    """

    target_ids: tuple[str, ...]
    targets_en: np.ndarray
    velocities_en: np.ndarray
    depth_m: np.ndarray
    weights: np.ndarray
    noise: NoiseModel
    process_noise: float
    gate_probability: float
    initial_velocity_std: float
    ping_interval_s: float
    runs: int
    duration_s: float
    seed: int

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ValueError(f"runs must be >= 1, got {self.runs}")
        if len(self.times_s) < 2:
            raise ValueError(
                f"duration must cover at least 2 ping rounds of {self.ping_interval_s:g} s, "
                f"got {self.duration_s:g} s"
            )

    def generator(self, stream: Literal["noise", "formations"]) -> np.random.Generator:
        """The seeded random stream for the range noise or for the random formations."""
        return np.random.default_rng([self.seed, ("noise", "formations").index(stream)])

    @property
    def times_s(self) -> np.ndarray:
        """The ping times, seconds: one range from every vessel to every target at each."""
        return np.arange(0.0, self.duration_s, self.ping_interval_s)

    def truth(self, time_s: float) -> np.ndarray:
        """The targets' true states [east, north, ve, vn] (m, 4) at ``time_s`` (constant velocity)."""
        positions = self.targets_en + self.velocities_en * time_s
        return np.concatenate([positions, self.velocities_en], axis=1)


def study_from_scenario(
    scenario: Scenario, *, runs: int, duration_s: float, seed: int, source: str = "<scenario>"
) -> Study:
    """The study a scenario describes: its targets, [noise], [ekf] and [sim].ping_interval.

    Raises ScenarioError (naming ``source`` and the key) for targets that follow waypoints: the
    study moves targets at constant velocity only; ValueError for bad ``runs`` or ``duration_s``.
    """
    waypoint_targets = [
        (
            f"targets[{index}].waypoints",
            f"target {target.id!r} follows waypoints; the Monte Carlo "
            "study takes static or constant-velocity targets only",
        )
        for index, target in enumerate(scenario.targets)
        if target.waypoints is not None
    ]
    if waypoint_targets:
        raise ScenarioError(source, waypoint_targets)
    return Study(
        target_ids=tuple(t.id for t in scenario.targets),
        targets_en=np.array([[t.east, t.north] for t in scenario.targets]),
        velocities_en=np.array([[t.ve, t.vn] for t in scenario.targets]),
        depth_m=np.array([t.depth for t in scenario.targets]),
        weights=np.array([t.weight for t in scenario.targets]),
        noise=scenario.noise.model(),
        process_noise=scenario.ekf.process_noise,
        gate_probability=scenario.ekf.gate_probability,
        initial_velocity_std=scenario.ekf.initial_velocity_std,
        ping_interval_s=scenario.sim.ping_interval,
        runs=runs,
        duration_s=duration_s,
        seed=seed,
    )


def _round_information(
    vessels_en: np.ndarray, targets_en: np.ndarray, depth_m: np.ndarray, noise: NoiseModel
) -> np.ndarray:
    """sum_i H_ij' R_ij^-1 H_ij, position block (m, 2, 2), 1/m^2: one range from every vessel."""
    offset = targets_en[None, :, :] - vessels_en[:, None, :]
    r = np.sqrt(np.sum(offset * offset, axis=-1) + depth_m[None, :] ** 2)
    g = offset / r[..., None]  # g_ij = dr_ij / dq_j (docs/math.md, "Geometry and units")
    return np.einsum("ij,ijk,ijl->jkl", 1.0 / range_std(r, noise) ** 2, g, g)


def evaluation_function(
    vessels_en: np.ndarray,
    targets_en: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    *,
    weights: np.ndarray | None = None,
) -> float:
    """F = sum_j w_j ln det FIM_j (paper eq. 10; docs/math.md, "The criteria"), FIM_j the information of one range per
    vessel at target j's true position: the filter's measurement model. -inf when any is singular.
    """
    information = _round_information(
        np.asarray(vessels_en, float),
        np.asarray(targets_en, float),
        np.asarray(depth_m, float),
        noise,
    )
    sign, log_det = np.linalg.slogdet(information)
    w = np.ones(len(log_det)) if weights is None else np.asarray(weights, dtype=float)
    return float(np.sum(w * log_det)) if np.all(sign > 0) else -np.inf


def posterior_crlb(study: Study, vessels_en: np.ndarray) -> np.ndarray:
    """sqrt(trace) of the position block of the posterior CRLB after each ping round, (T, m), metres.

    Tichavsky et al.'s recursion for the filter's own model (constant velocity, process noise q) on
    the study's schedule, along the true trajectory: J_{k+1} = (Q + F J_k^-1 F')^-1 + sum_i H_i'
    R_i^-1 H_i, started from the first round's information (the ranges the filter multilaterates
    from) and the velocity prior 1 / initial_velocity_std^2. It is run in its covariance form
    P = J^-1 (matrix inversion lemma, one range at a time) so that q = 0 or a zero velocity prior
    stay finite. With q = 0 and no velocity uncertainty it is the one-round bound divided by the
    number of rounds.
    """
    vessels = np.asarray(vessels_en, dtype=float)
    times = study.times_s
    m = len(study.target_ids)
    P = np.zeros((m, 4, 4))
    first = study.truth(times[0])
    P[:, :2, :2] = np.linalg.inv(
        _round_information(vessels, first[:, :2], study.depth_m, study.noise)
    )
    P[:, 2:, 2:] = study.initial_velocity_std**2 * np.eye(2)
    bound = np.empty((len(times), m))
    bound[0] = np.sqrt(P[:, 0, 0] + P[:, 1, 1])
    for k in range(1, len(times)):
        truth = study.truth(times[k])
        _, P = predict(truth, P, times[k] - times[k - 1], study.process_noise)  # F P F' + Q
        for vessel in vessels:
            h, H = range_jacobian(truth, vessel, study.depth_m)
            PHt = np.einsum("mij,mj->mi", P, H)
            S = np.einsum("mi,mi->m", H, PHt) + range_std(h, study.noise) ** 2  # H P H' + R
            P = P - np.einsum("mi,mj->mij", PHt, PHt) / S[:, None, None]  # (P^-1 + H' R^-1 H)^-1
        bound[k] = np.sqrt(P[:, 0, 0] + P[:, 1, 1])
    return bound


def chi2_bounds(samples: int, dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the mean of ``samples`` independent chi-square(``dof``) values."""
    tail = (1.0 - probability) / 2.0
    low, high = chi2_quantile(np.array([tail, 1.0 - tail]), samples * dof) / samples
    return float(low), float(high)


@dataclass(frozen=True)
class TargetStats:
    """One target under one formation. Errors in metres; NEES 2-dof position, NIS 1-dof; the
    ``rejected_fraction`` of ranges the gate refused; when its filters started, seconds (NaN for a
    filter that never did). Statistics count each filter from its start."""

    id: str
    mean_error: float
    rmse: float
    crlb_rmse: float
    nees: float
    nees_bounds: tuple[float, float]
    nis: float
    nis_bounds: tuple[float, float]
    rejected_fraction: float
    start_s_mean: float
    start_s_max: float


@dataclass(frozen=True)
class FormationStats:
    """One formation: the summary over targets, per target, and the curves the plots draw.

    ``mean_error``: the mean error over targets, times and runs; ``rmse`` and ``crlb_rmse``: final,
    root of the mean over targets of the squares; ``nees``/``nis``: time averages of the mean over
    runs and targets, with the bounds of one such mean. ``run_mean_error`` (runs, m): each run's
    time-mean error (the paper's Figure 3); ``rmse_t`` and ``crlb_t`` (T, m) against ``times_s``.
    """

    name: str
    vessels_en: np.ndarray
    objective: float
    mean_error: float
    rmse: float
    crlb_rmse: float
    nees: float
    nees_bounds: tuple[float, float]
    nis: float
    nis_bounds: tuple[float, float]
    per_target: tuple[TargetStats, ...]
    run_mean_error: np.ndarray
    times_s: np.ndarray
    rmse_t: np.ndarray
    crlb_t: np.ndarray
    elapsed_s: float


def run_formation(
    study: Study,
    formation: Formation,
    *,
    on_round: Callable[[], None] | None = None,
) -> FormationStats:
    """Run ``study.runs`` filters per target against one formation; ``on_round`` after each round.

    A filter counts from the round it starts in (:class:`sim.ekf.BatchedRangeEkf` waits out an
    ambiguous first fix); each target's ``start_s_mean``/``start_s_max`` say when that was.
    """
    clock = time.perf_counter()
    vessels = formation.vessels_en
    times = study.times_s
    runs, m = study.runs, len(study.target_ids)
    ekf = BatchedRangeEkf(
        study.depth_m,
        study.noise,
        batch_shape=(runs, m),
        process_noise=study.process_noise,
        gate_probability=study.gate_probability,
        initial_velocity_std=study.initial_velocity_std,
    )
    rng = study.generator("noise")  # the same draws for every formation: common random numbers
    error_sum = np.zeros((runs, m))
    error_count = np.zeros((runs, m))
    start_s = np.full((runs, m), np.nan)
    mse_t = np.empty((len(times), m))
    nees_t = np.empty((len(times), m))
    nis_sum = np.zeros(m)
    nis_samples = np.zeros(m)
    rejected = np.zeros(m)
    for k, t in enumerate(times):
        truth = study.truth(t)
        offset = truth[None, :, :2] - vessels[:, None, :]
        true_range = np.sqrt(np.sum(offset * offset, axis=-1) + study.depth_m**2)  # (n, m)
        std = range_std(true_range, study.noise)
        measured = true_range[:, None, :] + std[:, None, :] * rng.standard_normal(
            (len(vessels), runs, m)
        )
        for vessel, ranges in zip(vessels, measured, strict=True):
            accepted = ekf.update(float(t), vessel, ranges)
            tracked = ~np.isnan(ekf.nis)  # the filters that had started
            nis_sum += np.where(tracked, ekf.nis, 0.0).sum(axis=0)
            nis_samples += tracked.sum(axis=0)
            rejected += (tracked & ~accepted).sum(axis=0)
        x, P = ekf.estimate()
        started = ekf.started
        start_s = np.where(started & np.isnan(start_s), t, start_s)
        error = x[..., :2] - truth[:, :2]
        squared = np.sum(error * error, axis=-1)
        error_sum += np.where(started, np.sqrt(squared), 0.0)
        error_count += started
        mse_t[k] = _mean_where(squared, started, axis=0)
        nees_t[k] = _mean_where(_position_nees(error, P), started, axis=0)
        if on_round is not None:
            on_round()
    crlb_t = posterior_crlb(study, vessels)
    nis = _divide(nis_sum, nis_samples)
    nis_per_round = runs * len(vessels)  # NIS values in one target's mean of one round
    counted = np.isfinite(nees_t)
    per_target = tuple(
        TargetStats(
            id=target_id,
            mean_error=float(_divide(error_sum[:, j].sum(), error_count[:, j].sum())),
            rmse=float(np.sqrt(mse_t[-1, j])),
            crlb_rmse=float(crlb_t[-1, j]),
            nees=float(_mean_where(nees_t[:, j], counted[:, j])),
            nees_bounds=chi2_bounds(runs, NEES_DOF),
            nis=float(nis[j]),
            nis_bounds=chi2_bounds(nis_per_round, 1),
            rejected_fraction=float(_divide(rejected[j], nis_samples[j])),
            start_s_mean=float(np.mean(start_s[:, j])),
            start_s_max=float(np.max(start_s[:, j])),
        )
        for j, target_id in enumerate(study.target_ids)
    )
    return FormationStats(
        name=formation.name,
        vessels_en=vessels,
        objective=evaluation_function(
            vessels, study.targets_en, study.depth_m, study.noise, weights=study.weights
        ),
        mean_error=float(_divide(error_sum.sum(), error_count.sum())),
        rmse=float(np.sqrt(np.mean(mse_t[-1]))),
        crlb_rmse=float(np.sqrt(np.mean(crlb_t[-1] ** 2))),
        nees=float(_mean_where(nees_t, counted)),
        nees_bounds=chi2_bounds(runs * m, NEES_DOF),
        nis=float(_divide(nis_sum.sum(), nis_samples.sum())),
        nis_bounds=chi2_bounds(nis_per_round * m, 1),
        per_target=per_target,
        run_mean_error=_divide(error_sum, error_count),
        times_s=times,
        rmse_t=np.sqrt(mse_t),
        crlb_t=crlb_t,
        elapsed_s=time.perf_counter() - clock,
    )


def _divide(total: np.ndarray, count: np.ndarray) -> np.ndarray:
    """total / count, NaN where count is 0."""
    return np.divide(total, count, out=np.full(np.shape(total), np.nan), where=count > 0)


def _mean_where(values: np.ndarray, mask: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The mean of ``values`` where ``mask`` holds, along ``axis``; NaN where it never does."""
    return _divide(np.where(mask, values, 0.0).sum(axis=axis), np.sum(mask, axis=axis))


def _position_nees(error: np.ndarray, P: np.ndarray) -> np.ndarray:
    """e' P_pos^-1 e with the 2x2 position block inverted in closed form, shape error.shape[:-1]."""
    a, b, d = P[..., 0, 0], P[..., 0, 1], P[..., 1, 1]
    x, y = error[..., 0], error[..., 1]
    return (d * x * x - 2.0 * b * x * y + a * y * y) / (a * d - b * b)


def optimal_radius(depth_m: float, noise: NoiseModel) -> float:
    """rho* maximising (rho / r) / s(r), r = sqrt(rho^2 + d^2), metres (docs/math.md, "The paper's recursive method": ~56.25 m at 50 m).

    It is where one vessel's range tells the most about a target's horizontal position; searched
    on (0, 20 d], so that a noise model without range dependence returns that bound.
    """
    # scipy.optimize takes 0.5 s to import; `mission-sim run` imports this module (sim.cli) and
    # never needs it.
    from scipy.optimize import minimize_scalar

    def negative_information(rho: float) -> float:
        r = np.hypot(rho, depth_m)
        return -float(rho / r / range_std(r, noise))

    return float(
        minimize_scalar(
            negative_information,
            bounds=(0.0, 20.0 * depth_m),
            method="bounded",
            options={"xatol": 1e-6},
        ).x
    )


def random_formations(
    count: int,
    n_vessels: int,
    study: Study,
    *,
    area: Polygon | None,
    rng: np.random.Generator,
) -> list[Formation]:
    """``count`` formations of ``n_vessels`` drawn uniformly in ``area`` ("random-1", ...).

    Without an area: the square around the targets with room for the optimal radius on every side.
    """
    if area is None:
        low, high = study.targets_en.min(axis=0), study.targets_en.max(axis=0)
        half = 0.5 * float(np.max(high - low)) + max(
            optimal_radius(float(d), study.noise) for d in study.depth_m
        )
        centre = 0.5 * (low + high)
        area = shapely.box(*(centre - half), *(centre + half))
    min_e, min_n, max_e, max_n = area.bounds
    formations: list[Formation] = []
    while len(formations) < count:
        points = rng.uniform((min_e, min_n), (max_e, max_n), size=(4 * n_vessels, 2))
        points = points[shapely.contains_xy(area, points[:, 0], points[:, 1])]
        if len(points) >= n_vessels:
            formations.append(Formation(f"random-{len(formations) + 1}", points[:n_vessels]))
    return formations


@dataclass(frozen=True)
class Comparison:
    """The Section 5 verdict: optimal against paper against the random formations' average."""

    optimal_mean_error: float
    paper_mean_error: float | None
    random_average_error: float
    optimal_beats: int
    random_count: int


def compare(stats: Sequence[FormationStats]) -> Comparison | None:
    """The comparison, when the stats hold an "optimal" formation and at least one "random-*"."""
    by_name = {s.name: s for s in stats}
    random = [s.mean_error for s in stats if s.name.startswith("random-")]
    if "optimal" not in by_name or not random:
        return None
    optimal = by_name["optimal"].mean_error
    paper = by_name["paper"].mean_error if "paper" in by_name else None
    return Comparison(
        optimal_mean_error=optimal,
        paper_mean_error=paper,
        random_average_error=float(np.mean(random)),
        optimal_beats=int(np.sum(np.array(random) > optimal)),
        random_count=len(random),
    )
