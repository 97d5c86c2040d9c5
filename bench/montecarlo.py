"""Monte Carlo study speed: the batched EKF against filterpy's ExtendedKalmanFilter, in the same run.

One formation of the paper's three-target example (its Table 2 formation: the geometry does not
change the work) at the issue's size: 200 runs x 1000 s x 3 targets x 3 vessels at 1 Hz, i.e.
600 filters x 1000 predictions x 3 range updates. Ours: `sim.montecarlo.run_formation`, the whole
study of one formation (noise, filters, statistics, posterior CRLB). Baseline: filterpy's
ExtendedKalmanFilter, one filter per run and target looped over runs and steps on the same ranges
from the same multilateration start, timed on the first BASELINE_RUNS runs and scaled to 200;
without our NIS gate (filterpy has none) the two give the same estimates, which the bench checks.

    python bench/montecarlo.py
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import replace
from pathlib import Path

# Run as a script, this file's directory comes first on sys.path, and "sim" would import
# bench/sim.py instead of the simulator package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
from filterpy.kalman import ExtendedKalmanFilter  # noqa: E402

from protocol.noise import range_std  # noqa: E402
from protocol.scenario import load_scenario  # noqa: E402
from protocol.scenarios import scenario_dir  # noqa: E402
from sim.ekf import multilaterate, process_noise_matrix  # noqa: E402
from sim.montecarlo import Formation, Study, run_formation, study_from_scenario  # noqa: E402

RUNS = 200
DURATION_S = 1000.0
BASELINE_RUNS = 10
TABLE_2 = np.array([[-2.18, -67.65], [50.46, 34.82], [52.13, -33.19]])


def slant_range(x: np.ndarray, vessel: np.ndarray, depth: float) -> np.ndarray:
    return np.array([np.sqrt((x[0] - vessel[0]) ** 2 + (x[1] - vessel[1]) ** 2 + depth**2)])


def range_jacobian(x: np.ndarray, vessel: np.ndarray, depth: float) -> np.ndarray:
    r = slant_range(x, vessel, depth)[0]
    return np.array([[(x[0] - vessel[0]) / r, (x[1] - vessel[1]) / r, 0.0, 0.0]])


def baseline(study: Study, vessels: np.ndarray, runs: int) -> np.ndarray:
    """filterpy EKFs looped over runs, targets and steps; returns each run's time-mean error (runs, m)."""
    times = study.times_s
    rng = study.generator("noise")  # the same draws, in the same order, as run_formation
    m = len(study.target_ids)
    F = np.eye(4)
    F[0, 2] = F[1, 3] = study.ping_interval_s
    Q = process_noise_matrix(study.ping_interval_s, study.process_noise)
    draws = np.stack([rng.standard_normal((len(vessels), study.runs, m)) for _ in times])
    mean_error = np.zeros((runs, m))
    for run in range(runs):
        for j in range(m):
            target, depth = study.targets_en[j], float(study.depth_m[j])
            true_range = np.sqrt(np.sum((target - vessels) ** 2, axis=1) + depth**2)
            ranges = true_range + range_std(true_range, study.noise) * draws[:, :, run, j]
            ekf = ExtendedKalmanFilter(dim_x=4, dim_z=1)
            fix, covariance = multilaterate(vessels, ranges[0], depth, study.noise)
            ekf.x = np.concatenate([fix, [0.0, 0.0]])
            ekf.P = np.zeros((4, 4))
            ekf.P[:2, :2] = covariance
            ekf.P[2:, 2:] = study.initial_velocity_std**2 * np.eye(2)
            ekf.F, ekf.Q = F, Q
            error_sum = np.linalg.norm(ekf.x[:2] - target)
            for k in range(1, len(times)):
                ekf.predict()
                for i, vessel in enumerate(vessels):
                    R = range_std(slant_range(ekf.x, vessel, depth)[0], study.noise) ** 2
                    ekf.update(
                        ranges[k, i],
                        range_jacobian,
                        slant_range,
                        R=R,
                        args=(vessel, depth),
                        hx_args=(vessel, depth),
                    )
                error_sum += np.linalg.norm(ekf.x[:2] - target)
            mean_error[run, j] = error_sum / len(times)
    return mean_error


def main() -> None:
    scenario = load_scenario(scenario_dir() / "paper-multi.toml")
    study = study_from_scenario(scenario, runs=RUNS, duration_s=DURATION_S, seed=0)
    n, m, steps = len(TABLE_2), len(study.target_ids), len(study.times_s)
    print(
        f"montecarlo bench: {RUNS} runs x {DURATION_S:g} s x {m} targets x {n} vessels at "
        f"{1.0 / study.ping_interval_s:g} Hz, {os.cpu_count()} cores"
    )
    started = time.perf_counter()
    ours = run_formation(study, Formation("table-2", TABLE_2))
    ours_s = time.perf_counter() - started
    print(
        f"  batched EKF : {ours_s:8.3f} s for the whole formation (mean error {ours.mean_error:.5f} m)"
    )
    started = time.perf_counter()
    theirs = baseline(study, TABLE_2, BASELINE_RUNS)
    theirs_s = time.perf_counter() - started
    scaled_s = theirs_s * RUNS / BASELINE_RUNS
    print(
        f"  filterpy    : {theirs_s:8.3f} s for {BASELINE_RUNS} runs, x {RUNS / BASELINE_RUNS:g} = "
        f"{scaled_s:.1f} s for {RUNS} (ExtendedKalmanFilter looped over runs, targets and steps)"
    )
    # The same filter: without our NIS gate (filterpy has none) both give the same estimates.
    ungated = run_formation(replace(study, gate_probability=1.0), Formation("table-2", TABLE_2))
    difference = np.max(np.abs(theirs - ungated.run_mean_error[:BASELINE_RUNS]))
    print(
        f"  agreement   : ungated, each run's mean error equal to filterpy's within {difference:.1e} m"
    )
    print(
        f"  speed-up    : {scaled_s / ours_s:8.1f}x   "
        f"{'OK' if ours_s < 3.0 and scaled_s / ours_s >= 20.0 else 'MISSED'}"
        f" (target: < 3 s per formation, >= 20x faster; {steps * n * RUNS * m} range updates)"
    )


if __name__ == "__main__":
    main()
