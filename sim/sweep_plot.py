"""Pictures of a sweep's results (matplotlib, no display): each metric against each axis, heat maps.

For every axis, ``DIR/{axis}.png``: the mean error of the planned formation (solid) and the random
formations' average (dashed) and median (dotted) against the axis, the ratio of the planned to
the average, the planned formation's final RMSE beside its posterior CRLB, and its NEES inside the
95 % bounds. When the other axes make at most
:data:`MAX_SLICES` combinations each gets its own curve (``noise.eta`` with one curve per
``noise.gamma``); beyond that the curve is the mean over them and a band their range. For every
pair of axes, ``DIR/{axis}--{other}.png``: heat maps of the two mean errors and their ratio, each
averaged over the remaining axes. Only cells done are drawn.

References
----------
Paper, Section 5 (the mean EKF error of optimal and random formations).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import NullLocator

from sim.sweep import Axis, AxisValue, Sweep

__all__ = ["MAX_SLICES", "plot_sweep"]

MAX_SLICES = 6
"""Above this many combinations of the other axes, an axis's curves are their mean and range."""

_LOG_SPAN = 10.0  # positive values spanning at least this ratio are drawn on a log scale
_MEAN_LABEL = "mean over the other axes"
_MAX_TICKS = 12  # axes with at most this many values are labelled at each


def plot_sweep(sweep: Sweep, rows: Sequence[dict[str, Any]], directory: Path) -> list[Path]:
    """Write the sweep's figures into ``directory`` (created if needed); the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    grid = {cell.key for cell in sweep.cells}
    done = [
        {**row, "_ratio": _ratio(row["planned_mean_error"], row["random_mean_error"])}
        for row in rows
        if row["status"] == "done" and row["cell"] in grid
    ]
    written = []
    for axis in sweep.axes:
        path = directory / f"{axis.key}.png"
        _axis_figure(sweep, axis, done).savefig(path, dpi=110)
        written.append(path)
    for first, second in itertools.combinations(sweep.axes, 2):
        path = directory / f"{first.key}--{second.key}.png"
        _heat_map_figure(sweep.source, first, second, done).savefig(path, dpi=110)
        written.append(path)
    return written


def _ratio(planned: float, random: float) -> float:
    return planned / random if np.isfinite(random) and random > 0 else np.nan


def _text(value: AxisValue) -> str:
    return str(value) if not isinstance(value, str) else value


def _positions(axis: Axis) -> np.ndarray:
    """Where an axis's values go on a plot's x axis: the numbers themselves, or 0, 1, ..."""
    if axis.numeric:
        return np.array(axis.values, dtype=float)
    return np.arange(len(axis.values), dtype=float)


def _set_scale(ax: Axes, axis: Axis) -> None:
    x = _positions(axis)
    if axis.numeric and np.all(x > 0) and x.max() / x.min() >= _LOG_SPAN:
        ax.set_xscale("log")
    if not axis.numeric or len(x) <= _MAX_TICKS:
        ax.set_xticks(x, [_text(value) for value in axis.values])
        ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xlabel(axis.key)


def _log_if_wide(ax: Axes, values: np.ndarray) -> None:
    finite = values[np.isfinite(values)]
    if len(finite) and np.all(finite > 0) and finite.max() / finite.min() >= _LOG_SPAN:
        ax.set_yscale("log")


def _mean(rows: list[dict[str, Any]], metric: str) -> float:
    values = np.array([row[metric] for row in rows], dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else np.nan


def _curves(
    sweep: Sweep, axis: Axis, rows: list[dict[str, Any]], metric: str
) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(label, mean, low, high) per slice of the other axes, each an array over ``axis``'s values."""
    others = [other for other in sweep.axes if other.key != axis.key]
    slices = list(itertools.product(*(other.values for other in others)))
    if len(slices) > MAX_SLICES:
        groups = [(_MEAN_LABEL, rows)]
    else:
        groups = [
            (
                ", ".join(f"{o.key}={_text(v)}" for o, v in zip(others, values, strict=True)),
                [
                    r
                    for r in rows
                    if all(r[o.key] == v for o, v in zip(others, values, strict=True))
                ],
            )
            for values in slices
        ]
    curves = []
    for label, group in groups:
        per_value = [[r for r in group if r[axis.key] == value] for value in axis.values]
        samples = [np.array([r[metric] for r in at], dtype=float) for at in per_value]
        mean = np.array([_mean(at, metric) for at in per_value])
        low = np.array([np.nanmin(s) if np.isfinite(s).any() else np.nan for s in samples])
        high = np.array([np.nanmax(s) if np.isfinite(s).any() else np.nan for s in samples])
        curves.append((label, mean, low, high))
    return curves


def _axis_figure(sweep: Sweep, axis: Axis, rows: list[dict[str, Any]]) -> Figure:
    figure = Figure(figsize=(12.0, 8.5), layout="constrained")
    (errors, ratio), (efficiency, nees) = figure.subplots(2, 2)
    x = _positions(axis)
    metrics = (
        "planned_mean_error",
        "random_mean_error",
        "random_median_error",
        "_ratio",
        "planned_rmse",
        "planned_crlb_rmse",
        "planned_nees",
    )
    curves = {metric: _curves(sweep, axis, rows, metric) for metric in metrics}
    slices = [label for label, *_ in curves["planned_mean_error"]]
    colours = [f"C{index % 10}" for index in range(len(slices))]

    def draw(ax: Axes, metric: str, style: str, band: str = "C0", **options: Any) -> None:
        for colour, (label, mean, low, high) in zip(colours, curves[metric], strict=True):
            if label == _MEAN_LABEL:  # one curve per metric: each band in its own colour
                colour = band
                ax.fill_between(x, low, high, color=colour, alpha=0.12)
            ax.plot(x, mean, style, color=colour, **options)

    def spread(metrics_drawn: Sequence[str]) -> np.ndarray:
        """Every value drawn for ``metrics_drawn``: the means, and the bands' edges."""
        return np.concatenate(
            [np.concatenate(curve[1:]) for metric in metrics_drawn for curve in curves[metric]]
        )

    averaged = slices == [_MEAN_LABEL]

    def styles(ax: Axes, entries: Sequence[tuple[str, str, str, str]]) -> None:
        """A legend of line styles (and, averaged, of the bands' colours too)."""
        handles = [
            Line2D([], [], color=band if averaged else "k", ls=ls, marker=m, mfc="none")
            for ls, m, band, _ in entries
        ]
        ax.legend(handles, [label for *_, label in entries], fontsize="small")

    draw(errors, "planned_mean_error", "-o", band="C0")
    draw(errors, "random_mean_error", "--s", band="C1", mfc="none")
    draw(errors, "random_median_error", ":", band="C2")
    _log_if_wide(errors, spread(metrics[:3]))
    errors.set_ylabel("mean EKF error (m)")
    errors.set_title("Mean error of the planned formation and of random ones")
    styles(
        errors,
        [
            ("-", "o", "C0", "planned"),
            ("--", "s", "C1", "random, average"),
            (":", "", "C2", "random, median"),
        ],
    )

    draw(ratio, "_ratio", "-o")
    ratio.axhline(1.0, color="grey", lw=0.8)
    ratio.set_ylabel("planned / random average")
    ratio.set_title("Planned over random, mean error (below 1: planned better)")

    draw(efficiency, "planned_rmse", "-o", band="C0")
    draw(efficiency, "planned_crlb_rmse", ":", band="C1")
    _log_if_wide(efficiency, spread(metrics[4:6]))
    efficiency.set_ylabel("m")
    efficiency.set_title("Planned formation: final RMSE and the posterior CRLB")
    styles(efficiency, [("-", "o", "C0", "final RMSE"), (":", "", "C1", "posterior CRLB")])

    draw(nees, "planned_nees", "-o")
    if rows:
        low = min(row["planned_nees_low"] for row in rows)
        high = max(row["planned_nees_high"] for row in rows)
        nees.axhspan(low, high, color="grey", alpha=0.2, label="95 % bounds")
        nees.legend(fontsize="small")
    nees.set_ylabel("NEES (2-dof position)")
    nees.set_title("Planned formation: consistency of the EKF")
    for ax in (errors, ratio, efficiency, nees):
        _set_scale(ax, axis)
        ax.grid(alpha=0.3)
    if any(slices):
        handles = [Line2D([], [], color=c, lw=2) for c in colours]
        figure.legend(handles, slices, loc="outside lower center", ncols=min(len(slices), 4))
    figure.suptitle(
        f"{sweep.source}: {len(rows)} cells done, against {axis.key}", fontweight="bold"
    )
    return figure


def _heat_map_figure(source: str, first: Axis, second: Axis, rows: list[dict[str, Any]]) -> Figure:
    figure = Figure(figsize=(15.0, 4.8), layout="constrained")
    panels = figure.subplots(1, 3)
    grids = [
        np.array(
            [
                [
                    _mean([r for r in rows if r[first.key] == a and r[second.key] == b], metric)
                    for a in first.values
                ]
                for b in second.values
            ]
        )
        for metric in ("planned_mean_error", "random_mean_error", "_ratio")
    ]
    titles = (
        "planned formation: mean error (m)",
        "random formations: mean error (m)",
        "planned / random mean error",
    )
    errors = np.concatenate([grids[0].ravel(), grids[1].ravel()])
    for index, (ax, grid, title) in enumerate(zip(panels, grids, titles, strict=True)):
        # The two errors on one colour scale, so that the panels compare at a glance.
        finite = errors if index < 2 else grid.ravel()
        finite = finite[np.isfinite(finite)]
        low, high = (finite.min(), finite.max()) if len(finite) else (0.0, 1.0)
        wide = low > 0 and high / low >= _LOG_SPAN
        norm = LogNorm(low, high) if wide else Normalize(low, high)
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm=norm)
        figure.colorbar(image, ax=ax)
        if grid.size <= 144:
            for (j, i), value in np.ndenumerate(grid):
                if np.isfinite(value):
                    colour = "black" if norm(value) > 0.6 else "white"  # readable on viridis
                    ax.text(i, j, f"{value:.3g}", ha="center", va="center", color=colour)
        ax.set_xticks(range(len(first.values)), [_text(v) for v in first.values])
        ax.set_yticks(range(len(second.values)), [_text(v) for v in second.values])
        ax.set_xlabel(first.key)
        ax.set_ylabel(second.key)
        ax.set_title(title)
    # Bold, and naming the sweep: in the panels' own size it read as the middle title's first line.
    figure.suptitle(
        f"{source}: {len(rows)} cells done, {second.key} against {first.key}; any other axes "
        "averaged",
        fontweight="bold",
    )
    return figure
