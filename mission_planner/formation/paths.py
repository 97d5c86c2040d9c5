"""Where planned vessel paths may go: speed and turn rate per step, the area, the separation.

A plan is x = paths.ravel() with ``paths`` (K, n, 2), vessel i's planned positions at steps
k = 1..K (ENU metres, ``step_s`` apart), from its present position p_i(0). Each constraint is
g(x) >= 0 with its Jacobian, in the form ``scipy.optimize.minimize(method="SLSQP")`` takes
(docs/math.md, "The horizon constraints"):

- speed: |p_i(k) - p_i(k-1)| <= v_i T, as ((v_i T)^2 - |d|^2) / (v_i T) >= 0 per vessel and step;
- turn rate, only where it binds (omega_i T < 180 degrees): consecutive legs d, d' (and the present
  heading before the first leg) at most omega_i T apart, d.d' - cos(omega_i T) |d| |d'| >= 0,
  scaled by (v_i T)^2; a vessel that holds still may turn freely;
- area: every planned position inside the polygon; a vessel that starts outside may be outside at
  step k by max(0, D_i - a k v_i T), D_i its distance outside now: it heads in at a = 80 % of its
  top speed at least (at top speed exactly the area and speed rows would meet head-on, leaving the
  solver no room);
- separation: every pair at least s apart at each step, (|p_i - p_l|^2 - s_k^2) / s >= 0, with
  s_k = min(s, |p_i(0) - p_l(0)| + b min(v_i, v_l) k T), b = 0.5, for vessels that start closer
  (several pairs may have to open at once); pairs that cannot come within s during the horizon
  are left out.

A vessel that stops may turn freely (a pivot turn): the turn rate binds between legs that move.

:func:`followable_limits` gives the speed and turn rate a plan is made with from each vessel's own:
the one rule of the daemon, the solve service and `mission-planner plan` (docs/math.md, "The
horizon constraints").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mission_planner.formation.constraints import (
    Constraints,
    area_constraint,
    signed_distance,
)

__all__ = [
    "ENTRY_SPEED_FRACTION",
    "FOLLOW_SPEED_FRACTION",
    "FOLLOW_TURN_PER_STEP_DEG",
    "SEPARATION_OPENING_FRACTION",
    "PathLimits",
    "followable_limits",
]

FOLLOW_SPEED_FRACTION = 0.8
"""The fraction of its top speed a vessel's path is planned at: the rest lets it catch up after a
turn the path takes at once and after the delay before a new path reaches it (service/guided.py)."""

FOLLOW_TURN_PER_STEP_DEG = 180.0
"""The largest turn a path is planned with from one leg to the next, and from the vessel's heading
into the first, degrees: any, so that a vessel's own turn rate is the limit where it is lower. At
90 degrees (a path that doubles back leaves a boat under way 15-20 m behind) the closed loop on
single-beacon lost its AUV when it turned back (`mission-planner demo --scenario single-beacon
--speed 10 --duration 900`: final EKF error 436 m; at 180: 2.3 m, the boat as close to its path,
1.4 m on average)."""

ENTRY_SPEED_FRACTION = 0.8
"""The least fraction of its top speed at which a vessel outside the area must head into it."""

SEPARATION_OPENING_FRACTION = 0.5
"""The least rate at which two vessels that start too close must open their gap: this fraction of
the slower one's top speed (several pairs may have to open at once)."""


def followable_limits(
    max_speed: np.ndarray, max_turn_rate: np.ndarray | None, step_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The speed v_i (m/s) and turn rate omega_i (deg/s) each vessel's path is planned with, (n,)
    each, from its top speed ``max_speed`` (n,) m/s and turn rate ``max_turn_rate`` (n,) deg/s
    (None: not known) at ``step_s`` seconds a step (docs/math.md, "The horizon constraints"):

        v_i = FOLLOW_SPEED_FRACTION max_speed_i,
        omega_i = min(max_turn_rate_i, FOLLOW_TURN_PER_STEP_DEG / step_s).
    """
    speed = FOLLOW_SPEED_FRACTION * np.asarray(max_speed, dtype=float)
    turn = np.full(speed.shape, FOLLOW_TURN_PER_STEP_DEG / step_s)
    if max_turn_rate is not None:
        turn = np.minimum(turn, np.asarray(max_turn_rate, dtype=float))
    return speed, turn


def _legs(start: np.ndarray, paths: np.ndarray) -> np.ndarray:
    """d(k) = p(k) - p(k-1), (K, n, 2), with p(0) = ``start`` (n, 2)."""
    return np.diff(np.concatenate([start[None], paths]), axis=0)


@dataclass(frozen=True)
class PathLimits:
    """What bounds the paths of n vessels: ``max_speed`` (n,) m/s, ``max_turn_rate`` (n,) deg/s
    or None (no limit), the present ``heading_deg`` (n,) clockwise from north or None (free first
    leg), ``step_s`` seconds, and the area and separation of ``constraints``."""

    max_speed: np.ndarray
    max_turn_rate: np.ndarray | None
    heading_deg: np.ndarray | None
    step_s: float
    constraints: Constraints

    @property
    def reach_m(self) -> np.ndarray:
        """v_i T: the farthest each vessel goes in one step, metres (n,)."""
        return self.max_speed * self.step_s

    @property
    def _entry_m(self) -> np.ndarray:
        return ENTRY_SPEED_FRACTION * self.reach_m

    def _turn_cosine(self) -> np.ndarray | None:
        """cos(omega_i T) per vessel (n,), or None when no vessel's turn rate binds in a step."""
        if self.max_turn_rate is None:
            return None
        turn = np.minimum(self.max_turn_rate * self.step_s, 180.0)
        if np.all(turn >= 180.0):
            return None
        return np.cos(np.radians(turn))

    def motion_constraints(self, start: np.ndarray, steps: int) -> list[dict[str, Any]]:
        """SLSQP inequality constraints of speed and turn rate on x = paths.ravel(), paths
        (``steps``, n, 2) from ``start`` (n, 2): few rows (n K each), and often active."""
        result = [self._speed_constraint(start, steps)]
        cosine = self._turn_cosine()
        if cosine is not None:
            result.append(self._turn_constraint(start, steps, cosine))
        return result

    def placement_constraints(self, start: np.ndarray, steps: int) -> list[dict[str, Any]]:
        """SLSQP inequality constraints of area and separation on x = paths.ravel() (as
        :meth:`motion_constraints`): rows in metres, many of them (per step: points x edges,
        pairs), most of them far from active."""
        n = start.shape[0]
        result = []
        area = self.constraints.area
        if area is not None:
            outside = np.maximum(-signed_distance(start, area)[0], 0.0)
            k = np.arange(1, steps + 1)[:, None]
            slack = np.maximum(outside[None, :] - k * self._entry_m[None, :], 0.0)
            result.append(
                area_constraint(
                    area, steps * n, convex=self.constraints.convex, slack_m=slack.ravel()
                )
            )
        separation = self._separation_constraint(start, steps)
        if separation is not None:
            result.append(separation)
        return result

    def _speed_constraint(self, start: np.ndarray, steps: int) -> dict[str, Any]:
        n = start.shape[0]
        reach = np.broadcast_to(self.reach_m, (steps, n)).ravel()
        rows = np.arange(steps * n)
        columns = 2 * rows  # x index of p_i(k) for row (k, i)

        def fun(x: np.ndarray) -> np.ndarray:
            d = _legs(start, x.reshape(steps, n, 2)).reshape(-1, 2)
            return (reach * reach - np.einsum("ij,ij->i", d, d)) / reach

        def jac(x: np.ndarray) -> np.ndarray:
            d = _legs(start, x.reshape(steps, n, 2)).reshape(-1, 2)
            slope = -2.0 * d / reach[:, None]
            out = np.zeros((steps * n, 2 * steps * n))
            out[rows, columns] = slope[:, 0]
            out[rows, columns + 1] = slope[:, 1]
            later = rows[n:]  # p_i(k-1) is a decision for k >= 2
            out[later, columns[later] - 2 * n] = -slope[n:, 0]
            out[later, columns[later] - 2 * n + 1] = -slope[n:, 1]
            return out

        return {"type": "ineq", "fun": fun, "jac": jac}

    def _heading_legs(self) -> np.ndarray | None:
        """The present heading as a leg of one step's reach, (1, n, 2), or None."""
        if self.heading_deg is None:
            return None
        heading = np.radians(self.heading_deg)
        return (np.stack([np.sin(heading), np.cos(heading)], axis=-1) * self.reach_m[:, None])[None]

    def _turn_constraint(self, start: np.ndarray, steps: int, cosine: np.ndarray) -> dict[str, Any]:
        n = start.shape[0]
        heading = self._heading_legs()
        scale = self.reach_m**2

        def pairs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            legs = _legs(start, x.reshape(steps, n, 2))
            if heading is not None:
                legs = np.concatenate([heading, legs])
            return legs[:-1], legs[1:]  # (P, n, 2) each: leg before, leg after

        def fun(x: np.ndarray) -> np.ndarray:
            before, after = pairs(x)
            dot = np.einsum("pnk,pnk->pn", before, after)
            norms = np.linalg.norm(before, axis=-1) * np.linalg.norm(after, axis=-1)
            return ((dot - cosine * norms) / scale).ravel()

        def jac(x: np.ndarray) -> np.ndarray:
            before, after = pairs(x)
            nb = np.linalg.norm(before, axis=-1, keepdims=True)
            na = np.linalg.norm(after, axis=-1, keepdims=True)
            c = cosine[:, None]
            # d/d(before) = after - cos |after| before / |before|, and the same the other way round
            d_before = (after - c * na * before / np.where(nb > 0.0, nb, 1.0)) / scale[:, None]
            d_after = (before - c * nb * after / np.where(na > 0.0, na, 1.0)) / scale[:, None]
            count = before.shape[0]
            out = np.zeros((count, n, steps, n, 2))
            vessel = np.arange(n)
            first_leg = 0 if heading is None else 1  # index in `pairs` of the leg d(1)
            for p in range(count):
                leg_after = (
                    p + 1 - first_leg + 1
                )  # the step k of the leg after: d(k) = p(k) - p(k-1)
                _add_leg(out[p], vessel, leg_after, d_after[p])
                if heading is None or p > 0:
                    _add_leg(out[p], vessel, leg_after - 1, d_before[p])
            return out.reshape(count * n, steps * n * 2)

        return {"type": "ineq", "fun": fun, "jac": jac}

    def _separation_pairs(self, start: np.ndarray, steps: int) -> tuple[np.ndarray, ...] | None:
        """(first, second, required (K, P)): the pairs that may come within the separation."""
        separation = self.constraints.min_separation
        n = start.shape[0]
        if separation <= 0.0 or n < 2:
            return None
        first, second = np.triu_indices(n, k=1)
        gap = np.linalg.norm(start[first] - start[second], axis=1)
        near = gap - steps * (self.reach_m[first] + self.reach_m[second]) < separation
        if not near.any():
            return None
        first, second, gap = first[near], second[near], gap[near]
        closing = SEPARATION_OPENING_FRACTION * np.minimum(
            self.reach_m[first], self.reach_m[second]
        )
        k = np.arange(1, steps + 1)[:, None]
        required = np.minimum(separation, gap[None, :] + k * closing[None, :])
        return first, second, required

    def _separation_constraint(self, start: np.ndarray, steps: int) -> dict[str, Any] | None:
        found = self._separation_pairs(start, steps)
        if found is None:
            return None
        first, second, required = found
        n = start.shape[0]
        separation = self.constraints.min_separation
        pairs = first.size
        rows = np.arange(steps * pairs)
        step = rows // pairs
        column_first = 2 * (step * n + np.tile(first, steps))
        column_second = 2 * (step * n + np.tile(second, steps))

        def fun(x: np.ndarray) -> np.ndarray:
            p = x.reshape(steps, n, 2)
            delta = p[:, first] - p[:, second]
            return ((np.einsum("kpj,kpj->kp", delta, delta) - required**2) / separation).ravel()

        def jac(x: np.ndarray) -> np.ndarray:
            p = x.reshape(steps, n, 2)
            delta = (2.0 * (p[:, first] - p[:, second]) / separation).reshape(-1, 2)
            out = np.zeros((steps * pairs, 2 * steps * n))
            out[rows, column_first] = delta[:, 0]
            out[rows, column_first + 1] = delta[:, 1]
            out[rows, column_second] = -delta[:, 0]
            out[rows, column_second + 1] = -delta[:, 1]
            return out

        return {"type": "ineq", "fun": fun, "jac": jac}

    def violation(self, start: np.ndarray, paths: np.ndarray) -> float:
        """The largest violation of the speed, area and separation limits by ``paths`` (K, n, 2),
        metres (0 when they hold): speed excess per step, distance outside the area beyond the
        allowance, separation deficit."""
        steps, n = paths.shape[:2]
        legs = np.linalg.norm(_legs(start, paths), axis=-1)
        worst = float(np.max(legs - self.reach_m[None, :], initial=0.0))
        area = self.constraints.area
        if area is not None:
            outside = np.maximum(-signed_distance(start, area)[0], 0.0)
            k = np.arange(1, steps + 1)[:, None]
            allowed = np.maximum(outside[None, :] - k * self._entry_m[None, :], 0.0)
            distance = signed_distance(paths.reshape(-1, 2), area)[0].reshape(steps, n)
            worst = max(worst, float(np.max(-distance - allowed, initial=0.0)))
        found = self._separation_pairs(start, steps)
        if found is not None:
            first, second, required = found
            gaps = np.linalg.norm(paths[:, first] - paths[:, second], axis=-1)
            worst = max(worst, float(np.max(required - gaps, initial=0.0)))
        return worst

    def turns_deg(self, start: np.ndarray, paths: np.ndarray) -> np.ndarray:
        """The heading change into each leg, (K, n) degrees: from the present heading into the
        first leg (0 when it is not known) and between consecutive legs; 0 where a leg is empty."""
        legs = _legs(start, paths)
        heading = self._heading_legs()
        before = np.concatenate([legs[:1] if heading is None else heading, legs[:-1]])
        dot = np.einsum("knj,knj->kn", before, legs)
        norms = np.linalg.norm(before, axis=-1) * np.linalg.norm(legs, axis=-1)
        cosine = np.where(norms > 0.0, dot / np.where(norms > 0.0, norms, 1.0), 1.0)
        return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def _add_leg(out: np.ndarray, vessel: np.ndarray, step: int, slope: np.ndarray) -> None:
    """Add the derivative ``slope`` (n, 2) with respect to leg d(step) into ``out`` (n, K, n, 2):
    +slope on p(step), -slope on p(step - 1) where that is a decision (step >= 2)."""
    out[vessel, step - 1, vessel] += slope
    if step >= 2:
        out[vessel, step - 2, vessel] -= slope
