"""Figures of a Monte Carlo study, written to a PNG (matplotlib, no display).

Panels: the paper's Figure 3 (each run's time-mean EKF error, per target and summed over the
targets, for the planned formations and the first random one), the RMSE against time beside the
posterior CRLB, and the spread of the random formations' mean errors against the planned ones.

References
----------
Paper, Section 5 and Figure 3.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from sim.montecarlo import FormationStats

__all__ = ["plot_study"]

_STYLES = {"optimal": ("tab:red", "D"), "paper": ("tab:green", "o")}
_OTHER_STYLES = [("tab:blue", "+"), ("tab:purple", "x"), ("tab:orange", "^"), ("tab:brown", "v")]


def _highlighted(results: Sequence[FormationStats]) -> list[FormationStats]:
    """The formations drawn run by run: every non-random one, and the first random one."""
    planned = [s for s in results if not s.name.startswith("random-")]
    random = [s for s in results if s.name.startswith("random-")]
    return planned + random[:1]


def plot_study(results: Sequence[FormationStats], path: Path) -> None:
    """Write the study's figure to ``path`` (PNG)."""
    shown = _highlighted(results)
    others = itertools.cycle(_OTHER_STYLES)
    styles = {stats.name: _STYLES.get(stats.name) or next(others) for stats in shown}
    target_ids = [target.id for target in results[0].per_target]
    panels = len(target_ids) + 3
    columns = 3
    rows = math.ceil(panels / columns)
    figure = Figure(figsize=(5.0 * columns, 3.8 * rows), layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    runs = np.arange(1, results[0].run_mean_error.shape[0] + 1)

    for j, target_id in enumerate([*target_ids, "sum"]):
        ax = axes[j]
        for stats in shown:
            colour, marker = styles[stats.name]
            errors = (
                stats.run_mean_error.sum(axis=1)
                if target_id == "sum"
                else stats.run_mean_error[:, j]
            )
            ax.scatter(
                runs,
                errors,
                s=10,
                c=colour,
                marker=marker,
                label=f"{stats.name} ({errors.mean():.3f} m)",
            )
        title = "summed over the targets" if target_id == "sum" else f"target {target_id}"
        ax.set(title=f"Mean EKF error per run, {title}", xlabel="run", ylabel="time-mean error (m)")
        ax.legend(fontsize="small")

    ax = axes[len(target_ids) + 1]
    for stats in shown:
        colour, _ = styles[stats.name]
        later = stats.times_s > 0.0
        rmse = np.sqrt(np.mean(stats.rmse_t**2, axis=1))
        bound = np.sqrt(np.mean(stats.crlb_t**2, axis=1))
        ax.loglog(stats.times_s[later], rmse[later], c=colour, label=f"{stats.name} RMSE")
        ax.loglog(stats.times_s[later], bound[later], c=colour, ls="--", label=f"{stats.name} CRLB")
    ax.set(
        title="RMSE over runs (root mean over targets) and posterior CRLB",
        xlabel="time (s)",
        ylabel="position error (m)",
    )
    ax.legend(fontsize="small")

    ax = axes[len(target_ids) + 2]
    random = [s.mean_error for s in results if s.name.startswith("random-")]
    defined = [error for error in random if np.isfinite(error)]  # NaN: a target never tracked
    if defined:
        ax.hist(defined, bins=min(30, max(5, len(defined) // 3)), color="tab:blue", alpha=0.6)
    for stats in results:
        if not stats.name.startswith("random-") and np.isfinite(stats.mean_error):
            colour, _ = styles[stats.name]
            ax.axvline(stats.mean_error, c=colour, label=f"{stats.name} {stats.mean_error:.3f} m")
    ax.set(
        title=f"Mean error of {len(random)} random formations",
        xlabel="mean error over targets, time and runs (m)",
        ylabel="formations",
    )
    ax.legend(fontsize="small")
    for ax in axes[panels:]:
        ax.set_visible(False)
    figure.savefig(path, dpi=110)
