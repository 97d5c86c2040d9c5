"""Which vessel takes which slot: F does not depend on it, the travel does.

References
----------
scipy.optimize.linear_sum_assignment (Crouse 2016, the shortest augmenting path method).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["assign_slots"]


def assign_slots(current: np.ndarray, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ordered slots, travel): slot i for vessel i such that the total straight-line travel is least.

    Parameters
    ----------
    current : (n, 2) array
        The vessels' present positions, ENU metres.
    slots : (n, 2) array
        The formation's positions in any order, ENU metres.

    Returns
    -------
    ordered : (n, 2) array
        ``slots`` reordered so that row i is vessel i's slot.
    travel : (n,) array
        Each vessel's distance to its slot, metres.
    """
    current = np.asarray(current, dtype=float)
    slots = np.asarray(slots, dtype=float)
    if current.shape != slots.shape or current.ndim != 2 or current.shape[1] != 2:
        raise ValueError(
            f"current and slots must both have shape (n, 2), got {current.shape} and {slots.shape}"
        )
    cost = np.linalg.norm(current[:, None, :] - slots[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    ordered = slots[cols[np.argsort(rows)]]
    return ordered, cost[rows, cols][np.argsort(rows)]
