"""Formation engine speed: `global` against a straightforward baseline, in the same run.

Baseline: scipy.optimize.minimize (BFGS) with finite-difference gradients on an objective that loops
over the targets, from the same start as `global`'s first start (the vessels' present positions).
Prints time and F of both and their ratio for 20 vessels x 200 targets, then 100 vessels x 1000
targets with starts = 1.

    python bench/formation.py
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from mission_planner.formation import NoiseModel, optimize_formation

DEPTH_M = 50.0


def per_target_loop_objective(
    flat: np.ndarray, targets: np.ndarray, depth_m: float, noise: NoiseModel
) -> float:
    """-F, D criterion, one target at a time (the straightforward way of writing docs/math.md, "The criteria")."""
    vessels = flat.reshape(-1, 2)
    total = 0.0
    for target in targets:
        u = target - vessels
        r = np.sqrt((u * u).sum(axis=1) + depth_m**2)
        s = noise.sigma * (1.0 + noise.eta * r**noise.gamma)
        g = u / r[:, None]
        information = (g[:, :, None] * g[:, None, :] / (s * s)[:, None, None]).sum(axis=0)
        det = np.linalg.det(information)
        if det <= 0.0:
            return 1e12
        total += np.log(det)
    return -total


def scenario(n_vessels: int, n_targets: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    half = 15.0 * np.sqrt(n_targets)
    targets = rng.uniform(-half, half, size=(n_targets, 2))
    vessels = rng.uniform(-half, half, size=(n_vessels, 2))
    return vessels, targets


def main() -> None:
    noise = NoiseModel(0.1, 0.05, 1.0)
    vessels, targets = scenario(20, 200, seed=1)
    print("formation bench: 20 vessels x 200 targets, depth 50 m, paper noise model")
    started = time.perf_counter()
    ours = optimize_formation(vessels, targets, DEPTH_M, noise, method="global", seed=0)
    ours_s = time.perf_counter() - started
    print(
        f"  global      : {ours_s:8.3f} s  F = {ours.objective:.4f}  "
        f"({ours.n_starts} local solves, {ours.n_evaluations} evaluations)"
    )
    started = time.perf_counter()
    baseline = minimize(
        per_target_loop_objective, vessels.ravel(), args=(targets, DEPTH_M, noise), method="BFGS"
    )
    base_s = time.perf_counter() - started
    print(
        f"  baseline    : {base_s:8.3f} s  F = {-baseline.fun:.4f}  "
        f"(BFGS, finite differences, {baseline.nfev} evaluations)"
    )
    print(
        f"  speed-up    : {base_s / ours_s:8.1f}x   F gain: {ours.objective + baseline.fun:+.4f}"
        f"   {'OK' if ours.objective >= -baseline.fun and base_s / ours_s >= 20 else 'MISSED'}"
        " (target: F at least as high, >= 20x faster)"
    )

    vessels, targets = scenario(100, 1000, seed=2)
    print("formation bench: 100 vessels x 1000 targets, starts = 1")
    started = time.perf_counter()
    large = optimize_formation(vessels, targets, DEPTH_M, noise, method="global", starts=1)
    large_s = time.perf_counter() - started
    print(
        f"  global      : {large_s:8.3f} s  F = {large.objective:.2f} (from {large.start_objective:.2f}"
        f", {large.n_iterations} iterations)   {'OK' if large_s < 5.0 else 'MISSED'} (target < 5 s)"
    )


if __name__ == "__main__":
    main()
