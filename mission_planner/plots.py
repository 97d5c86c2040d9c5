"""Pictures of a formation, in the manner of the paper's Figures 1b and 2b.

The map is the evaluation function over the plane: ln det FIM of a target at each point (at the
targets' mean depth) seen by the vessels at their slots, so that the map peaks where the formation
localises best. On it: the targets, the vessels' start and final positions, and each target's CRLB
ellipse (scaled up to be visible; the legend gives the factor).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Polygon

from mission_planner.formation import NoiseModel, crlb
from mission_planner.formation.fim import fim_components, pair_geometry, singular

__all__ = ["plot_formation"]

_GRID = 200


def _extent(points: np.ndarray, margin_fraction: float = 0.25) -> tuple[float, ...]:
    low, high = points.min(axis=0), points.max(axis=0)
    half = 0.5 * float(np.max(high - low)) * (1.0 + margin_fraction) + 10.0
    centre = 0.5 * (low + high)
    return centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half


def plot_formation(
    path: str | Path,
    *,
    starts: np.ndarray,
    slots: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    vessel_ids: list[str],
    target_ids: list[str],
    objective: float,
    method: str,
    area: np.ndarray | None = None,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> None:
    """Write a PNG of the formation over the evaluation-function map (see the module docstring)."""
    points = [starts, slots, targets] + ([area] if area is not None else [])
    west, east, south, north = _extent(np.concatenate(points))
    east_grid, north_grid = np.meshgrid(
        np.linspace(west, east, _GRID), np.linspace(south, north, _GRID)
    )
    hypothetical = np.stack([east_grid.ravel(), north_grid.ravel()], axis=1)
    a, b, e = fim_components(
        pair_geometry(slots, hypothetical, np.full(hypothetical.shape[0], float(np.mean(depth_m)))),
        noise,
        full_gaussian=full_gaussian,
        max_range=max_range,
    )
    bad = singular(a, b, e)
    log_det = np.where(bad, np.nan, np.log(np.where(bad, 1.0, a * e - b * b)))

    # The object-oriented API: no pyplot state, no GUI backend, safe in a daemon thread.
    figure = Figure(figsize=(8.0, 7.0), dpi=120)
    axes = figure.subplots()
    contours = axes.contourf(
        east_grid, north_grid, log_det.reshape(east_grid.shape), levels=30, cmap="jet"
    )
    figure.colorbar(contours, ax=axes, label="ln det FIM of a target at (east, north)")
    if area is not None:
        axes.add_patch(
            Polygon(area, closed=True, fill=False, edgecolor="white", linestyle="--", linewidth=1.2)
        )

    bounds = crlb(slots, targets, depth_m, noise, full_gaussian=full_gaussian, max_range=max_range)
    finite = np.all(np.isfinite(bounds.reshape(len(targets), -1)), axis=1)
    scale = 1.0
    if np.any(finite):
        largest = float(np.sqrt(np.max(np.linalg.eigvalsh(bounds[finite]))))
        scale = float(10 ** np.floor(np.log10(0.04 * (east - west) / largest)))
        scale = max(scale, 1.0)
    for index, (target, bound) in enumerate(zip(targets, bounds, strict=True)):
        if not finite[index]:
            continue
        values, vectors = np.linalg.eigh(bound)
        angle = float(np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1])))
        axes.add_patch(
            Ellipse(
                tuple(target),
                width=2.0 * scale * np.sqrt(values[1]),
                height=2.0 * scale * np.sqrt(values[0]),
                angle=angle,
                fill=False,
                edgecolor="white",
                linewidth=1.5,
                label=f"CRLB 1-sigma ellipse x{scale:g}"
                if index == int(np.argmax(finite))
                else None,
            )
        )

    axes.scatter(
        targets[:, 0],
        targets[:, 1],
        marker="s",
        s=70,
        facecolors="none",
        edgecolors="white",
        linewidths=1.5,
        label="targets",
    )
    for target_id, target in zip(target_ids, targets, strict=True):
        axes.annotate(
            target_id, tuple(target), xytext=(6, -12), textcoords="offset points", color="white"
        )
    axes.scatter(starts[:, 0], starts[:, 1], marker="x", s=60, color="red", label="vessel starts")
    axes.scatter(slots[:, 0], slots[:, 1], marker="s", s=60, color="red", label="slots")
    for vessel_id, start, slot in zip(vessel_ids, starts, slots, strict=True):
        axes.annotate(
            "",
            xy=tuple(slot),
            xytext=tuple(start),
            arrowprops={"arrowstyle": "->", "color": "red", "alpha": 0.7},
        )
        axes.annotate(
            vessel_id, tuple(slot), xytext=(6, 6), textcoords="offset points", color="white"
        )
    axes.set_xlim(west, east)
    axes.set_ylim(south, north)
    axes.set_aspect("equal")
    axes.set_xlabel("east (m)")
    axes.set_ylabel("north (m)")
    axes.set_title(f"Formation ({method}), F = {objective:.4f}")
    axes.legend(loc="upper right", fontsize=8, framealpha=0.6)
    figure.tight_layout()
    figure.savefig(path)
