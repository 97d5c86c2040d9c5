"""Checks of planned paths against what a boat can follow (formation.paths.followable_limits)."""

from __future__ import annotations

import numpy as np

_MOVING_M = 0.01  # a leg shorter than this holds still: the vessel may turn freely (a pivot)


def leg_speeds(paths: np.ndarray, step_s: float) -> np.ndarray:
    """Each leg's speed, m/s (n, K), of ``paths`` (n, K + 1, 2) ENU metres ``step_s`` apart."""
    return np.linalg.norm(np.diff(paths, axis=1), axis=-1) / step_s


def turns_deg(paths: np.ndarray, headings_deg: np.ndarray) -> np.ndarray:
    """The heading changes of ``paths`` (n, K + 1, 2) ENU metres, degrees, flat: from each
    vessel's heading (degrees clockwise from north) into its first leg, then from leg to leg;
    between legs that move only."""
    heading = np.radians(np.asarray(headings_deg, dtype=float))
    before = np.stack([np.sin(heading), np.cos(heading)], axis=-1)[:, None]
    legs = np.concatenate([before, np.diff(paths, axis=1)], axis=1)
    a, b = legs[:, :-1], legs[:, 1:]
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    moving = (na > _MOVING_M) & (nb > _MOVING_M)
    cosine = np.einsum("nkc,nkc->nk", a, b)[moving] / (na * nb)[moving]
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
