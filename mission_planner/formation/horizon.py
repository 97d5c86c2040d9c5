"""The horizon entry point: where should each vessel go over the next minutes?

:func:`optimize_horizon` plans every vessel's positions at the next K steps (``step_s`` apart over
``horizon_s``) so that the tracker's information about the moving targets, the posterior CRLB
recursion of :mod:`~mission_planner.formation.pcrlb`, is greatest over the horizon; within each
vessel's speed (and turn rate) per step, inside the area, the vessels at least ``min_separation``
apart (:class:`~mission_planner.formation.paths.PathLimits`). It checks its inputs, predicts the
targets, builds a start, hands over to one local solver (SLSQP on the exact gradient) and returns
one :class:`HorizonResult`, in the manner of ``scipy.optimize.minimize`` and
:func:`~mission_planner.formation.optimize.optimize_formation`.

Starts:
- warm (``warm_start``, the previous plan): its paths moved on by the time since it was made
  (one step by default), the last leg continued to fill the end of the horizon;
- cold: the static optimal formation (:func:`optimize_formation`) for the targets' positions in
  the middle of the horizon, carried along with their mean velocity, each vessel heading for its
  slot at its top speed; one vessel alone circles the targets at the radius of most information
  (a static single range is unobservable in the plane, a moving one is not).

References
----------
docs/math.md, "The horizon objective", "The horizon constraints", "The horizon solver".
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.optimize import OptimizeResult, minimize

from mission_planner.formation.constraints import Constraints
from mission_planner.formation.noise import NoiseModel
from mission_planner.formation.optimize import (
    FormationError,
    _check_array,
    optimal_radius,
    optimize_formation,
)
from mission_planner.formation.paths import PathLimits
from mission_planner.formation.pcrlb import (
    horizon_objective_and_gradient,
    position_bounds,
    predict_states,
)
from mission_planner.formation.threads import single_blas_thread
from protocol.vocabulary import CRITERIA, Criterion

__all__ = [
    "DEFAULT_VELOCITY_STD",
    "GRADIENTS",
    "HorizonResult",
    "SolveStoppedError",
    "optimize_horizon",
    "shift_paths",
]

Gradient = Literal["adjoint", "finite-difference"]
GRADIENTS: tuple[str, ...] = ("adjoint", "finite-difference")

DEFAULT_VELOCITY_STD = 2.0
"""The velocity prior (m/s, per axis) of a target whose estimate has no velocity: broad against
AUVs at 1-2 m/s."""

_FEASIBILITY_TOL_M = 1e-3
_PENALTY_VALUE = 1e12  # what SLSQP sees where Phi = -inf, so that its line search backs off
_COLD_STARTS = 4  # starts of the static formation solve behind a cold start
_SCREEN_MARGIN_STEPS = (
    2.0  # placement rows given to SLSQP: within this many steps' reach of binding
)
_SCREEN_ROUNDS = 4


class SolveStoppedError(Exception):
    """A solve ended by its caller's ``should_stop`` before it had a plan."""


@dataclass(frozen=True)
class HorizonResult:
    """What :func:`optimize_horizon` planned.

    Attributes
    ----------
    paths : (n, K + 1, 2) array
        Vessel i's planned positions at ``times_s``, ENU metres; ``paths[:, 0]`` is where the
        vessels are now.
    times_s : (K + 1,) array
        0, step_s, ..., horizon_s: seconds after the plan's start (the time of the vessel
        positions and of the target states after ``estimate_age_s``).
    target_tracks : (m, K + 1, 2) array
        The targets' predicted positions at ``times_s``, ENU metres.
    objective : float
        Phi of the plan (docs/math.md, "The horizon objective").
    start_objective : float
        Phi if every vessel held its present position over the horizon.
    pcrlb_rmse : (m, K + 1) array
        sqrt(trace) of each target's posterior CRLB position block at ``times_s``, metres
        (column 0: the present estimate).
    criterion : str
        "D", "A" or "E".
    max_violation : float
        Largest violation of the speed, area and separation limits, metres (0 when feasible).
    max_turn_deg : float
        Largest heading change into one leg, degrees (against ``max_turn_rate * step_s``).
    success : bool
        True if the solver converged to a feasible plan with finite Phi.
    message : str
        Why the solver stopped.
    warm_started : bool
        True if the first start was the previous plan (or ``initial_paths``).
    n_evaluations, n_iterations : int
        Objective evaluations and solver iterations spent.
    elapsed_s : float
        Wall time of the call, seconds.
    """

    paths: np.ndarray
    times_s: np.ndarray
    target_tracks: np.ndarray
    objective: float
    start_objective: float
    pcrlb_rmse: np.ndarray
    criterion: str
    max_violation: float
    max_turn_deg: float
    success: bool
    message: str
    warm_started: bool
    n_evaluations: int
    n_iterations: int
    elapsed_s: float

    @property
    def step_s(self) -> float:
        """The time between plan steps, seconds."""
        return float(self.times_s[1] - self.times_s[0])

    @property
    def leg_speeds(self) -> np.ndarray:
        """(n, K): each vessel's speed along each leg of its path, m/s."""
        return np.linalg.norm(np.diff(self.paths, axis=1), axis=-1) / self.step_s


@dataclass
class _Problem:
    start: np.ndarray  # (n, 2)
    tracks: np.ndarray  # (K + 1, m, 2)
    depth: np.ndarray
    covariance: np.ndarray  # (m, 4, 4)
    noise: NoiseModel
    options: dict[str, Any]
    scale: float = 1.0
    length_m: float = 1.0
    evaluations: int = 0

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.tracks.shape[0] - 1, self.start.shape[0], 2

    def value_and_grad(self, paths: np.ndarray, gradient: bool = True) -> tuple[float, np.ndarray]:
        self.evaluations += 1
        return horizon_objective_and_gradient(
            paths,
            self.tracks,
            self.depth,
            self.covariance,
            self.noise,
            gradient=gradient,
            **self.options,
        )

    def negative_value(self, x: np.ndarray) -> float:
        """-Phi / scale alone (for finite differences)."""
        return self.negative(x, gradient=False)[0]

    def negative(self, x: np.ndarray, gradient: bool = True) -> tuple[float, np.ndarray]:
        """-Phi / scale and its gradient at x = paths.ravel() / length_m."""
        value, grad = self.value_and_grad(x.reshape(self.shape) * self.length_m, gradient)
        grad = grad.ravel() * (self.length_m / self.scale)
        if not np.isfinite(value):
            return _PENALTY_VALUE, -grad
        return -value / self.scale, -grad


def _check_positive(value: float | None, name: str, *, allow_zero: bool = False) -> None:
    if value is None:
        return
    if not np.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise FormationError(f"{name} must be finite and {bound}, got {value!r}")


def _per_vessel(value: object, name: str, n: int) -> np.ndarray:
    array = _check_array(value, name, "(n,)", None)
    if array.size not in (1, n) or array.ndim > 1:
        raise FormationError(f"{name} must be one number or {n}, one per vessel")
    return np.broadcast_to(array.reshape(-1), (n,)).astype(float)


def _target_states(
    targets: object, covariance: object, velocity_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """(states (m, 4), covariance (m, 4, 4)) from (m, 2) or (m, 4) targets and (m, 2, 2) or
    (m, 4, 4) covariances: no velocity means 0 m/s; no velocity covariance the broad prior."""
    states = _check_array(targets, "targets", "(m, 2) or (m, 4)", None)
    if states.ndim != 2 or states.shape[1] not in (2, 4) or states.shape[0] < 1:
        raise FormationError(f"targets must have shape (m, 2) or (m, 4), got {states.shape}")
    m = states.shape[0]
    cov = _check_array(covariance, "covariance", "(m, 2, 2) or (m, 4, 4)", None)
    if cov.shape not in ((m, 2, 2), (m, 4, 4)):
        raise FormationError(
            f"covariance must have shape ({m}, 2, 2) or ({m}, 4, 4), got {cov.shape}"
        )
    state_dim, cov_dim = int(states.shape[1]), int(cov.shape[1])
    if state_dim == 2 and cov_dim == 4:
        raise FormationError("covariance is (m, 4, 4) but targets have no velocity: give (m, 4)")
    if not np.allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-9, atol=0.0):
        raise FormationError("covariance must be symmetric")
    if state_dim == 2:
        states = np.concatenate([states, np.zeros((m, 2))], axis=1)
    if cov_dim == 2:
        full = np.zeros((m, 4, 4))
        full[:, :2, :2] = cov
        full[:, 2:, 2:] = velocity_std**2 * np.eye(2)
        cov = full
    if np.any(np.linalg.eigvalsh(cov)[:, 0] <= 0.0):
        raise FormationError(
            "covariance must be positive definite (its inverse starts the PCRLB recursion)"
        )
    return states, 0.5 * (cov + np.swapaxes(cov, -1, -2))


def optimize_horizon(
    vessels: np.ndarray,
    targets: np.ndarray,
    covariance: np.ndarray,
    depth_m: np.ndarray | float,
    noise: NoiseModel | None = None,
    *,
    max_speed: np.ndarray | float = 2.0,
    max_turn_rate: np.ndarray | float | None = None,
    heading_deg: np.ndarray | float | None = None,
    horizon_s: float = 120.0,
    step_s: float = 10.0,
    process_noise: float = 1e-4,
    velocity_std: float = DEFAULT_VELOCITY_STD,
    estimate_age_s: np.ndarray | float = 0.0,
    ranges_per_step: float = 1.0,
    criterion: Criterion = "D",
    weights: np.ndarray | None = None,
    full_gaussian: bool = False,
    max_range: float | None = None,
    area: list[list[float]] | np.ndarray | None = None,
    min_separation: float = 0.0,
    warm_start: HorizonResult | None = None,
    warm_start_age_s: float | None = None,
    initial_paths: np.ndarray | None = None,
    starts: int = 1,
    max_iter: int = 200,
    tol: float = 1e-8,
    seed: int = 0,
    gradient: Gradient = "adjoint",
    should_stop: Callable[[], bool] | None = None,
) -> HorizonResult:
    """The vessels' paths over the horizon that maximise the targets' information (Phi).

    Parameters
    ----------
    vessels : (n, 2) array
        The vessels' present positions, ENU metres (n >= 1).
    targets : (m, 2) or (m, 4) array
        The targets' estimates, ENU metres [east, north] or [east, north, ve, vn] (m/s); without
        a velocity a target is taken at 0 m/s with the prior ``velocity_std``.
    covariance : (m, 2, 2) or (m, 4, 4) array
        The estimates' covariances, m^2 (and m^2/s, m^2/s^2), positive definite; a 2x2 gets the
        velocity prior ``velocity_std``^2 I.
    depth_m : (m,) array or float
        The targets' depths, metres, > 0.
    noise : NoiseModel, optional
        Range noise; the paper's (sigma 0.1, eta 0.05, gamma 1) by default.
    max_speed : (n,) array or float
        Each vessel's top speed, m/s.
    max_turn_rate : (n,) array or float, optional
        Each vessel's turn rate, deg/s; a constraint where ``max_turn_rate * step_s`` < 180 degrees.
    heading_deg : (n,) array or float, optional
        The vessels' present headings, degrees clockwise from north: the turn rate then binds the
        first leg too.
    horizon_s, step_s : float
        The plan's length and step, seconds; ``horizon_s`` a multiple of ``step_s``.
    process_noise : float
        The tracker's white-acceleration density q, m^2/s^3.
    velocity_std : float
        The velocity prior for estimates without one, m/s per axis.
    estimate_age_s : (m,) array or float
        How old each estimate is at the plan's start, seconds >= 0: it is predicted forward first.
    ranges_per_step : float
        Ranges each vessel gets from each target per step (``step_s`` over the ping interval); all
        taken at the step's planned positions. 1: the recursion of docs/math.md as written.
    criterion : {"D", "A", "E"}
        Of each target's position information at each step (docs/math.md, "The criteria").
    weights : (m,) array, optional
        Target weights w_j > 0; all 1 by default.
    full_gaussian : bool
        Include the information in the range-dependence of the variance.
    max_range : float, optional
        Acoustic modem range, metres; information fades to 0 there (docs/math.md, "Modem range").
    area : (k, 2) array, optional
        Polygon the planned positions must stay in.
    min_separation : float
        Least distance between any two vessels at every step, metres; 0 for none.
    warm_start : HorizonResult, optional
        The previous plan: the start is its paths moved on by ``warm_start_age_s``.
    warm_start_age_s : float, optional
        Seconds since ``warm_start`` was planned; one of its steps by default.
    initial_paths : (n, K, 2) array, optional
        A start of your own instead: every vessel's positions at steps 1..K, ENU metres.
    starts : int
        Local solves: from the warm start or ``initial_paths`` (if given), the cold start, then from the best plan so
        far with every path moved by a random walk (basin hopping); the best feasible plan is kept.
    max_iter : int
        Iteration cap of each local solve.
    tol : float
        The solver's tolerance on Phi, relative to its size (1e-8: plans to about 0.1 m).
    seed : int
        Seed of the cold start's static formation solve and of the hops.
    gradient : {"adjoint", "finite-difference"}
        The exact gradient (default), or scipy's 2-point differences of Phi (for checks and
        benchmarks: about 2nK + 1 times the work per iteration).
    should_stop : callable, optional
        Asked before each evaluation of Phi; once it returns True the solve ends with
        :class:`SolveStoppedError` (a solve of ten vessels takes seconds: a planner shutting down does
        not wait for it).

    Returns
    -------
    HorizonResult

    Raises
    ------
    FormationError
        For inputs that do not make a horizon problem, with a message naming the argument.
    SolveStoppedError
        When ``should_stop`` returned True.
    """
    started = time.perf_counter()
    if noise is None:
        noise = NoiseModel()
    start = _check_array(vessels, "vessels", "(n, 2)", 2)
    n = start.shape[0]
    if n < 1:
        raise FormationError("vessels: need at least one vessel")
    for value, name in (
        (horizon_s, "horizon_s"),
        (step_s, "step_s"),
        (velocity_std, "velocity_std"),
    ):
        _check_positive(value, name)
    _check_positive(process_noise, "process_noise", allow_zero=True)
    _check_positive(ranges_per_step, "ranges_per_step")
    _check_positive(max_range, "max_range")
    _check_positive(tol, "tol")
    steps = round(horizon_s / step_s)
    if steps < 1 or not np.isclose(steps * step_s, horizon_s, rtol=1e-9, atol=0.0):
        raise FormationError(
            f"horizon_s must be a whole number of steps of step_s, got {horizon_s!r} and {step_s!r}"
        )
    if criterion not in CRITERIA:
        raise FormationError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if not (isinstance(starts, int) and starts >= 1):
        raise FormationError(f"starts must be an integer >= 1, got {starts!r}")
    if gradient not in GRADIENTS:
        raise FormationError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    if not (isinstance(max_iter, int) and max_iter >= 1):
        raise FormationError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    speed = _per_vessel(max_speed, "max_speed", n)
    if np.any(speed <= 0.0):
        raise FormationError("max_speed must be > 0 m/s for every vessel")
    turn = None if max_turn_rate is None else _per_vessel(max_turn_rate, "max_turn_rate", n)
    if turn is not None and np.any(turn <= 0.0):
        raise FormationError("max_turn_rate must be > 0 deg/s for every vessel")
    heading = None if heading_deg is None else _per_vessel(heading_deg, "heading_deg", n)
    states, cov = _target_states(targets, covariance, velocity_std)
    m = states.shape[0]
    depth = np.broadcast_to(_check_array(depth_m, "depth_m", "(m,)", None), (m,)).astype(float)
    if np.any(depth <= 0.0):
        raise FormationError("depth_m: every target depth must be > 0 m")
    age = np.broadcast_to(_check_array(estimate_age_s, "estimate_age_s", "(m,)", None), (m,))
    if np.any(age < 0.0):
        raise FormationError(
            "estimate_age_s must be >= 0 s (estimates are not predicted backwards)"
        )
    if weights is None:
        w = np.ones(m)
    else:
        w = _check_array(weights, "weights", "(m,)", None)
        if w.shape != (m,) or np.any(w <= 0.0):
            raise FormationError(f"weights must be {m} numbers > 0")
    try:
        constraints = Constraints.build(area, min_separation)
    except ValueError as exc:
        raise FormationError(str(exc)) from None
    limits = PathLimits(speed, turn, heading, float(step_s), constraints)

    states, cov = predict_states(states, cov, age, process_noise)
    times = step_s * np.arange(steps + 1)
    tracks = states[None, :, :2] + times[:, None, None] * states[None, :, 2:]
    options = {
        "step_s": float(step_s),
        "process_noise": float(process_noise),
        "criterion": criterion,
        "weights": w,
        "full_gaussian": full_gaussian,
        "max_range": max_range,
        "ranges_per_step": float(ranges_per_step),
    }
    problem = _Problem(start, tracks, depth, cov, noise, options)
    hold = np.broadcast_to(start, (steps, n, 2))
    start_objective = problem.value_and_grad(hold, gradient=False)[0]
    first_guess = None
    if warm_start is not None and initial_paths is not None:
        raise FormationError("give warm_start or initial_paths, not both")
    if warm_start is not None:
        age_s = warm_start.step_s if warm_start_age_s is None else warm_start_age_s
        _check_positive(age_s, "warm_start_age_s", allow_zero=True)
        first_guess = _shifted(warm_start, times + age_s, n)
    elif initial_paths is not None:
        given = _check_array(initial_paths, "initial_paths", f"({n}, {steps}, 2)", None)
        if given.shape != (n, steps, 2):
            raise FormationError(
                f"initial_paths must have shape ({n}, {steps}, 2), got {given.shape}"
            )
        first_guess = np.swapaxes(given, 0, 1)
    rng = np.random.default_rng(seed)
    best: tuple[tuple[float, float], np.ndarray, OptimizeResult] | None = None
    iterations = 0
    with single_blas_thread():
        for index in range(starts):
            if index == 0 and first_guess is not None:
                guess = _within_reach(start, first_guess, limits.reach_m)
            else:
                if index == int(first_guess is not None):
                    goal = _cold_start(problem, limits, w, area, min_separation, seed)
                else:
                    assert best is not None
                    goal = _hop(best[1], limits.reach_m, rng)
                # Walked at 90 % of top speed, so that the speed rows do not all start active.
                guess = _within_reach(start, goal, 0.9 * limits.reach_m)
            found_paths, found = _solve(
                problem,
                guess,
                limits,
                max_iter=max_iter,
                tol=tol,
                gradient=gradient,
                should_stop=should_stop,
            )
            iterations += int(found.get("nit", 0))
            value = problem.value_and_grad(found_paths, gradient=False)[0]
            excess = max(limits.violation(start, found_paths) - _FEASIBILITY_TOL_M, 0.0)
            key = (excess, -value if np.isfinite(value) else np.inf)
            if best is None or key < best[0]:
                best = (key, found_paths, found)
    assert best is not None
    planned = best[1]
    objective = problem.value_and_grad(planned, gradient=False)[0]
    worst = limits.violation(start, planned)
    turns = limits.turns_deg(start, planned)
    bound = position_bounds(
        planned,
        tracks,
        depth,
        cov,
        noise,
        step_s=float(step_s),
        process_noise=float(process_noise),
        full_gaussian=full_gaussian,
        max_range=max_range,
        ranges_per_step=float(ranges_per_step),
    )
    paths = np.concatenate([start[:, None, :], np.swapaxes(planned, 0, 1)], axis=1)
    return HorizonResult(
        paths=paths,
        times_s=times,
        target_tracks=np.swapaxes(tracks, 0, 1).copy(),
        objective=objective,
        start_objective=start_objective,
        pcrlb_rmse=bound.rmse.T.copy(),
        criterion=criterion,
        max_violation=worst,
        max_turn_deg=float(np.max(turns, initial=0.0)),
        success=bool(best[2].success and np.isfinite(objective) and worst <= _FEASIBILITY_TOL_M),
        message=str(best[2].message),
        warm_started=first_guess is not None,
        n_evaluations=problem.evaluations,
        n_iterations=iterations,
        elapsed_s=time.perf_counter() - started,
    )


def _solve(
    problem: _Problem,
    guess: np.ndarray,
    limits: PathLimits,
    *,
    max_iter: int,
    tol: float,
    gradient: Gradient,
    should_stop: Callable[[], bool] | None,
) -> tuple[np.ndarray, OptimizeResult]:
    """SLSQP from ``guess`` (K, n, 2) in scaled variables, the placement rows screened.

    The objective is divided by its size at the guess, the positions by the length over which its
    curvature is about 1 (so that SLSQP's first quasi-Newton model, the identity, fits it). Only
    the area and separation rows within ``_SCREEN_MARGIN_STEPS`` steps' reach of binding at the
    guess are given to SLSQP (its subproblem grows with the rows); rows that the answer violates
    are added and the solve continues from there, at most ``_SCREEN_ROUNDS`` times.
    """
    steps, n, _ = problem.shape
    start = problem.start
    value, _ = problem.value_and_grad(guess, gradient=False)
    problem.scale = max(
        steps * float(problem.options["weights"].sum()), abs(value) if np.isfinite(value) else 0.0
    )
    problem.length_m = _curvature_length(problem, guess, limits.reach_m)
    motion = _scaled(limits.motion_constraints(start, steps), problem.length_m)
    placement = _scaled(limits.placement_constraints(start, steps), problem.length_m)
    margin = _SCREEN_MARGIN_STEPS * float(np.max(limits.reach_m))
    y = guess.ravel() / problem.length_m
    chosen = [c["fun"](y) < margin for c in placement]
    iterations = 0
    fun: Callable[[np.ndarray], Any] = problem.negative
    jac: Any = True  # with fun: scipy's overloads tie what jac may be to what fun returns
    if gradient == "finite-difference":
        fun, jac = problem.negative_value, "2-point"
    if should_stop is not None:
        fun = _stoppable(fun, should_stop)
    for _ in range(_SCREEN_ROUNDS):
        # Any: scipy's stubs type constraints as TypedDicts, ours are built as plain dicts.
        constraints: list[Any] = motion + [
            _rows(c, rows) for c, rows in zip(placement, chosen, strict=True) if rows.any()
        ]
        found = minimize(
            fun,
            y,
            jac=jac,
            method="SLSQP",
            constraints=constraints,
            options={"maxiter": max_iter, "ftol": tol},
        )
        iterations += int(found.get("nit", 0))
        y = found.x
        violated = [c["fun"](y) < -_FEASIBILITY_TOL_M for c in placement]
        if not any(v.any() for v in violated):
            break
        chosen = [rows | (c["fun"](y) < margin) for c, rows in zip(placement, chosen, strict=True)]
    found.nit = iterations
    return y.reshape(steps, n, 2) * problem.length_m, found


def _stoppable(
    fun: Callable[[np.ndarray], Any], should_stop: Callable[[], bool]
) -> Callable[[np.ndarray], Any]:
    """``fun``, raising :class:`SolveStoppedError` instead once ``should_stop()`` is True (out of
    SLSQP too: scipy does not catch what the objective raises)."""

    def checked(y: np.ndarray) -> Any:
        if should_stop():
            raise SolveStoppedError("the solve was stopped by its caller")
        return fun(y)

    return checked


def _rows(constraint: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """The constraint restricted to the rows where ``rows`` (bool) holds."""
    return {
        "type": constraint["type"],
        "fun": lambda y: constraint["fun"](y)[rows],
        "jac": lambda y: constraint["jac"](y)[rows],
    }


def _curvature_length(problem: _Problem, guess: np.ndarray, reach_m: np.ndarray) -> float:
    """The length (m) over which -Phi / scale bends by about 1: 1 / sqrt(|d' H d|) along a random
    +-1 unit direction d (Hutchinson's estimate of trace(H) / size), H by a gradient difference
    over one metre; the largest reach when the curvature there is nil."""
    x = guess.ravel()
    direction = np.random.default_rng(0).choice([-1.0, 1.0], size=x.size) / np.sqrt(x.size)
    problem.length_m = 1.0
    _, before = problem.negative(x)
    _, after = problem.negative(x + direction)
    curvature = abs(float(direction @ (after - before)))
    if not np.isfinite(curvature) or curvature <= 0.0:
        return float(np.max(reach_m))
    return 1.0 / np.sqrt(curvature)


def _scaled(constraints: list[dict[str, Any]], length_m: float) -> list[dict[str, Any]]:
    """Constraints on x as constraints on y = x / ``length_m``."""
    return [
        {
            "type": c["type"],
            "fun": lambda y, fun=c["fun"]: fun(y * length_m),
            "jac": lambda y, jac=c["jac"]: jac(y * length_m) * length_m,
        }
        for c in constraints
    ]


def shift_paths(paths: np.ndarray, times_s: np.ndarray, at_s: np.ndarray) -> np.ndarray:
    """Where a plan of ``paths`` (n, K + 1, 2), planned at ``times_s`` (K + 1,), puts each vessel
    at ``at_s`` (k,), in the plan's own time: (k, n, 2), interpolated along the paths, the last leg
    continued beyond their end. A previous plan moved on by its age: the next plan's warm start.
    """
    paths = np.asarray(paths, dtype=float)
    times = np.asarray(times_s, dtype=float)
    at = np.asarray(at_s, dtype=float)
    last_velocity = (paths[:, -1] - paths[:, -2]) / (times[-1] - times[-2])
    positions = np.empty((len(at), paths.shape[0], 2))
    for k, t in enumerate(at):
        if t >= times[-1]:
            positions[k] = paths[:, -1] + (t - times[-1]) * last_velocity
        else:
            index = max(int(np.searchsorted(times, t, side="right")) - 1, 0)
            fraction = (t - times[index]) / (times[index + 1] - times[index])
            positions[k] = (1.0 - fraction) * paths[:, index] + fraction * paths[:, index + 1]
    return positions


def _shifted(previous: HorizonResult, at_s: np.ndarray, n: int) -> np.ndarray:
    """The previous plan's positions at ``at_s`` (K + 1,) of its own time, (K, n, 2) for k >= 1."""
    if previous.paths.shape[0] != n:
        raise FormationError(
            f"warm_start plans {previous.paths.shape[0]} vessels, but there are {n}"
        )
    return shift_paths(previous.paths, previous.times_s, at_s[1:])


def _hop(paths: np.ndarray, reach_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``paths`` (K, n, 2) each moved by a random walk of steps of half a reach (per axis std)."""
    walk = np.cumsum(rng.normal(0.0, 0.5, size=paths.shape), axis=0) * reach_m[None, :, None]
    return paths + walk


def _within_reach(start: np.ndarray, guess: np.ndarray, reach_m: np.ndarray) -> np.ndarray:
    """``guess`` (K, n, 2) walked from ``start`` with every leg cut to the vessel's reach."""
    walked = np.empty_like(guess)
    here = start
    for k in range(guess.shape[0]):
        here = _step_towards(here, guess[k], reach_m)
        walked[k] = here
    return walked


def _step_towards(here: np.ndarray, goal: np.ndarray, reach_m: np.ndarray) -> np.ndarray:
    delta = goal - here
    length = np.linalg.norm(delta, axis=-1)
    fraction = np.minimum(1.0, reach_m / np.where(length > 0.0, length, 1.0))
    return here + fraction[:, None] * delta


def _cold_start(
    problem: _Problem,
    limits: PathLimits,
    weights: np.ndarray,
    area: list[list[float]] | np.ndarray | None,
    min_separation: float,
    seed: int,
) -> np.ndarray:
    """Head for the static optimal formation carried with the targets; one vessel: circle them."""
    steps, n, _ = problem.shape
    middle = steps // 2
    centre = np.einsum("j,kjc->kc", weights / weights.sum(), problem.tracks)  # (K + 1, 2)
    if n == 1:
        radius = optimal_radius(
            float(np.mean(problem.depth)),
            problem.noise,
            full_gaussian=bool(problem.options["full_gaussian"]),
            max_range=problem.options["max_range"],
        )
        offset = problem.start[0] - centre[0]
        # Round the circle at 80 % of top speed, so that the vessel can keep up with the targets.
        rate = 0.8 * limits.reach_m[0] / max(radius, 1e-9)
        angles = np.arctan2(offset[0], offset[1]) + rate * np.arange(1, steps + 1)
        ring = radius * np.stack([np.sin(angles), np.cos(angles)], axis=-1)
        return (centre[1:] + ring)[:, None, :]
    formation = optimize_formation(
        problem.start,
        problem.tracks[middle],
        problem.depth,
        problem.noise,
        criterion=problem.options["criterion"],
        weights=weights,
        full_gaussian=bool(problem.options["full_gaussian"]),
        max_range=problem.options["max_range"],
        area=area,
        min_separation=min_separation,
        starts=_COLD_STARTS,
        hops=_COLD_STARTS,
        seed=seed,
    )
    return formation.slots[None, :, :] + (centre[1:] - centre[middle])[:, None, :]
