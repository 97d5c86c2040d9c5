"""The paper's Section 5 study, and further: Monte Carlo runs of the range-only EKF per formation.

Formations in, statistics out. For each formation of static vessels, ``runs`` independent filters
per target hear one range from every vessel within the modem range (``max_range_m``: none beyond
it, as in ``mission-sim run``) every ``ping_interval_s`` for ``duration_s`` seconds, all advanced
together by :class:`sim.ekf.BatchedRangeEkf` (no Python loop over runs: each range
update is one array operation over all runs and targets). Each filter starts from the
multilateration of its first ranges once that fix is unambiguous, never from the truth, and is
counted from its start. Every formation sees the same standard-normal draws (common random
numbers), so that differences between formations are differences of geometry, not of luck.

Run r draws its noise from its own stream (:meth:`Study.noise_generator`), so the runs can be cut
into chunks, one process each (``workers``), and the numbers do not depend on the cut: every sum
over runs is taken over fixed blocks of BLOCK_RUNS runs, in the same order whatever the chunks.
The same seed gives bit-identical results on one process or on several. A change to the numbers
must raise :data:`sim.sweep.STUDY_VERSION`, so that a sweep's file of the old ones is not completed
with the new.

Statistics per formation and target: the position error averaged over time and runs, the final
RMSE, the posterior CRLB of the filter's own motion model on the same measurement schedule
(:func:`posterior_crlb`), the average 2-dof position NEES and 1-dof NIS with their 95 % chi-square
bounds, and the D-optimal evaluation function F of the formation (:func:`evaluation_function`).
The filters and the CRLB take no range beyond the modem range (a hard cut, the simulator's rule);
F fades each range's information over its last 5 % (:func:`modem_taper`), as the planner's F does:
it is the planner's criterion, reported beside the errors it is meant to predict.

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

import itertools
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from shapely.geometry import Polygon

from protocol.noise import NoiseModel, range_std
from protocol.scenario import Scenario, ScenarioError
from sim.acoustics import ping_times
from sim.ekf import (
    BatchedRangeEkf,
    can_multilaterate,
    chi2_quantile,
    covariance_update_packed,
    pack,
    position_covariance,
    predict_packed,
)

__all__ = [
    "BLOCK_RUNS",
    "NEES_DOF",
    "Comparison",
    "Formation",
    "FormationStats",
    "Study",
    "TargetStats",
    "chi2_bounds",
    "compare",
    "evaluation_function",
    "modem_taper",
    "optimal_radius",
    "posterior_crlb",
    "random_formations",
    "range_noise",
    "run_formation",
    "run_formations",
    "study_from_scenario",
]

NEES_DOF = 2
"""The NEES is that of the horizontal position (east, north): the estimate the project publishes."""

BLOCK_RUNS = 8
"""Sums over runs are taken over blocks of this many runs (chunks of runs start at multiples of it),
so that they come out the same however the runs are cut into chunks."""

NOISE_BLOCK_STEPS = 128
"""Ping rounds of noise drawn at a time, per run."""

CRLB_BATCH = 32
"""Formations whose posterior CRLB runs as one recursion."""

FIXABLE_BLOCK_STEPS = 4096
"""Rounds whose ranges :func:`_fixable` tests at a time."""

RANDOM_DRAWS = 2000
"""Draws of one random formation before the study gives up on finding one that fixes every
target within the modem range."""

TAPER_FRACTION = 0.05
"""F's information fades to zero over the last 5 % of the modem range (docs/math.md, "Modem
range"), as the planner's does."""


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
    pings at t = 0, ``ping_interval_s``, ... while t < ``duration_s``. ``max_range_m``: the modem's
    range ([planner] max_range, None: none); a vessel hears no target whose true slant range is
    beyond it, as in ``mission-sim run`` (:class:`sim.acoustics.AcousticChannel`).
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
    max_range_m: float | None = None

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ValueError(f"runs must be >= 1, got {self.runs}")
        if self.max_range_m is not None and not (
            np.isfinite(self.max_range_m) and self.max_range_m > 0.0
        ):
            raise ValueError(f"max_range_m must be finite and > 0, got {self.max_range_m!r}")
        ping_times(self.duration_s, self.ping_interval_s)

    def generator(self, stream: Literal["formations"]) -> np.random.Generator:
        """The seeded random stream of the random formations."""
        return np.random.default_rng([self.seed, 1])

    def noise_generator(self, run: int) -> np.random.Generator:
        """The seeded random stream of run ``run``'s range noise (the same in every formation)."""
        return np.random.default_rng([self.seed, 0, run])

    @property
    def times_s(self) -> np.ndarray:
        """The ping times, seconds: one range from every vessel to every target at each."""
        return ping_times(self.duration_s, self.ping_interval_s)

    def truth(self, time_s: float) -> np.ndarray:
        """The targets' true states [east, north, ve, vn] (m, 4) at ``time_s`` (constant velocity)."""
        positions = self.targets_en + self.velocities_en * time_s
        return np.concatenate([positions, self.velocities_en], axis=1)

    def heard(self, true_range_m: np.ndarray) -> np.ndarray | None:
        """Where a range of true slant range ``true_range_m`` (m) is heard: within the modem's
        range (sim/acoustics.py's rule); None without a range limit (every range is)."""
        return None if self.max_range_m is None else true_range_m <= self.max_range_m


def study_from_scenario(
    scenario: Scenario, *, runs: int, duration_s: float, seed: int, source: str = "<scenario>"
) -> Study:
    """The study a scenario describes: its targets, [noise], [ekf], [sim].ping_interval and the
    modem range [planner].max_range.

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
        max_range_m=scenario.planner.max_range,
    )


def modem_taper(range_m: np.ndarray, max_range_m: float) -> np.ndarray:
    """tau(r) = 3u^2 - 2u^3, u = clip((R - r) / (TAPER_FRACTION R), 0, 1): 1 within the modem
    range R less its last 5 %, 0 beyond R, a C1 smoothstep between (docs/math.md, "Modem range").

    The planner's taper, written here apart as the rest of this information model is: F
    multiplies each range's information by it, so that F is the planner's F.
    """
    u = np.clip((max_range_m - range_m) / (TAPER_FRACTION * max_range_m), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _round_information(
    vessels_en: np.ndarray,
    targets_en: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    max_range_m: float | None = None,
) -> np.ndarray:
    """sum_i tau(r_ij) H_ij' R_ij^-1 H_ij, position block (m, 2, 2), 1/m^2: one range from every
    vessel, tau the modem taper (:func:`modem_taper`; 1 without a ``max_range_m``)."""
    offset = targets_en[None, :, :] - vessels_en[:, None, :]
    r = np.sqrt(np.sum(offset * offset, axis=-1) + depth_m[None, :] ** 2)
    g = offset / r[..., None]  # g_ij = dr_ij / dq_j (docs/math.md, "Geometry and units")
    c = 1.0 / range_std(r, noise) ** 2
    if max_range_m is not None:
        c = c * modem_taper(r, max_range_m)
    return np.einsum("ij,ijk,ijl->jkl", c, g, g)


def evaluation_function(
    vessels_en: np.ndarray,
    targets_en: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    *,
    weights: np.ndarray | None = None,
    max_range_m: float | None = None,
) -> float:
    """F = sum_j w_j ln det FIM_j (paper eq. 10; docs/math.md, "The criteria"), FIM_j the information of one range per
    vessel at target j's true position: the filter's measurement model, each range's information
    faded out over the last 5 % of ``max_range_m`` as the planner's is (docs/math.md, "Modem
    range"). -inf when any is singular.
    """
    information = _round_information(
        np.asarray(vessels_en, float),
        np.asarray(targets_en, float),
        np.asarray(depth_m, float),
        noise,
        max_range_m,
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
    P = J^-1 (matrix inversion lemma, one range at a time: :func:`sim.ekf.predict_packed`,
    :func:`sim.ekf.covariance_update_packed`), so that q = 0 or a zero velocity prior stay finite.
    With q = 0 and no velocity uncertainty it is the one-round bound divided by the number of
    rounds. ``vessels_en`` (n, 2), or (F, n, 2) for F formations at once: then (T, F, m).

    Beyond the study's ``max_range_m`` a range is not heard and informs nothing (as the filters
    hear it: a hard cut, no taper). A target starts, as its filter can, at the first round by
    which the vessels it has heard can fix it (three not on one line), from the information of
    every range heard up to then (what the filter multilaterates from); NaN before that, and
    throughout for a target they never fix.
    """
    vessels = np.asarray(vessels_en, dtype=float)
    batch = vessels if vessels.ndim == 3 else vessels[None]
    bound = _posterior_crlb(study, batch)[0]
    return bound if vessels.ndim == 3 else bound[:, 0]


def _posterior_crlb(study: Study, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`posterior_crlb` (T, F, m), how many vessels of each formation hear each target in
    some round (F, m)) for formations ``batch`` (F, n, 2)."""
    times = study.times_s
    truth = np.stack([study.truth(t) for t in times])  # (T, m, 4)
    offset = truth[:, None, None, :, :2] - batch[None, :, :, None, :]  # (T, F, n, m, 2)
    r = np.sqrt(np.sum(offset * offset, axis=-1) + study.depth_m**2)
    g = np.moveaxis(offset / r[..., None], -1, 0)  # (2, T, F, n, m): H = [g, 0, 0]
    variance = range_std(r, study.noise) ** 2
    heard = study.heard(r)
    if heard is not None:
        variance = np.where(heard, variance, np.inf)  # R^-1 = 0: a range not heard
    first = _first_fix_rounds(batch, heard, len(study.target_ids))  # (F, m)
    information = np.einsum("fim,afim,bfim->fmab", 1.0 / variance[0], g[:, 0], g[:, 0])
    state = _crlb_start(study, truth[0], information, first == 0)
    bound = np.empty((len(times), *state.shape[1:]))
    bound[0] = _trace_root(state)
    later = first[(first > 0) & (first < len(times))]
    last_start = int(later.max()) if later.size else 0
    for k in range(1, len(times)):
        state = predict_packed(state, times[k] - times[k - 1], study.process_noise)
        for i in range(batch.shape[1]):
            state = covariance_update_packed(state, g[:, k, :, i], variance[k, :, i])
        if k <= last_start:  # a target that starts late, from every range it heard till now
            information += np.einsum("fim,afim,bfim->fmab", 1.0 / variance[k], g[:, k], g[:, k])
            starts = first == k
            if starts.any():
                state = np.where(starts, _crlb_start(study, truth[k], information, starts), state)
        bound[k] = _trace_root(state)
    if heard is None:
        return bound, np.full(first.shape, batch.shape[1])
    return bound, heard.any(axis=0).sum(axis=1)


def _crlb_start(
    study: Study, truth: np.ndarray, information: np.ndarray, starts: np.ndarray
) -> np.ndarray:
    """The packed bound (14, F, m) of the targets that start (``starts`` (F, m)): P the inverse
    of their ranges' ``information`` (F, m, 2, 2) and the velocity prior, at the ``truth``
    (m, 4); NaN elsewhere."""
    P = np.zeros((*information.shape[:2], 4, 4))
    if starts.all():
        P[..., :2, :2] = np.linalg.inv(information)  # the first round's fix
    else:
        P[..., :2, :2] = np.nan
        P[starts, :2, :2] = np.linalg.inv(information[starts])
    P[..., 2:, 2:] = study.initial_velocity_std**2 * np.eye(2)
    return pack(np.broadcast_to(truth, (*P.shape[:2], 4)), P)


def _first_fix_rounds(batch: np.ndarray, heard: np.ndarray | None, targets: int) -> np.ndarray:
    """The first round (F, m) by which the vessels of each formation ``batch`` (F, n, 2) that
    have heard each of the m ``targets`` (``heard`` (T, F, n, m); None: every range) can fix it
    (:func:`sim.ekf.can_multilaterate`); T where they never do."""
    if heard is None:
        return np.zeros((len(batch), targets), dtype=np.int64)
    rounds = len(heard)
    # the round each vessel first hears each target (T: never)
    first_heard = np.where(heard.any(axis=0), heard.argmax(axis=0), rounds)  # (F, n, m)
    first = np.full((len(batch), targets), rounds, dtype=np.int64)
    for f, j in np.ndindex(first.shape):
        for k in np.unique(first_heard[f, :, j]):
            if k < rounds and can_multilaterate(batch[f, first_heard[f, :, j] <= k]):
                first[f, j] = k
                break
    return first


def _trace_root(state: np.ndarray) -> np.ndarray:
    """sqrt(P00 + P11) of a packed state, m."""
    p00, _, p11 = position_covariance(state)
    return np.sqrt(p00 + p11)


def chi2_bounds(samples: int, dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the mean of ``samples`` independent chi-square(``dof``) values."""
    tail = (1.0 - probability) / 2.0
    low, high = chi2_quantile(np.array([tail, 1.0 - tail]), samples * dof) / samples
    return float(low), float(high)


@dataclass(frozen=True)
class TargetStats:
    """One target under one formation. Errors in metres; NEES 2-dof position, NIS 1-dof; the
    ``rejected_fraction`` of ranges the gate refused; when its filters started, seconds (NaN for a
    filter that never did); ``heard_by``, how many vessels hear it in some round (within the
    modem range: all without one). Statistics count each filter from its start."""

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
    heard_by: int


@dataclass(frozen=True)
class FormationStats:
    """One formation: the summary over targets, per target, and the curves the plots draw.

    ``mean_error``: the mean error over targets, times and runs; ``sum_error``: the sum over
    targets of each target's mean error (the paper's headline number, its Figure 3(d)); ``rmse``
    and ``crlb_rmse``: final,
    root of the mean over targets of the squares; ``nees``/``nis``: time averages of the mean over
    runs and targets, with the bounds of one such mean. ``run_mean_error`` (runs, m): each run's
    time-mean error (the paper's Figure 3); ``rmse_t`` and ``crlb_t`` (T, m) against ``times_s``;
    ``elapsed_s`` the seconds its runs took, added over the processes that shared them.
    """

    name: str
    vessels_en: np.ndarray
    objective: float
    mean_error: float
    sum_error: float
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


Progress = Callable[[float], None]
"""``progress(fraction)``: that fraction of one formation's work is done (they add up to 1)."""


def range_noise(study: Study, n_vessels: int, runs: range) -> np.ndarray:
    """The standard-normal draws of ``runs`` against ``n_vessels`` vessels, (T, n, runs, m).

    Range k of vessel i to target j in run r is its true range plus s(r) times [k, i, r, j]:
    what :func:`run_formation` uses, for a baseline to use the same.
    """
    return np.concatenate(list(_noise_blocks(study, n_vessels, runs)), axis=0)


def _noise_blocks(study: Study, n_vessels: int, runs: range) -> Iterator[np.ndarray]:
    """:func:`range_noise` by blocks of NOISE_BLOCK_STEPS rounds; each run's stream in turn."""
    generators = [study.noise_generator(run) for run in runs]
    shape = (n_vessels, len(study.target_ids))
    steps = len(study.times_s)
    for first in range(0, steps, NOISE_BLOCK_STEPS):
        rounds = min(NOISE_BLOCK_STEPS, steps - first)
        yield np.stack([g.standard_normal((rounds, *shape)) for g in generators], axis=2)


@dataclass(frozen=True)
class _ChunkSums:
    """One chunk of runs against one formation: per run and target (runs, m) what its filters
    did, and per round the sums over each block of BLOCK_RUNS runs (T, blocks, m)."""

    error_sum: np.ndarray  # position error summed over the rounds since the start, m
    error_count: np.ndarray  # rounds since the start
    start_s: np.ndarray  # when the filter started, s (NaN: never)
    nis_sum: np.ndarray
    nis_count: np.ndarray
    rejected: np.ndarray
    squared_error: np.ndarray  # (T, blocks, m), m^2, over the started filters
    nees: np.ndarray  # (T, blocks, m), over the started filters
    started: np.ndarray  # (T, m): filters started
    elapsed_s: float  # seconds this chunk took


def _block_sums(values: np.ndarray) -> np.ndarray:
    """Sums (blocks, m) of ``values`` (runs, m) over consecutive blocks of BLOCK_RUNS runs (the
    last may be short), each added up in a fixed order that does not depend on the blocks around
    it."""
    full = len(values) // BLOCK_RUNS
    tree = values[: full * BLOCK_RUNS].reshape(full, BLOCK_RUNS, *values.shape[1:])
    while tree.shape[1] > 1:
        half = tree.shape[1] // 2
        tree = tree[:, :half] + tree[:, half:]
    if full * BLOCK_RUNS == len(values):
        return tree[:, 0]
    rest = values[full * BLOCK_RUNS :]
    return np.concatenate([tree[:, 0], rest.sum(axis=0, keepdims=True)])


def _run_chunk(
    study: Study, vessels: np.ndarray, runs: range, progress: Progress | None = None
) -> _ChunkSums:
    """Runs ``runs`` of the study against static ``vessels`` (n, 2): every round's ranges, the
    filters' updates and the statistics, as array operations over the runs and targets.

    A target that the vessels within the modem range never fix (:func:`_fixable`) gets no
    filters (they would never start, and hold the others' batch in its slower start): its sums
    stay empty, as those of filters that never started."""
    fixable = _fixable(study, vessels)
    if fixable.all():
        return _track_chunk(study, vessels, runs, None, progress)
    targets = np.flatnonzero(fixable)
    sums = _track_chunk(study, vessels, runs, targets, progress)
    m = len(study.target_ids)

    def widened(values: np.ndarray, fill: float) -> np.ndarray:
        every = np.full((*values.shape[:-1], m), fill, dtype=values.dtype)
        every[..., targets] = values
        return every

    return _ChunkSums(
        error_sum=widened(sums.error_sum, 0.0),
        error_count=widened(sums.error_count, 0),
        start_s=widened(sums.start_s, np.nan),
        nis_sum=widened(sums.nis_sum, 0.0),
        nis_count=widened(sums.nis_count, 0),
        rejected=widened(sums.rejected, 0),
        squared_error=widened(sums.squared_error, 0.0),
        nees=widened(sums.nees, 0.0),
        started=widened(sums.started, 0),
        elapsed_s=sums.elapsed_s,
    )


def _fixable(study: Study, vessels: np.ndarray) -> np.ndarray:
    """Which targets (m,) the static ``vessels`` (n, 2) that hear them in some round of the
    study can fix (:func:`sim.ekf.can_multilaterate`): every one without a modem range."""
    m = len(study.target_ids)
    if study.max_range_m is None:
        return np.ones(m, dtype=bool)
    # static targets: the first round says it all
    times = study.times_s if np.any(study.velocities_en) else study.times_s[:1]
    ever = np.zeros((len(vessels), m), dtype=bool)
    for first in range(0, len(times), FIXABLE_BLOCK_STEPS):
        # the targets' positions at each round, as Study.truth computes them
        block = times[first : first + FIXABLE_BLOCK_STEPS, None, None]
        offset = (study.targets_en + study.velocities_en * block)[:, None] - vessels[:, None]
        heard = study.heard(np.sqrt(np.sum(offset * offset, axis=-1) + study.depth_m**2))
        assert heard is not None
        ever |= heard.any(axis=0)
    return np.array([can_multilaterate(vessels[ever[:, j]]) for j in range(m)])


def _track_chunk(
    study: Study,
    vessels: np.ndarray,
    runs: range,
    targets: np.ndarray | None,
    progress: Progress | None,
) -> _ChunkSums:
    """:func:`_run_chunk` for the targets of index ``targets`` (None: every one); the sums'
    target axis holds those alone."""
    clock = time.perf_counter()
    times = study.times_s
    every = slice(None) if targets is None else targets
    depth = study.depth_m[every]
    m, steps = len(depth), len(times)
    shape = (len(runs), m)
    blocks = -(-len(runs) // BLOCK_RUNS)
    ekf = BatchedRangeEkf(
        depth,
        study.noise,
        batch_shape=shape,
        process_noise=study.process_noise,
        gate_probability=study.gate_probability,
        initial_velocity_std=study.initial_velocity_std,
    )
    error_sum = np.zeros(shape)
    error_count = np.zeros(shape, dtype=np.int64)
    start_s = np.full(shape, np.nan)
    nis_sum = np.zeros(shape)
    nis_count = np.zeros(shape, dtype=np.int64)
    rejected = np.zeros(shape, dtype=np.int64)
    squared_error = np.empty((steps, blocks, m))
    nees = np.empty((steps, blocks, m))
    started_t = np.empty((steps, m), dtype=np.int64)
    # Once every filter of the chunk has started, its counts grow by one per update or round.
    updates_tracked = rounds_tracked = 0
    accepted_tracked = np.zeros(shape, dtype=np.int64)
    noise = _noise_blocks(study, len(vessels), runs)
    for first in range(0, steps, NOISE_BLOCK_STEPS):
        draws = next(noise)[..., every]  # (rounds, n, runs, m): every target's, as in any study
        block_times = times[first : first + len(draws)]
        truth = np.stack([study.truth(t)[every] for t in block_times])  # (rounds, m, 4)
        offset = truth[:, None, :, :2] - vessels[None, :, None, :]
        true_range = np.sqrt(np.sum(offset * offset, axis=-1) + depth**2)  # (rounds, n, m)
        measured = (
            true_range[:, :, None, :] + range_std(true_range, study.noise)[:, :, None, :] * draws
        )
        heard = study.heard(true_range)  # (rounds, n, m); None: every range
        every_heard: list[list[bool]] | None = None  # (rounds, n): no NaN among the ranges
        if heard is not None:
            measured = np.where(heard[:, :, None, :], measured, np.nan)  # NaN: none
            every_heard = [
                [bool(all_heard) for all_heard in row] for row in np.asarray(heard.all(axis=-1))
            ]
        for step, t in enumerate(block_times):
            k = first + step
            tracking = ekf.initialised
            for i, (vessel, ranges) in enumerate(zip(vessels, measured[step], strict=True)):
                accepted = ekf.update(float(t), vessel, ranges)
                # A filter that heard no range has no NIS (NaN) and refused nothing: the counts
                # of the filters that heard, as in the start.
                if tracking and (every_heard is None or every_heard[step][i]):
                    nis_sum += ekf.nis
                    accepted_tracked += accepted
                    updates_tracked += 1
                else:
                    counted = ~np.isnan(ekf.nis)  # the filters that had started and heard
                    nis_sum += np.where(counted, ekf.nis, 0.0)
                    nis_count += counted
                    rejected += counted & ~accepted
            state = ekf.state
            east, north = state[0] - truth[step, :, 0], state[1] - truth[step, :, 1]
            squared = east * east + north * north
            # e' P_pos^-1 e with the 2x2 position block (P00, P01, P11) inverted in closed form
            p00, p01, p11 = position_covariance(state)
            position_nees = (p11 * east * east - 2.0 * p01 * east * north + p00 * north * north) / (
                p00 * p11 - p01 * p01
            )
            if tracking:
                error_sum += np.sqrt(squared)
                rounds_tracked += 1
                started_t[k] = len(runs)
            else:
                started = ekf.started
                start_s = np.where(started & np.isnan(start_s), t, start_s)
                error_sum += np.where(started, np.sqrt(squared), 0.0)
                error_count += started
                squared = np.where(started, squared, 0.0)
                position_nees = np.where(started, position_nees, 0.0)
                started_t[k] = started.sum(axis=0)
            squared_error[k] = _block_sums(squared)
            nees[k] = _block_sums(position_nees)
        if progress is not None:
            progress(len(draws) / steps)
    return _ChunkSums(
        error_sum=error_sum,
        error_count=error_count + rounds_tracked,
        start_s=start_s,
        nis_sum=nis_sum,
        nis_count=nis_count + updates_tracked,
        rejected=rejected + (updates_tracked - accepted_tracked),
        squared_error=squared_error,
        nees=nees,
        started=started_t,
        elapsed_s=time.perf_counter() - clock,
    )


def _chunks(runs: int, count: int) -> list[range]:
    """``runs`` cut into at most ``count`` contiguous chunks of whole blocks of BLOCK_RUNS runs."""
    blocks = -(-runs // BLOCK_RUNS)
    count = max(1, min(count, blocks))
    edges = [BLOCK_RUNS * (blocks * c // count) for c in range(count + 1)]
    return [range(a, min(b, runs)) for a, b in itertools.pairwise(edges)]


@contextmanager
def _pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``workers`` more processes, forked where the platform can (no imports to repeat)."""
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else None
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method)) as pool:
        yield pool


def _worker_count(workers: int) -> int:
    if workers == -1:
        return os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"workers must be >= 1, or -1 for every core, got {workers}")
    return workers


def run_formation(
    study: Study,
    formation: Formation,
    *,
    workers: int = 1,
    progress: Progress | None = None,
) -> FormationStats:
    """Run ``study.runs`` filters per target against one formation.

    ``workers`` processes, this one among them, share the runs (-1: one per core; 1: this process
    alone); the numbers are the same for any count. ``progress`` is told the fraction done as the
    work goes on. A filter counts from the round it starts in (:class:`sim.ekf.BatchedRangeEkf`
    waits out an ambiguous first fix); each target's ``start_s_mean``/``start_s_max`` say when
    that was.
    """
    return run_formations(study, [formation], workers=workers, progress=progress)[0]


def run_formations(
    study: Study,
    formations: Sequence[Formation],
    *,
    workers: int = 1,
    progress: Progress | None = None,
) -> list[FormationStats]:
    """:func:`run_formation` for each of ``formations``, all chunks of all of them on one pool.

    ``progress`` is told the fraction of one formation done each time a part of one is.
    """
    count = _worker_count(workers)
    if count == 1:
        bounds = _bounds(study, formations)
        return [
            _stats(
                study,
                formation,
                [_run_chunk(study, formation.vessels_en, range(study.runs), progress)],
                bound,
            )
            for formation, bound in zip(formations, bounds, strict=True)
        ]
    chunks = _chunks(study.runs, count)
    tasks = [(index, runs) for index in range(len(formations)) for runs in chunks]
    done: list[dict[int, _ChunkSums]] = [{} for _ in formations]

    def finished(index: int, runs: range, sums: _ChunkSums) -> None:
        done[index][runs.start] = sums
        if progress is not None:
            progress(len(runs) / study.runs)

    # This process is one of the workers (every count-th chunk, and the CRLBs): one fork fewer,
    # and no process waits while the others compute.
    with _pool(count - 1) as pool:
        futures = {
            pool.submit(_run_chunk, study, formations[index].vessels_en, runs): (index, runs)
            for position, (index, runs) in enumerate(tasks)
            if position % count
        }
        for index, runs in tasks[::count]:
            finished(index, runs, _run_chunk(study, formations[index].vessels_en, runs))
            for future in [future for future in futures if future.done()]:
                finished(*futures.pop(future), future.result())
        bounds = _bounds(study, formations)
        for future in as_completed(futures):
            finished(*futures[future], future.result())
    return [
        _stats(study, formation, [done[index][runs.start] for runs in chunks], bounds[index])
        for index, formation in enumerate(formations)
    ]


def _bounds(study: Study, formations: Sequence[Formation]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each formation's posterior CRLB (T, m) and how many of its vessels hear each target (m,);
    formations of as many vessels CRLB_BATCH at a time, as one recursion."""
    bounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    by_size: dict[int, list[int]] = {}
    for index, formation in enumerate(formations):
        by_size.setdefault(len(formation.vessels_en), []).append(index)
    for indices in by_size.values():
        for first in range(0, len(indices), CRLB_BATCH):
            batch = indices[first : first + CRLB_BATCH]
            vessels = np.stack([formations[index].vessels_en for index in batch])
            bound, heard_by = _posterior_crlb(study, vessels)
            for index, one, hearing in zip(batch, np.moveaxis(bound, 1, 0), heard_by, strict=True):
                bounds[index] = one, hearing
    return [bounds[index] for index in range(len(formations))]


def _stats(
    study: Study,
    formation: Formation,
    chunks: list[_ChunkSums],
    bound: tuple[np.ndarray, np.ndarray],
) -> FormationStats:
    """The formation's statistics from its chunks' sums (in run order), its CRLB (T, m) and how
    many of its vessels hear each target (m,)."""
    crlb_t, heard_by = bound
    vessels = formation.vessels_en
    runs, m = study.runs, len(study.target_ids)

    def joined(name: str, axis: int = 0) -> np.ndarray:
        return np.concatenate([getattr(chunk, name) for chunk in chunks], axis=axis)

    error_sum, error_count = joined("error_sum"), joined("error_count")
    start_s = joined("start_s")
    nis_sum, nis_count = joined("nis_sum").sum(axis=0), joined("nis_count").sum(axis=0)
    rejected = joined("rejected").sum(axis=0)
    started_t = np.sum([chunk.started for chunk in chunks], axis=0)
    mse_t = _divide(joined("squared_error", axis=1).sum(axis=1), started_t)
    nees_t = _divide(joined("nees", axis=1).sum(axis=1), started_t)
    nis = _divide(nis_sum, nis_count)
    nis_per_round = runs * heard_by  # NIS values in one target's mean of a round they all hear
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
            nis_bounds=_nis_bounds(int(nis_per_round[j])),
            rejected_fraction=float(_divide(rejected[j], nis_count[j])),
            start_s_mean=float(np.mean(start_s[:, j])),
            start_s_max=float(np.max(start_s[:, j])),
            heard_by=int(heard_by[j]),
        )
        for j, target_id in enumerate(study.target_ids)
    )
    return FormationStats(
        name=formation.name,
        vessels_en=vessels,
        objective=evaluation_function(
            vessels,
            study.targets_en,
            study.depth_m,
            study.noise,
            weights=study.weights,
            max_range_m=study.max_range_m,
        ),
        # over the targets: undefined when one has no filter (its vessels never fix it)
        mean_error=(
            float(_divide(error_sum.sum(), error_count.sum()))
            if all(np.isfinite(target.mean_error) for target in per_target)
            else np.nan
        ),
        sum_error=float(sum(target.mean_error for target in per_target)),
        rmse=float(np.sqrt(np.mean(mse_t[-1]))),
        crlb_rmse=float(np.sqrt(np.mean(crlb_t[-1] ** 2))),
        nees=float(_mean_where(nees_t, counted)),
        nees_bounds=chi2_bounds(runs * m, NEES_DOF),
        nis=float(_divide(nis_sum.sum(), nis_count.sum())),
        nis_bounds=_nis_bounds(int(nis_per_round.sum())),
        per_target=per_target,
        run_mean_error=_divide(error_sum, error_count),
        times_s=study.times_s,
        rmse_t=np.sqrt(mse_t),
        crlb_t=crlb_t,
        elapsed_s=sum(chunk.elapsed_s for chunk in chunks),
    )


def _nis_bounds(samples: int) -> tuple[float, float]:
    """The 95 % bounds of a mean of ``samples`` 1-dof NIS values; NaN for none (no vessel hears)."""
    return chi2_bounds(samples, 1) if samples else (np.nan, np.nan)


def _divide(total: np.ndarray, count: np.ndarray) -> np.ndarray:
    """total / count, NaN where count is 0."""
    return np.divide(total, count, out=np.full(np.shape(total), np.nan), where=count > 0)


def _mean_where(values: np.ndarray, mask: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The mean of ``values`` where ``mask`` holds, along ``axis``; NaN where it never does."""
    return _divide(np.where(mask, values, 0.0).sum(axis=axis), np.sum(mask, axis=axis))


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
    Under a modem range, only formations whose vessels in range fix every target (as the
    planner's must observe every one): a draw that does not is drawn again, RANDOM_DRAWS times
    at most (ValueError then).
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
    refused = 0
    while len(formations) < count:
        points = rng.uniform((min_e, min_n), (max_e, max_n), size=(4 * n_vessels, 2))
        points = points[shapely.contains_xy(area, points[:, 0], points[:, 1])]
        if len(points) < n_vessels:
            continue
        if not _fixable(study, points[:n_vessels]).all():
            refused += 1
            if refused == RANDOM_DRAWS * (len(formations) + 1):
                raise ValueError(
                    f"random formations: {refused} draws of {n_vessels} vessels, and only "
                    f"{len(formations)} fix every target within max_range "
                    f"{study.max_range_m:g} m; a larger max_range, or --random-formations 0"
                )
            continue
        formations.append(Formation(f"random-{len(formations) + 1}", points[:n_vessels]))
    return formations


@dataclass(frozen=True)
class Comparison:
    """The Section 5 verdict: optimal against paper against the random formations' average, as
    mean errors and as errors summed over the targets (``*_sum_error``)."""

    optimal_mean_error: float
    paper_mean_error: float | None
    random_average_error: float
    optimal_sum_error: float
    paper_sum_error: float | None
    random_average_sum_error: float
    optimal_beats: int
    random_count: int


def compare(stats: Sequence[FormationStats]) -> Comparison | None:
    """The comparison, when the stats hold an "optimal" formation and at least one "random-*"."""
    by_name = {s.name: s for s in stats}
    random = [s for s in stats if s.name.startswith("random-")]
    if "optimal" not in by_name or not random:
        return None
    optimal, paper = by_name["optimal"], by_name.get("paper")
    random_errors = np.array([s.mean_error for s in random])
    return Comparison(
        optimal_mean_error=optimal.mean_error,
        paper_mean_error=None if paper is None else paper.mean_error,
        random_average_error=float(np.mean(random_errors)),
        optimal_sum_error=optimal.sum_error,
        paper_sum_error=None if paper is None else paper.sum_error,
        random_average_sum_error=float(np.mean([s.sum_error for s in random])),
        optimal_beats=int(np.sum(random_errors > optimal.mean_error)),
        random_count=len(random),
    )
