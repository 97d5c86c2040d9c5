"""Where the vessels may be: inside an operating area, and a minimum distance apart.

Each constraint is a function g(P) >= 0 of the formation P (n, 2) with its Jacobian, in the form
``scipy.optimize.minimize(method="SLSQP")`` takes, plus :func:`violation` to measure how far a
formation is from satisfying them (metres).

- Area, convex polygon: one linear constraint per vessel and edge, the signed distance to the edge's
  line (positive inside).
- Area, non-convex polygon: one constraint per vessel, the signed distance to the boundary.
- Separation: one constraint per pair, (|p_i - p_k|^2 - s^2) / s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "CROWDED_M",
    "Constraints",
    "area_constraint",
    "crowded_pairs",
    "inside_area",
    "sample_in_area",
    "signed_distance",
    "violation",
]


CROWDED_M = 5.0
"""Slots closer than this put two boats in each other's way (two station circles of ArduPilot's
2 m LOIT_RADIUS, and GPS), m: said when no ``min_separation`` keeps them apart."""


def crowded_pairs(slots: np.ndarray, within_m: float = CROWDED_M) -> list[tuple[int, int, float]]:
    """The pairs (i, k, distance m), i < k, of ``slots`` (n, 2) closer than ``within_m``.

    Without a separation constraint the optimum can put two vessels on one point: their ranges
    count twice in F (docs/math.md, "The per-target FIM"), and the boats collide.
    """
    gaps = np.linalg.norm(slots[:, None, :] - slots[None, :, :], axis=-1)
    first, second = np.nonzero(np.triu(gaps < within_m, k=1))
    return [(int(i), int(k), float(gaps[i, k])) for i, k in zip(first, second, strict=True)]


@dataclass(frozen=True)
class Constraints:
    """The operating area (counter-clockwise vertices (k, 2), or None) and the separation (m)."""

    area: np.ndarray | None = None
    min_separation: float = 0.0

    @classmethod
    def build(
        cls, area: list[list[float]] | np.ndarray | None = None, min_separation: float = 0.0
    ) -> Constraints:
        """Check and normalise: a simple polygon with area, oriented counter-clockwise."""
        if min_separation < 0.0 or not np.isfinite(min_separation):
            raise ValueError(f"min_separation must be finite and >= 0, got {min_separation!r}")
        if area is None:
            return cls(None, float(min_separation))
        vertices = np.asarray(area, dtype=float)
        if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 3:
            raise ValueError("area must be a list of at least 3 [east, north] vertices")
        # shapely only where there is an area: 14 ms of every plan's start-up otherwise.
        from shapely.geometry import Polygon
        from shapely.geometry.polygon import orient

        polygon = Polygon(vertices)
        if not polygon.exterior.is_simple or polygon.area <= 0.0:
            raise ValueError("area must be a simple polygon (no self-intersection) with area > 0")
        ccw = np.asarray(orient(polygon, sign=1.0).exterior.coords)[:-1]
        return cls(ccw, float(min_separation))

    @property
    def active(self) -> bool:
        """True if any constraint applies."""
        return self.area is not None or self.min_separation > 0.0

    @property
    def convex(self) -> bool:
        """True if the area is a convex polygon (or there is none)."""
        if self.area is None:
            return True
        from shapely.geometry import Polygon

        polygon = Polygon(self.area)
        return bool(np.isclose(polygon.convex_hull.area, polygon.area, rtol=1e-9))

    def scipy_constraints(self, n_vessels: int) -> list[dict[str, Any]]:
        """SLSQP inequality constraints over the flattened formation x = P.ravel()."""
        result: list[dict[str, Any]] = []
        if self.area is not None:
            result.append(area_constraint(self.area, n_vessels, convex=self.convex))
        if self.min_separation > 0.0 and n_vessels > 1:
            result.append(_separation_constraint(self.min_separation, n_vessels))
        return result


def _edges(area: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    start = area
    end = np.roll(area, -1, axis=0)
    return start, end


def area_constraint(
    area: np.ndarray, n_points: int, *, convex: bool, slack_m: np.ndarray | None = None
) -> dict[str, Any]:
    """SLSQP constraint keeping every point of x = points.ravel() (``n_points``, 2) in ``area``.

    Convex: one linear row per point and edge, the distance to the edge's line (positive inside);
    otherwise one row per point, its signed distance to the boundary. ``slack_m`` (n_points,)
    lets each point be that far outside (metres; a vessel that starts outside the area).
    """
    slack = np.zeros(n_points) if slack_m is None else np.asarray(slack_m, dtype=float)
    if not convex:
        return {
            "type": "ineq",
            "fun": lambda x: signed_distance(x.reshape(-1, 2), area)[0] + slack,
            "jac": lambda x: _block_jacobian(signed_distance(x.reshape(-1, 2), area)[1]),
        }
    start, end = _edges(area)
    direction = end - start
    length = np.linalg.norm(direction, axis=1)
    inward = np.stack([-direction[:, 1], direction[:, 0]], axis=1) / length[:, None]
    offset = np.einsum("kj,kj->k", inward, start)
    # Row (i, k): inward_k . p_i - offset_k + slack_i >= 0.
    jac = np.kron(np.eye(n_points), inward)
    row_slack = np.repeat(slack, len(offset))
    return {
        "type": "ineq",
        "fun": lambda x: (x.reshape(-1, 2) @ inward.T - offset).ravel() + row_slack,
        "jac": lambda x: jac,
    }


def _block_jacobian(per_vessel_gradient: np.ndarray) -> np.ndarray:
    n = per_vessel_gradient.shape[0]
    jac = np.zeros((n, 2 * n))
    rows = np.arange(n)
    jac[rows, 2 * rows] = per_vessel_gradient[:, 0]
    jac[rows, 2 * rows + 1] = per_vessel_gradient[:, 1]
    return jac


def _separation_constraint(separation: float, n_vessels: int) -> dict[str, Any]:
    first, second = np.triu_indices(n_vessels, k=1)
    rows = np.arange(first.size)

    def fun(x: np.ndarray) -> np.ndarray:
        p = x.reshape(-1, 2)
        delta = p[first] - p[second]
        return (np.einsum("ij,ij->i", delta, delta) - separation**2) / separation

    def jac(x: np.ndarray) -> np.ndarray:
        p = x.reshape(-1, 2)
        delta = 2.0 * (p[first] - p[second]) / separation
        out = np.zeros((first.size, 2 * n_vessels))
        out[rows, 2 * first] = delta[:, 0]
        out[rows, 2 * first + 1] = delta[:, 1]
        out[rows, 2 * second] = -delta[:, 0]
        out[rows, 2 * second + 1] = -delta[:, 1]
        return out

    return {"type": "ineq", "fun": fun, "jac": jac}


def inside_area(points: np.ndarray, area: np.ndarray) -> np.ndarray:
    """True for every point (k, 2) inside the polygon ``area`` or on its boundary."""
    import shapely

    points = np.asarray(points, dtype=float)
    polygon = shapely.Polygon(area)
    return shapely.intersects_xy(polygon, points[:, 0], points[:, 1])


def signed_distance(points: np.ndarray, area: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance, gradient): signed distance (k,) to the polygon's boundary, positive inside, metres,
    and its gradient (k, 2) with respect to each point."""
    points = np.asarray(points, dtype=float)
    start, end = _edges(np.asarray(area, dtype=float))
    direction = end - start
    rel = points[:, None, :] - start[None, :, :]
    t = np.clip(
        np.einsum("pkj,kj->pk", rel, direction) / np.einsum("kj,kj->k", direction, direction),
        0.0,
        1.0,
    )
    nearest = start[None, :, :] + t[..., None] * direction[None, :, :]
    offset = points[:, None, :] - nearest
    dist = np.linalg.norm(offset, axis=2)
    closest = np.argmin(dist, axis=1)
    rows = np.arange(points.shape[0])
    d = dist[rows, closest]
    away = offset[rows, closest] / np.where(d > 0.0, d, 1.0)[:, None]
    sign = np.where(inside_area(points, area), 1.0, -1.0)
    return sign * d, sign[:, None] * away


def violation(formation: np.ndarray, constraints: Constraints) -> float:
    """The largest constraint violation of a formation (n, 2), metres; 0 when it is feasible."""
    formation = np.asarray(formation, dtype=float)
    worst = 0.0
    if constraints.area is not None:
        distance, _ = signed_distance(formation, constraints.area)
        worst = max(worst, float(np.max(-distance, initial=0.0)))
    if constraints.min_separation > 0.0 and formation.shape[0] > 1:
        first, second = np.triu_indices(formation.shape[0], k=1)
        gaps = np.linalg.norm(formation[first] - formation[second], axis=1)
        worst = max(worst, float(np.max(constraints.min_separation - gaps, initial=0.0)))
    return worst


def sample_in_area(
    rng: np.random.Generator, count: int, area: np.ndarray, *, max_rounds: int = 1000
) -> np.ndarray:
    """``count`` points drawn uniformly inside the polygon ``area`` (rejection from its box)."""
    low, high = area.min(axis=0), area.max(axis=0)
    accepted: list[np.ndarray] = []
    have = 0
    for _ in range(max_rounds):
        candidates = rng.uniform(low, high, size=(max(2 * count, 16), 2))
        keep = candidates[inside_area(candidates, area)]
        accepted.append(keep)
        have += keep.shape[0]
        if have >= count:
            return np.concatenate(accepted)[:count]
    raise ValueError("could not sample points inside the area (is it degenerate?)")
