"""Mirror ambiguity: vessels nearly on one line cannot tell a target from its mirror image.

Ranges from vessels on a line are the same for a target and for its reflection across that line.
F, a local measure (the FIM at the target), does not see it, and for shallow targets under noise
that grows fast with range its optimum can be three vessels nearly in a line through the
targets: every filter then settles on mirror images metres away. These functions measure how well
one round of ranges tells each target from its mirror image across the vessels' principal axis;
the global method keeps a formation that cannot only when none of its local solves can.

References
----------
docs/math.md, "Mirror ambiguity".
"""

from __future__ import annotations

import numpy as np

from mission_planner.formation.fim import crlb_rmse
from mission_planner.formation.noise import NoiseModel, range_std, range_taper

__all__ = ["MIRROR_MARGIN", "mirror_ambiguous", "mirror_images", "mirror_margin"]

MIRROR_MARGIN = 3.0
"""Least margin, in range standard deviations of one round, between a target and its mirror."""


def mirror_images(vessels: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Each target (m, 2) reflected across the vessels' principal axis: the line through their
    centroid along the leading right singular vector of their centred positions (n, 2)."""
    vessels = np.asarray(vessels, dtype=float)
    targets = np.asarray(targets, dtype=float)
    centre = vessels.mean(axis=0)
    _, _, vt = np.linalg.svd(vessels - centre)
    normal = np.array([-vt[0, 1], vt[0, 0]])
    offset = (targets - centre) @ normal
    return targets - 2.0 * offset[:, None] * normal


def mirror_margin(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray | float,
    noise: NoiseModel,
    *,
    max_range: float | None = None,
) -> np.ndarray:
    """How many range standard deviations one round of ranges puts between each target and its
    mirror image (:func:`mirror_images`), shape (m,):

        margin_j = sqrt(sum_i tau(r_ij) ((r_ij - r'_ij) / s(r_ij))^2)

    with r_ij and r'_ij the slant ranges from vessel i to target j and to its image, s the range
    noise and tau the modem-range taper (docs/math.md, "Mirror ambiguity")."""
    vessels = np.asarray(vessels, dtype=float)
    targets = np.asarray(targets, dtype=float)
    images = mirror_images(vessels, targets)
    return _margin(vessels, targets, images, _depths(depth_m, targets), noise, max_range)


def mirror_ambiguous(
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray | float,
    noise: NoiseModel,
    *,
    full_gaussian: bool = False,
    max_range: float | None = None,
) -> np.ndarray:
    """True (shape (m,)) for the targets that a formation of three or more vessels leaves mirror
    ambiguous: the margin is under MIRROR_MARGIN while the image lies farther than MIRROR_MARGIN
    CRLB RMSEs from the target (an image that close costs no more than the noise does). Two
    vessels are always on a line: nothing to choose, nothing flagged."""
    vessels = np.asarray(vessels, dtype=float)
    targets = np.asarray(targets, dtype=float)
    if vessels.shape[0] < 3:
        return np.zeros(targets.shape[0], dtype=bool)
    depth = _depths(depth_m, targets)
    images = mirror_images(vessels, targets)
    margin = _margin(vessels, targets, images, depth, noise, max_range)
    apart_m = np.linalg.norm(images - targets, axis=1)
    bound_m = crlb_rmse(
        vessels, targets, depth, noise, full_gaussian=full_gaussian, max_range=max_range
    )
    with np.errstate(invalid="ignore"):
        return (margin < MIRROR_MARGIN) & (apart_m > MIRROR_MARGIN * bound_m)


def _depths(depth_m: np.ndarray | float, targets: np.ndarray) -> np.ndarray:
    return np.broadcast_to(np.asarray(depth_m, dtype=float), (targets.shape[0],))


def _margin(
    vessels: np.ndarray,
    targets: np.ndarray,
    images: np.ndarray,
    depth: np.ndarray,
    noise: NoiseModel,
    max_range: float | None,
) -> np.ndarray:
    """:func:`mirror_margin` for the ``images`` already reflected."""

    def slant(points: np.ndarray) -> np.ndarray:
        horizontal = np.linalg.norm(vessels[:, None, :] - points[None, :, :], axis=-1)
        return np.hypot(horizontal, depth[None, :])

    ranges = slant(targets)
    weight, _ = range_taper(ranges, max_range)
    residual = (ranges - slant(images)) / range_std(ranges, noise)
    return np.sqrt(np.sum(weight * residual * residual, axis=0))
