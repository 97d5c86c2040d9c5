"""The formation entry point: where should the surface vessels be?

:func:`optimize_formation` checks its inputs, picks the method, hands over to one private function
per method, and returns one :class:`FormationResult`, in the manner of ``scipy.optimize.minimize``.

Methods:
- ``"global"`` (default): multi-start (the present positions and random formations around the
  targets or in the area), then basin hopping (one vessel of the best formation moved at random),
  a quasi-Newton local solver on the analytic gradient from each start (L-BFGS-B; SLSQP where
  the constraints bind), the best feasible formation kept; one that leaves a target mirror
  ambiguous (vessels nearly on one line, :mod:`~mission_planner.formation.ambiguity`) only if
  every local solve does.
- ``"paper"``: the recursive algorithm of the paper's Section 3, exactly: x[t+1] = x[t] +
  mu^lambda[t] dF/dx, lambda[0] = 1, lambda[t+1] = lambda[t] + 1, stop at the first step that does
  not increase F. It ignores constraints; the result reports any violation.

Either way the vessels are then assigned to the slots so that their total travel is least.

References
----------
docs/math.md, "The paper's recursive method". Paper Section 3, eq. (11).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import OptimizeResult, minimize, minimize_scalar

from mission_planner.formation.ambiguity import mirror_ambiguous
from mission_planner.formation.assignment import assign_slots
from mission_planner.formation.constraints import (
    Constraints,
    inside_area,
    sample_in_area,
    violation,
)
from mission_planner.formation.fim import crlb_rmse
from mission_planner.formation.noise import TAPER_FRACTION, NoiseModel, information_weight
from mission_planner.formation.objective import FormationObjective
from mission_planner.formation.threads import single_blas_thread
from protocol.vocabulary import CRITERIA, METHODS, Criterion, Method

__all__ = ["FormationError", "FormationResult", "optimal_radius", "optimize_formation"]

_FEASIBILITY_TOL_M = 1e-3
_PENALTY_VALUE = (
    1e12  # what the local solver sees where F = -inf, so that its line search backs off
)


class FormationError(ValueError):
    """Inputs that do not describe a formation problem; the message names the argument."""


@dataclass(frozen=True)
class FormationResult:
    """What :func:`optimize_formation` found.

    Attributes
    ----------
    slots : (n, 2) array
        Row i is vessel i's place, ENU metres.
    objective : float
        F at ``slots`` (docs/math.md, "The criteria"; natural log, 1/sigma^2 included for the D criterion).
    start_objective : float
        F at the vessels' present positions.
    travel : (n,) array
        Straight-line distance from each vessel to its slot, metres.
    crlb_rmse : (m,) array
        sqrt(trace CRLB) of each target at ``slots``, metres.
    max_violation : float
        Largest constraint violation at ``slots``, metres (0 when feasible).
    success : bool
        True if the method converged to a feasible formation with finite F.
    message : str
        Why the method stopped.
    n_starts, n_evaluations, n_iterations : int
        Local solves, objective evaluations and iterations spent.
    elapsed_s : float
        Wall time of the call, seconds.
    start_objectives : (n_starts,) array
        The F each local solve reached (global method), for diagnostics.
    mirror_ambiguous : (m,) array of bool
        The targets that ``slots`` leave mirror ambiguous (docs/math.md, "Mirror ambiguity"):
        the vessels nearly on one line, one round of ranges hardly tells the target from its
        reflection across it. The global method returns such slots only when every local solve
        ended so.
    """

    slots: np.ndarray
    objective: float
    start_objective: float
    method: str
    criterion: str
    travel: np.ndarray
    crlb_rmse: np.ndarray
    max_violation: float
    success: bool
    message: str
    n_starts: int
    n_evaluations: int
    n_iterations: int
    elapsed_s: float
    start_objectives: np.ndarray = field(default_factory=lambda: np.empty(0))
    mirror_ambiguous: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))


@dataclass
class _Problem:
    targets: np.ndarray
    depth: np.ndarray
    noise: NoiseModel
    criterion: Criterion
    weights: np.ndarray
    full_gaussian: bool
    max_range: float | None
    constraints: Constraints
    box: tuple[np.ndarray, np.ndarray] | None = None  # (lower, upper) corner of every vessel
    objective: FormationObjective = field(init=False)
    evaluations: int = 0

    def __post_init__(self) -> None:
        self.objective = FormationObjective(
            self.targets,
            self.depth,
            self.noise,
            criterion=self.criterion,
            weights=self.weights,
            full_gaussian=self.full_gaussian,
            max_range=self.max_range,
        )

    def bounds(self, n_vessels: int) -> list[tuple[float, float]] | None:
        """The box as per-coordinate bounds of a flattened formation, or None."""
        if self.box is None:
            return None
        return list(
            zip(np.tile(self.box[0], n_vessels), np.tile(self.box[1], n_vessels), strict=True)
        )

    def value_and_grad(
        self, formation: np.ndarray, *, gradient: bool = True
    ) -> tuple[float, np.ndarray]:
        """F of ``formation`` and its gradient (without ``gradient``: F alone, the gradient's
        work skipped), counted as one evaluation."""
        self.evaluations += 1
        return self.objective(formation, gradient=gradient)

    def value(self, formation: np.ndarray) -> float:
        """F of ``formation`` (:meth:`value_and_grad` without the gradient)."""
        return self.value_and_grad(formation, gradient=False)[0]

    def mirror_ambiguous(self, formation: np.ndarray) -> np.ndarray:
        """The targets ``formation`` leaves mirror ambiguous (ambiguity.mirror_ambiguous)."""
        return mirror_ambiguous(
            formation,
            self.targets,
            self.depth,
            self.noise,
            full_gaussian=self.full_gaussian,
            max_range=self.max_range,
        )

    def negative(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad = self.value_and_grad(x.reshape(-1, 2))
        if not np.isfinite(value):
            return _PENALTY_VALUE, -grad.ravel()
        return -value, -grad.ravel()


def optimal_radius(
    depth_m: float,
    noise: NoiseModel,
    *,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> float:
    """The horizontal radius rho* at which one vessel tells most about a target at ``depth_m``.

    rho* maximises c(r) (rho / r)^2 with r = sqrt(rho^2 + d^2); for the paper's noise model this is
    the maximiser of (rho / r) / (1 + eta r) of docs/math.md, "The paper's recursive method" (56.25 m at d = 50 m). Metres; capped by
    the modem range, and 20 d when the information does not fall off with range (eta = 0).
    """
    upper = 20.0 * depth_m
    if max_range is not None:
        upper = min(upper, float(np.sqrt(max(max_range**2 - depth_m**2, 0.0))))
    if upper <= 0.0:
        return 0.0

    def negative_information(rho: float) -> float:
        r = np.hypot(rho, depth_m)
        c, _ = information_weight(
            np.array([r]), noise, full_gaussian=full_gaussian, max_range=max_range
        )
        return -float(c[0]) * (rho / r) ** 2

    found = minimize_scalar(
        negative_information, bounds=(0.0, upper), method="bounded", options={"xatol": 1e-6}
    )
    return float(found.x)


def _check_array(value: object, name: str, shape_text: str, columns: int | None) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise FormationError(f"{name} must be an array of numbers {shape_text}") from None
    if columns is not None and (array.ndim != 2 or array.shape[1] != columns):
        raise FormationError(f"{name} must have shape {shape_text}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise FormationError(f"{name} must be finite")
    return array


def optimize_formation(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray | float,
    noise: NoiseModel | None = None,
    *,
    method: Method = "global",
    criterion: Criterion = "D",
    weights: np.ndarray | None = None,
    full_gaussian: bool = False,
    max_range: float | None = None,
    area: list[list[float]] | np.ndarray | None = None,
    min_separation: float = 0.0,
    max_distance: float | None = None,
    starts: int = 16,
    hops: int | None = None,
    seed: int = 0,
    mu: float = 0.999,
    max_iter: int | None = None,
) -> FormationResult:
    """The formation of the vessels that maximises F for the targets.

    Parameters
    ----------
    vessels : (n, 2) array
        The vessels' present positions, ENU metres (n >= 2). One of the global method's starts,
        and what the slots are assigned against.
    targets : (m, 2) array
        The targets' estimated horizontal positions, ENU metres.
    depth_m : (m,) array or float
        The targets' depths, metres, > 0.
    noise : NoiseModel, optional
        Range noise; the paper's (sigma 0.1, eta 0.05, gamma 1) by default.
    method : {"global", "paper"}
        See the module docstring.
    criterion : {"D", "A", "E"}
        D-optimal (the paper's), A-optimal or E-optimal (docs/math.md, "The criteria").
    weights : (m,) array, optional
        Target weights w_j > 0; all 1 by default.
    full_gaussian : bool
        Include the information in the range-dependence of the variance (docs/math.md, "The full-Gaussian term").
    max_range : float, optional
        Acoustic modem range, metres; a vessel farther from a target tells nothing about it.
    area : (k, 2) array, optional
        Polygon the vessels must stay in (global method).
    min_separation : float
        Least distance between any two vessels, metres; 0 for none (global method).
    max_distance : float, optional
        Without an ``area``: every vessel stays within this many metres (east and north) of the
        targets' bounding box, so that no estimate or geometry sends a fleet far away. Bounds of
        the global method's local solves; the paper method's steps are clipped to it.
    starts : int
        Local solves of the global method from diverse starts: the present positions and random
        formations around the targets (or in the area).
    hops : int, optional
        Further local solves of the global method, each from the best formation so far with one
        vessel moved to a random place (basin hopping); ``starts - 1`` by default.
    seed : int
        Seed of the global method's random starts: the same seed gives the same result.
    mu : float
        The paper method's step base, 0 < mu < 1.
    max_iter : int, optional
        Iteration cap per local solve (default 2000 for global, 100000 for paper).

    Returns
    -------
    FormationResult

    Raises
    ------
    FormationError
        For inputs that do not make a formation problem, with a message naming the argument.
    """
    started = time.perf_counter()
    if noise is None:
        noise = NoiseModel()
    vessels = _check_array(vessels, "vessels", "(n, 2)", 2)
    targets = _check_array(targets, "targets", "(m, 2)", 2)
    if vessels.shape[0] < 2:
        raise FormationError(
            f"vessels: a static formation needs at least 2 vessels, got {vessels.shape[0]}: the "
            "ranges of one vessel that holds its place put a target only on a circle around it "
            "(its Fisher information has rank 1, F = -inf)"
        )
    if targets.shape[0] < 1:
        raise FormationError("targets: need at least one target")
    depth = np.broadcast_to(_check_array(depth_m, "depth_m", "(m,)", None), (targets.shape[0],))
    if np.any(depth <= 0.0):
        raise FormationError("depth_m: every target depth must be > 0 m")
    if method not in METHODS:
        raise FormationError(f"method must be one of {METHODS}, got {method!r}")
    if criterion not in CRITERIA:
        raise FormationError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if weights is None:
        w = np.ones(targets.shape[0])
    else:
        w = _check_array(weights, "weights", "(m,)", None)
        if w.shape != (targets.shape[0],) or np.any(w <= 0.0):
            raise FormationError(f"weights must be {targets.shape[0]} numbers > 0")
    if max_range is not None and not (np.isfinite(max_range) and max_range > 0.0):
        raise FormationError(f"max_range must be finite and > 0, got {max_range!r}")
    if max_distance is not None and not (np.isfinite(max_distance) and max_distance > 0.0):
        raise FormationError(f"max_distance must be finite and > 0, got {max_distance!r}")
    if not (isinstance(starts, int) and starts >= 1):
        raise FormationError(f"starts must be an integer >= 1, got {starts!r}")
    if max_iter is not None and not (isinstance(max_iter, int) and max_iter >= 1):
        raise FormationError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if hops is None:
        hops = starts - 1
    if not (isinstance(hops, int) and hops >= 0):
        raise FormationError(f"hops must be an integer >= 0, got {hops!r}")
    if not 0.0 < mu < 1.0:
        raise FormationError(f"mu must be in (0, 1), got {mu!r}")
    try:
        constraints = Constraints.build(area, min_separation)
    except ValueError as exc:
        raise FormationError(str(exc)) from None

    problem = _Problem(
        targets=targets,
        depth=np.array(depth),
        noise=noise,
        criterion=criterion,
        weights=w,
        full_gaussian=full_gaussian,
        max_range=max_range,
        constraints=constraints,
        box=None
        if area is not None or max_distance is None
        else (targets.min(axis=0) - max_distance, targets.max(axis=0) + max_distance),
    )
    start_objective = problem.value(vessels)
    with single_blas_thread():
        if method == "paper":
            formation, iterations, message, reached = _optimize_paper(
                problem, vessels, mu=mu, max_iter=100_000 if max_iter is None else max_iter
            )
            n_starts = 1
        else:
            formation, iterations, message, reached, n_starts = _optimize_global(
                problem,
                vessels,
                starts=starts,
                hops=hops,
                seed=seed,
                max_iter=2000 if max_iter is None else max_iter,
            )
    slots, travel = assign_slots(vessels, formation)
    objective = problem.value(slots)
    worst = violation(slots, constraints)
    bound = crlb_rmse(
        slots, targets, depth, noise, full_gaussian=full_gaussian, max_range=max_range
    )
    return FormationResult(
        slots=slots,
        objective=objective,
        start_objective=start_objective,
        method=method,
        criterion=criterion,
        travel=travel,
        crlb_rmse=bound,
        max_violation=worst,
        success=bool(np.isfinite(objective) and worst <= _FEASIBILITY_TOL_M),
        message=message,
        n_starts=n_starts,
        n_evaluations=problem.evaluations,
        n_iterations=iterations,
        elapsed_s=time.perf_counter() - started,
        start_objectives=reached,
        mirror_ambiguous=problem.mirror_ambiguous(slots),
    )


def _optimize_paper(
    problem: _Problem, start: np.ndarray, *, mu: float, max_iter: int
) -> tuple[np.ndarray, int, str, np.ndarray]:
    """The paper's Section 3, steps 1-6 (eq. 11)."""
    formation = start.copy()
    value, grad = problem.value_and_grad(formation)  # step 1 and 2
    if not np.isfinite(value):
        return (
            formation,
            0,
            "F is -inf at the start: the paper method cannot move",
            np.array([value]),
        )
    exponent = 1  # lambda[0] = 1
    for iteration in range(max_iter):
        candidate = formation + mu**exponent * grad  # step 3, eq. (11)
        if problem.box is not None:
            candidate = np.clip(candidate, *problem.box)
        candidate_value, candidate_grad = problem.value_and_grad(candidate)  # step 4
        if not candidate_value > value:  # step 6: stop at the first step that does not improve F
            return formation, iteration, "F stopped increasing", np.array([value])
        formation, value, grad = candidate, candidate_value, candidate_grad  # step 5
        exponent += 1  # lambda[t+1] = lambda[t] + 1
    return formation, max_iter, "iteration limit reached", np.array([value])


def _draw(
    problem: _Problem, rng: np.random.Generator, count: int, centre: np.ndarray, scale: float
) -> np.ndarray:
    """``count`` random vessel positions: in the area if there is one, else around the targets;
    with a modem range, each within it of a target drawn at random (:func:`_draw_in_range`)."""
    if problem.max_range is not None:
        return _draw_in_range(problem, rng, count)
    if problem.constraints.area is not None:
        return sample_in_area(rng, count, problem.constraints.area)
    return centre + rng.normal(0.0, scale, size=(count, 2))


_IN_RANGE_ROUNDS = 100


def _draw_in_range(problem: _Problem, rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` positions each uniform in the disc a target is heard from (slant range within
    the taper's start, docs/math.md "Modem range"), in the area if there is one.

    Starts drawn anywhere in an area or around the targets' centre are mostly where some target
    is heard by fewer than two vessels: F is -inf there and flat (the taper is 0 beyond the
    range), so that no local solve moves from them. Where the area leaves no such point, the rest
    come from the whole area.
    """
    assert problem.max_range is not None
    heard = (1.0 - TAPER_FRACTION) * problem.max_range
    reach = np.sqrt(np.maximum(heard**2 - problem.depth**2, 0.0))  # (m,) horizontal
    area = problem.constraints.area
    drawn: list[np.ndarray] = []
    have = 0
    for _ in range(_IN_RANGE_ROUNDS if area is not None else 1):
        target = rng.integers(len(problem.targets), size=count)
        radius = reach[target] * np.sqrt(rng.uniform(size=count))  # uniform in the disc
        bearing = rng.uniform(0.0, 2.0 * np.pi, size=count)
        points = problem.targets[target] + radius[:, None] * np.column_stack(
            [np.cos(bearing), np.sin(bearing)]
        )
        if area is not None:
            points = points[inside_area(points, area)]
        drawn.append(points)
        have += len(points)
        if have >= count:
            return np.concatenate(drawn)[:count]
    assert area is not None
    return np.concatenate([*drawn, sample_in_area(rng, count - have, area)])


def _spread(problem: _Problem) -> tuple[np.ndarray, float]:
    """The targets' weighted centre and a length scale for random starts around it (m)."""
    weights = problem.weights / problem.weights.sum()
    centre = weights @ problem.targets
    extent = float(np.max(np.linalg.norm(problem.targets - centre, axis=1)))
    rho = optimal_radius(
        float(np.mean(problem.depth)),
        problem.noise,
        full_gaussian=problem.full_gaussian,
        max_range=problem.max_range,
    )
    return centre, extent + 0.5 * max(rho, float(np.mean(problem.depth)))


def _optimize_global(
    problem: _Problem,
    current: np.ndarray,
    *,
    starts: int,
    hops: int,
    seed: int,
    max_iter: int,
) -> tuple[np.ndarray, int, str, np.ndarray, int]:
    """Multi-start, then basin hopping: ``starts`` local solves from the present positions and
    random formations, then ``hops`` solves from the best so far with one vessel moved at random.
    The best is the feasible one, then the one that leaves no target mirror ambiguous, then the
    one of highest F."""
    rng = np.random.default_rng(seed)
    n = current.shape[0]
    centre, scale = _spread(problem)
    scipy_constraints = problem.constraints.scipy_constraints(n)
    best: tuple[tuple[float, bool, float], np.ndarray, str] | None = None
    reached = []
    iterations = 0
    for index in range(starts + hops):
        if index == 0:
            start = current.copy()
        elif index < starts:
            start = _draw(problem, rng, n, centre, scale)
        else:
            assert best is not None
            start = best[1].copy()
            start[rng.integers(n)] = _draw(problem, rng, 1, centre, scale)[0]
        found = _local_solve(problem, start, scipy_constraints, max_iter)
        iterations += int(found.get("nit", 0))  # none when the bounds fix every variable
        formation = found.x.reshape(-1, 2)
        value = problem.value(formation)
        reached.append(value)
        excess = max(violation(formation, problem.constraints) - _FEASIBILITY_TOL_M, 0.0)
        ambiguous = bool(problem.mirror_ambiguous(formation).any())
        key = (excess, ambiguous, -value if np.isfinite(value) else np.inf)
        if best is None or key < best[0]:
            best = (key, formation, str(found.message))
    assert best is not None
    return best[1], iterations, best[2], np.array(reached), len(reached)


def _local_solve(
    problem: _Problem, start: np.ndarray, scipy_constraints: list, max_iter: int
) -> OptimizeResult:
    """Quasi-Newton ascent of F from ``start``: L-BFGS-B; with constraints, SLSQP unless the
    unconstrained ascent already ends feasible (an interior maximum is a constrained one too)."""
    bounds = problem.bounds(start.shape[0])
    # ftol 1e-10 and gtol 1e-6 (were 1e-14 and 1e-9): 13 % fewer evaluations, F within 1e-9 of
    # the tighter solves' on 18 formations of 3-20 vessels and 3-200 targets.
    free = minimize(
        problem.negative,
        start.ravel(),
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"maxiter": max_iter, "ftol": 1e-10, "gtol": 1e-6, "maxcor": 20},
    )
    # A feasible end at F = -inf (the penalty: no target heard) is kept too: SLSQP from the same
    # flat start would not move either.
    if (
        not scipy_constraints
        or violation(free.x.reshape(-1, 2), problem.constraints) <= _FEASIBILITY_TOL_M
    ):
        return free
    constrained = minimize(
        problem.negative,
        start.ravel(),
        jac=True,
        method="SLSQP",
        bounds=bounds,
        constraints=scipy_constraints,
        options={"maxiter": max_iter, "ftol": 1e-12},
    )
    constrained.nit = constrained.get("nit", 0) + free.get("nit", 0)
    return constrained
