"""`mission-sim montecarlo SCENARIO --policies ...`: the policy study on the command line.

The planner is `mission-planner solver`, started here on loopback and stopped at the end
(sim/solver_client.py); the study itself is sim/policy_study.py.
"""

from __future__ import annotations

import json
import math
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from protocol.console import task_progress
from protocol.jsonout import json_document
from sim.policy_study import POLICIES, PolicyName, PolicyStats, PolicyStudy, run_policy
from sim.solver_client import SolverProcess

__all__ = ["parse_policies", "policies_json", "print_policies", "run_policies", "write_plot"]


def parse_policies(value: str) -> list[PolicyName]:
    """The comma-separated policy names of ``--policies``; ValueError naming a wrong one."""
    names = [name.strip() for name in value.split(",") if name.strip()]
    if not names:
        raise ValueError(f"--policies: give one or more of {', '.join(POLICIES)}")
    chosen: list[PolicyName] = []
    for name in names:
        policy = next((p for p in POLICIES if p == name), None)
        if policy is None:
            raise ValueError(f"--policies: {name!r} is not one of {', '.join(POLICIES)}")
        if policy in chosen:
            raise ValueError(f"--policies: {name!r} is given twice")
        chosen.append(policy)
    return chosen


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def run_policies(study: PolicyStudy, policies: list[PolicyName]) -> list[PolicyStats]:
    """Every policy in turn against one solver process, with a progress bar on stderr when it is
    a terminal (else a line per policy done). Raises sim.solver_client.SolverError when the solver
    fails; SIGTERM, like Ctrl-C, raises KeyboardInterrupt once the solver is stopped."""
    progress = task_progress()
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        with progress, SolverProcess() as solver:
            task = progress.add_task("montecarlo", total=len(study.times_s) * len(policies))
            results = []
            for policy in policies:
                progress.update(task, description=f"{policy} x {study.runs} runs")
                stats = run_policy(
                    study, policy, solver.ask, on_ping=lambda: progress.advance(task)
                )
                results.append(stats)
                if progress.disable:
                    print(
                        f"montecarlo: {policy} x {study.runs} runs done in {stats.elapsed_s:.0f} s",
                        file=sys.stderr,
                        flush=True,
                    )
    finally:
        signal.signal(signal.SIGTERM, previous)
    return results


def _over_time(times_s: np.ndarray, values: np.ndarray) -> list[list[float]]:
    return [[float(t), float(v)] for t, v in zip(times_s, values, strict=True)]


def _policy_json(stats: PolicyStats) -> dict[str, Any]:
    document = {
        "name": stats.name,
        "mean_error": stats.mean_error,
        "sum_error": stats.sum_error,
        "rmse": stats.rmse,
        "pcrlb_rmse": stats.pcrlb_rmse,
        "final_rmse": stats.final_rmse,
        "final_pcrlb_rmse": stats.final_pcrlb_rmse,
        "error_over_time": _over_time(stats.times_s, stats.error_t),
        "rmse_over_time": _over_time(stats.times_s, stats.rmse_t),
        "pcrlb_over_time": _over_time(stats.times_s, stats.pcrlb_t),
        "travel": stats.travel,
        "plans": stats.plans,
        "solve_errors": stats.solve_errors,
        "last_error": stats.last_error,
        "last_reason": stats.last_reason,
        "started_fraction": stats.started,
        "reinitialised": stats.reinitialised,
        "unobservable_runs": stats.unobservable_runs,
        "elapsed_s": stats.elapsed_s,
        "planner_s": stats.planner_s,
    }
    reason = stats.undefined or "no filter had started yet"
    reasons = dict.fromkeys(document, reason)
    # Each policy's undefined numbers have its own reason: cleaned one policy at a time.
    return json.loads(json_document(document, reasons))


def policies_json(study: PolicyStudy, results: list[PolicyStats], elapsed_s: float) -> str:
    """The ``--json`` document of the policy study (README, "The policy study")."""
    return json_document(
        {
            "runs": study.runs,
            "duration": study.duration_s,
            "seed": study.seed,
            "policies": [_policy_json(stats) for stats in results],
            "elapsed_s": elapsed_s,
        }
    )


def _number(value: float, digits: int = 3) -> str:
    return "-" if math.isnan(value) else f"{value:.{digits}f}"


def print_policies(console: Console, results: list[PolicyStats], elapsed_s: float) -> None:
    """The table of the policy study."""
    table = Table(title="Policy study (errors in metres; PCRLB: the posterior CRLB)")
    table.add_column("policy", no_wrap=True)
    for column in (
        "mean error",
        "summed over targets",
        "RMSE",
        "PCRLB",
        "RMSE / PCRLB",
        "final RMSE",
        "final PCRLB",
        "travel m",
        "plans",
        "re-inits",
    ):
        table.add_column(column, justify="right")
    for stats in results:
        table.add_row(
            stats.name,
            _number(stats.mean_error),
            _number(stats.sum_error),
            _number(stats.rmse),
            _number(stats.pcrlb_rmse),
            _number(stats.rmse / stats.pcrlb_rmse),
            _number(stats.final_rmse),
            _number(stats.final_pcrlb_rmse),
            _number(stats.travel, 0),
            _number(stats.plans, 1),
            str(stats.reinitialised),
        )
    console.print(table)
    for stats in results:
        if stats.undefined is not None:
            console.print(f"{stats.name}: {stats.undefined}")
        if stats.plans == 0 and stats.last_reason is None:
            console.print(f"{stats.name}: no plan: the planner was never asked (no estimate yet)")
        elif stats.plans == 0:
            console.print(f"{stats.name}: no plan; the planner: {stats.last_reason}")
        if stats.solve_errors:
            console.print(
                f"{stats.name}: the planner could not plan {stats.solve_errors} time(s); "
                f"last: {stats.last_error}"
            )
    console.print(f"{elapsed_s:.1f} s in all")


def write_plot(study: PolicyStudy, results: list[PolicyStats], path: Path) -> None:
    """The figure (matplotlib is slow to import: only when asked)."""
    from sim.policy_plot import plot_policies

    plot_policies(study, results, path)
