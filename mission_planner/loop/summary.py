"""The closed loop's outcome: F, the EKF error and the CRLB before and after the re-placement;
the EKF error over the daemon's whole run and, in horizon mode, how far each vessel was off its
path."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mission_planner.formation import crlb_rmse, evaluate
from mission_planner.loop.processes import DemoError
from mission_planner.loop.recorder import DemoRecorder
from mission_planner.plan import objective_options
from mission_planner.service.guided import path_position
from protocol.messages import FormationPlan, PlannerStatus
from protocol.scenario import Scenario

__all__ = ["DemoSummary", "off_path", "summarise"]


@dataclass(frozen=True)
class DemoSummary:
    """The outcome of a closed-loop run (see :func:`summarise`)."""

    objective_before: float
    objective_after: float
    error_before: float
    error_after: float
    crlb_before: float
    crlb_after: float
    replans: int
    uploads: int
    elapsed_s: float
    per_target: dict[str, dict[str, float]]
    formation_before: dict[str, tuple[float, float]]
    formation_after: dict[str, tuple[float, float]]
    slots: dict[str, tuple[float, float]]
    settled: bool
    window_before: tuple[float, float]
    window_after: tuple[float, float]
    mode: str = "static"
    run_error: float = float("nan")
    run_max_error: float = float("nan")
    off_path_m: dict[str, dict[str, float]] = field(default_factory=dict)

    def undefined_reasons(self) -> dict[str, str]:
        """Why a value of :meth:`to_json` can be undefined (protocol.jsonout writes it as null
        with the reason beside it)."""
        singular = "F = -inf: the vessels' ranges do not fix every target (singular information)"
        return {
            "objective_before": singular,
            "objective_after": singular,
            "crlb_before": singular,
            "crlb_after": singular,
            "error_before": "no estimate with its truth in the window before the re-placement, "
            f"{self.window_before[0]:g}-{self.window_before[1]:g} s",
            "error_after": "no estimate with its truth in the last window of the run, "
            f"{self.window_after[0]:g}-{self.window_after[1]:g} s",
            "run_error": "no estimate with its truth while the daemon ran",
            "run_max_error": "no estimate with its truth while the daemon ran",
        }

    def to_json(self) -> dict[str, object]:
        """The JSON object of `mission-planner demo --json` (non-finite values still in)."""
        return {
            "window_before": list(self.window_before),
            "window_after": list(self.window_after),
            "objective_before": self.objective_before,
            "objective_after": self.objective_after,
            "error_before": self.error_before,
            "error_after": self.error_after,
            "crlb_before": self.crlb_before,
            "crlb_after": self.crlb_after,
            "replans": self.replans,
            "uploads": self.uploads,
            "elapsed_s": self.elapsed_s,
            "settled": self.settled,
            "per_target": self.per_target,
            "formation_before": {k: list(v) for k, v in self.formation_before.items()},
            "formation_after": {k: list(v) for k, v in self.formation_after.items()},
            "slots": {k: list(v) for k, v in self.slots.items()},
            "mode": self.mode,
            "window_run": [self.window_before[1], self.window_after[1]],
            "run_error": self.run_error,
            "run_max_error": self.run_max_error,
            # a static plan has no paths to be off: the key is horizon mode's (README)
            **({"off_path_m": self.off_path_m} if self.mode == "horizon" else {}),
        }


def _position(recorder: DemoRecorder, vessel: str, at_s: float) -> tuple[float, float]:
    position = recorder.position(vessel, at_s)
    assert position is not None  # checked in summarise: every vessel was heard
    return position


def off_path(
    tracks: dict[str, list[tuple[float, float, float]]], plans: list[FormationPlan]
) -> dict[str, dict[str, float]]:
    """How far each vessel's true track was from where its path put it (the newest horizon plan
    made at or before each sample, :func:`~mission_planner.service.guided.path_position`).

    ``mean`` and ``max`` (m) from the first re-plan on; ``start_max``, the largest on the first
    path, which the vessel begins from rest once it is in GUIDED (reaching speed takes it some
    seconds, and engaging GUIDED a few messages each way). Vessels never on a path are left out.
    """
    horizon = sorted((p for p in plans if p.paths is not None), key=lambda p: p.time)
    times = np.array([plan.time for plan in horizon])
    result = {}
    for vessel, track in tracks.items():
        start: list[float] = []
        under_way: list[float] = []
        for t, east, north in track:
            index = int(np.searchsorted(times, t, side="right")) - 1
            if index < 0:
                continue
            plan = horizon[index]
            path = next((p for p in plan.paths or [] if p.vessel == vessel), None)
            if path is None:
                continue
            due_east, due_north = path_position(path, t - plan.time)
            distance = float(np.hypot(east - due_east, north - due_north))
            (start if index == 0 else under_way).append(distance)
        if under_way:
            result[vessel] = {
                "mean": float(np.mean(under_way)),
                "max": float(np.max(under_way)),
                "start_max": float(np.max(start)) if start else float("nan"),
            }
    return result


def summarise(
    recorder: DemoRecorder,
    scenario: Scenario,
    *,
    before: tuple[float, float],
    after: tuple[float, float],
    status: PlannerStatus | None,
    elapsed_s: float,
    loiter_radius_m: float,
) -> DemoSummary:
    """F, EKF error and CRLB in the two windows; ``settled`` if every vessel was within
    ``loiter_radius_m`` (plus GPS slack) of its last slot through the "after" window. The run's
    error is the time-mean (and the largest) EKF error over the targets from the end of the
    "before" window (the daemon's start) to the end."""
    noise = scenario.noise.model()
    targets = np.array([recorder.truth[t][1:] for t in recorder.target_ids])
    depth = np.array([t.depth for t in scenario.targets])
    weights = np.array([t.weight for t in scenario.targets])
    options = objective_options(scenario.planner)
    bound_options = {key: options[key] for key in ("full_gaussian", "max_range")}
    unheard = [v for v in recorder.vessel_ids if recorder.position(v) is None]
    if unheard:
        raise DemoError(f"no position of {', '.join(unheard)} was heard on the bus")
    formations: dict[str, dict[str, tuple[float, float]]] = {}
    for name, at_s in (("before", before[1]), ("after", after[1])):
        formations[name] = {v: _position(recorder, v, at_s) for v in recorder.vessel_ids}
    objectives, bounds = {}, {}
    for name, formation in formations.items():
        points = np.array([formation[v] for v in recorder.vessel_ids])
        objectives[name] = evaluate(points, targets, depth, noise, weights=weights, **options)
        bounds[name] = crlb_rmse(points, targets, depth, noise, **bound_options)
    errors_before = recorder.mean_error(*before)
    errors_after = recorder.mean_error(*after)
    plan = recorder.plans[-1] if recorder.plans else None
    slots = {} if plan is None else {s.vessel: (s.east, s.north) for s in plan.slots}
    settled = bool(slots) and all(
        np.hypot(*(np.array(p[1:]) - slots[v])) <= loiter_radius_m + 3.0
        for v in slots
        for p in recorder.tracks.get(v, [])
        if after[0] <= p[0] <= after[1]
    )
    per_target = {
        target: {
            "error_before": errors_before.get(target, float("nan")),
            "error_after": errors_after.get(target, float("nan")),
            "crlb_before": float(bounds["before"][index]),
            "crlb_after": float(bounds["after"][index]),
        }
        for index, target in enumerate(recorder.target_ids)
    }
    run = [
        error
        for samples in recorder.errors.values()
        for t, error in samples
        if before[1] <= t <= after[1]
    ]
    return DemoSummary(
        objective_before=float(objectives["before"]),
        objective_after=float(objectives["after"]),
        error_before=float(np.mean(list(errors_before.values())))
        if errors_before
        else float("nan"),
        error_after=float(np.mean(list(errors_after.values()))) if errors_after else float("nan"),
        crlb_before=float(np.mean(bounds["before"])),
        crlb_after=float(np.mean(bounds["after"])),
        replans=0 if status is None else status.replans,
        uploads=0 if status is None else status.uploads,
        elapsed_s=elapsed_s,
        per_target=per_target,
        formation_before=formations["before"],
        formation_after=formations["after"],
        slots=slots,
        settled=settled,
        window_before=before,
        window_after=after,
        mode=scenario.planner.mode,
        run_error=float(np.mean(run)) if run else float("nan"),
        run_max_error=float(np.max(run)) if run else float("nan"),
        off_path_m=off_path(recorder.tracks, recorder.plans),
    )
