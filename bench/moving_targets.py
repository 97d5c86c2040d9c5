"""The closed loop with AUVs that move: replans per hour, F against the optimum, EKF against CRLB.

`mission-planner demo` (the simulator and the daemon as processes on loopback, the demo's policy:
replan_threshold 0.1, min_interval_s 30) on the paper's three AUVs moving together (heading
east-north-east: ve 0.8 v, vn 0.6 v), three vessels of max_speed 2.5, an area with room for the
whole run, [ekf] process_noise = 0.01. For each case it prints the replans per hour after the
first plan, F of the final formation beside the optimum for the AUVs' final positions, and the
mean EKF error of the run's last 300 s beside the CRLB of one round of pings at that formation.

    python bench/moving_targets.py                  # noise only, 0.5 and 1.5 m/s, 3600 s each
    python bench/moving_targets.py --speeds 1.0 --duration 1200     # the issue's scenario

About 3 minutes of wall time per simulated hour at the default --pace 20.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mission_planner.formation import optimize_formation  # noqa: E402
from mission_planner.loop import run_demo  # noqa: E402
from mission_planner.plan import constraint_options, objective_options  # noqa: E402
from protocol.scenario import load_scenario  # noqa: E402
from protocol.scenarios import scenario_dir  # noqa: E402

WINDOW_S = 300.0


def scenario(path: Path, speed_m_s: float, duration_s: float) -> Path:
    """paper-multi with its AUVs moving at ``speed_m_s`` and an area they stay in."""
    document = tomllib.loads((scenario_dir() / "paper-multi.toml").read_text())
    for target in document["targets"]:
        target["ve"], target["vn"] = 0.8 * speed_m_s, 0.6 * speed_m_s
    for vessel in document["vessels"]:
        vessel["max_speed"] = 2.5
        vessel.pop("mavlink", None)
    half = 500.0 + speed_m_s * duration_s
    document["planner"]["area"] = [[-half, -half], [half, -half], [half, half], [-half, half]]
    document["ekf"] = {"process_noise": 0.01}
    path.write_text(tomli_w.dumps(document))
    return path


def measure(speed_m_s: float, duration_s: float, pace: str, work: Path) -> dict[str, float]:
    loaded = load_scenario(scenario(work / f"moving-{speed_m_s:g}.toml", speed_m_s, duration_s))
    run = run_demo(
        loaded,
        work / f"run-{speed_m_s:g}",
        speed=pace,
        duration_s=duration_s,
        window_s=WINDOW_S,
    )
    summary, recorder = run.summary, run.recorder
    targets = np.array([recorder.truth[t][1:] for t in recorder.target_ids])
    formation = np.array([summary.formation_after[v] for v in recorder.vessel_ids])
    optimum = optimize_formation(
        formation,
        targets,
        np.array([t.depth for t in loaded.targets]),
        loaded.noise.model(),
        seed=0,
        **objective_options(loaded.planner),
        **constraint_options(loaded.planner),
    ).objective
    first = min(plan.time for plan in recorder.plans)
    return {
        "replans": summary.replans,
        "per_hour": (summary.replans - 1) * 3600.0 / (duration_s - first),
        "objective": summary.objective_after,
        "optimum": optimum,
        "error": summary.error_after,
        "crlb": summary.crlb_after,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speeds", type=float, nargs="+", default=[0.0, 0.5, 1.5])
    parser.add_argument("--duration", type=float, default=3600.0)
    parser.add_argument("--pace", default="20", help="sim seconds per wall second")
    options = parser.parse_args()
    print(
        f"{'AUV speed':>10} {'replans':>8} {'per hour':>9} {'F final':>8} {'F optimal':>10} "
        f"{'error m':>8} {'CRLB m':>7} {'error/CRLB':>10}"
    )
    with tempfile.TemporaryDirectory() as scratch:
        for speed in options.speeds:
            row = measure(speed, options.duration, options.pace, Path(scratch))
            print(
                f"{speed:>8.2f} m/s {row['replans']:>6d} {row['per_hour']:>9.1f} "
                f"{row['objective']:>8.3f} {row['optimum']:>10.3f} {row['error']:>8.3f} "
                f"{row['crlb']:>7.3f} {row['error'] / row['crlb']:>10.2f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
