"""Horizon planner speed: warm-started re-plans against the same planner on finite differences.

A receding-horizon run as the daemon would drive it: every `step_s` the targets move on (constant
velocity, 1-2 m/s), the vessels are where the previous plan put them after one step, and the plan is
made again, warm-started from the previous one. Each size is timed over several such re-plans
(median and spread: the machine is shared), and the same re-plan is timed with the gradient by
scipy's 2-point finite differences (`gradient="finite-difference"`) in the same run.

Targets (issue 15): 3 vessels x 2 targets x 12 steps under 100 ms median, warm-started; 10 vessels x
10 targets x 12 steps under 1 s.

    python bench/horizon.py [--rounds N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from mission_planner.formation import HorizonResult, NoiseModel, optimize_horizon

DEPTH_M = 50.0
STEP_S = 10.0
OPTIONS = {
    "horizon_s": 120.0,
    "step_s": STEP_S,
    "process_noise": 0.015,
    "max_speed": 2.5,
    "min_separation": 20.0,
}


def scenario(
    n_vessels: int, n_targets: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vessels and AUVs spread over a field that grows with the targets; AUVs at 1-2 m/s."""
    rng = np.random.default_rng(seed)
    half = 60.0 * np.sqrt(n_targets)
    speed = rng.uniform(1.0, 2.0, n_targets)
    heading = rng.uniform(0.0, 2.0 * np.pi, n_targets)
    velocity = speed[:, None] * np.stack([np.sin(heading), np.cos(heading)], axis=-1)
    targets = np.concatenate([rng.uniform(-half, half, (n_targets, 2)), velocity], axis=1)
    vessels = rng.uniform(-half, half, (n_vessels, 2))
    covariance = np.array([np.diag([4.0, 4.0, 0.1, 0.1])] * n_targets)
    return vessels, targets, covariance


def replans(
    n_vessels: int, n_targets: int, rounds: int, *, seed: int = 1
) -> tuple[list[float], list[float], list[HorizonResult], HorizonResult, tuple[np.ndarray, ...]]:
    """(warm times s, cold time s, warm results, first plan, the last round's inputs)."""
    noise = NoiseModel(0.1, 0.05, 1.0)
    vessels, targets, covariance = scenario(n_vessels, n_targets, seed)
    started = time.perf_counter()
    plan = optimize_horizon(vessels, targets, covariance, DEPTH_M, noise, **OPTIONS)
    cold = [time.perf_counter() - started]
    first = plan
    times, results = [], []
    inputs: tuple[np.ndarray, ...] = ()
    for _ in range(rounds):
        targets = targets.copy()
        targets[:, :2] += STEP_S * targets[:, 2:]
        vessels = plan.paths[:, 1]
        inputs = (vessels, targets, covariance, plan)
        started = time.perf_counter()
        plan = optimize_horizon(
            vessels, targets, covariance, DEPTH_M, noise, warm_start=plan, **OPTIONS
        )
        times.append(time.perf_counter() - started)
        results.append(plan)
    return times, cold, results, first, inputs


def same_replan(inputs: tuple, repeats: int, gradient: str) -> tuple[list[float], HorizonResult]:
    """The last warm re-plan again, ``repeats`` times, with ``gradient``."""
    vessels, targets, covariance, previous = inputs
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        result = optimize_horizon(
            vessels,
            targets,
            covariance,
            DEPTH_M,
            NoiseModel(0.1, 0.05, 1.0),
            warm_start=previous,
            gradient=gradient,
            **OPTIONS,
        )
        times.append(time.perf_counter() - started)
    return times, result


def spread(times: list[float]) -> str:
    ms = np.array(times) * 1e3
    return (
        f"median {np.median(ms):8.1f} ms  (min {ms.min():.1f}, max {ms.max():.1f}, n = {len(ms)})"
    )


def run(n_vessels: int, n_targets: int, rounds: int, fd_repeats: int, target_s: float) -> None:
    print(f"horizon bench: {n_vessels} vessels x {n_targets} targets x 12 steps")
    warm, cold, results, first, inputs = replans(n_vessels, n_targets, rounds)
    iterations = [r.n_iterations for r in results]
    print(
        f"  cold first plan   : {cold[0] * 1e3:8.1f} ms  ({first.n_iterations} iterations, "
        f"success {first.success})"
    )
    print(
        f"  warm re-plans     : {spread(warm)}  iterations median {statistics.median(iterations)}"
        f", all feasible {all(r.max_violation <= 1e-3 for r in results)}"
    )
    adjoint_times, last = same_replan(inputs, max(fd_repeats, 5), "adjoint")
    fd_times, fd_result = same_replan(inputs, fd_repeats, "finite-difference")
    print(f"  last re-plan again: {spread(adjoint_times)}  Phi {last.objective:.4f}")
    print(
        f"  finite differences: {spread(fd_times)}  Phi {fd_result.objective:.4f} "
        f"({fd_result.n_iterations} iterations against {last.n_iterations})"
    )
    ratio = statistics.median(fd_times) / statistics.median(adjoint_times)
    print(f"  speed-up          : {ratio:.1f}x (medians, the same re-plan)")
    median = statistics.median(warm)
    verdict = "OK" if median < target_s else "MISSED"
    print(f"  target            : warm median < {target_s * 1e3:.0f} ms: {verdict}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="warm re-plans per size")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    run(3, 2, args.rounds, fd_repeats=3, target_s=0.1)
    run(10, 10, max(args.rounds // 2, 3), fd_repeats=1, target_s=1.0)


if __name__ == "__main__":
    main()
