"""Acoustic ranging between surface vessels and AUVs: travel time, range noise, losses, outliers.

A vessel pings at ``t_send`` from where it is; the sound reaches a target at
``t_send + tau``, where the target has moved on. The true range is the 3-D distance the sound
travelled, ``r = c tau`` (c: sound speed). The measured range is ``r + w`` with
``w ~ N(0, s(r)^2)``, ``s(r) = sigma (1 + eta r^gamma)`` (docs/math.md, "Range noise"), plus, with the
outlier probability, an extra ``N(0, outlier_std^2)``. Nothing comes back beyond the modem's
maximum range, with the dropout probability, or when the result is not positive.

Every function works on all vessel-target pairs at once, arrays (n_vessels, n_targets); the random
draws come in as arguments so that the caller decides where they come from.

References
----------
docs/math.md, "Geometry and units" and "Range noise"; paper eq. (1)-(3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.limits import MAX_PING_ROUNDS
from protocol.noise import NoiseModel, range_std

__all__ = ["AcousticChannel", "Pings", "ping", "ping_times", "travel_time"]


def ping_times(duration_s: float, ping_interval_s: float) -> np.ndarray:
    """A study's ping times, seconds: 0, ``ping_interval_s``, ... while t < ``duration_s``.

    ValueError unless they are 2 rounds at least and :data:`~protocol.limits.MAX_PING_ROUNDS`
    at most (counted before any array is made).
    """
    rounds = duration_s / ping_interval_s
    if not rounds <= MAX_PING_ROUNDS:  # NaN too
        raise ValueError(
            f"duration {duration_s:g} s is {rounds:.3g} ping rounds of {ping_interval_s:g} s; a "
            f"study runs at most {MAX_PING_ROUNDS:,} ({MAX_PING_ROUNDS * ping_interval_s:g} s)"
        )
    times = np.arange(0.0, duration_s, ping_interval_s)
    if len(times) < 2:
        raise ValueError(
            f"duration must cover at least 2 ping rounds of {ping_interval_s:g} s, "
            f"got {duration_s:g} s"
        )
    return times


@dataclass(frozen=True)
class AcousticChannel:
    """The water and the modems: noise model, sound speed (m/s), range limit (m, None: none),
    probabilities of a lost ping and of an outlier, and the outliers' extra std (m)."""

    noise: NoiseModel
    sound_speed_m_s: float = 1500.0
    max_range_m: float | None = None
    dropout: float = 0.0
    outlier_probability: float = 0.0
    outlier_std_m: float = 10.0


@dataclass(frozen=True)
class Pings:
    """One ping of every vessel to every target; arrays (n_vessels, n_targets).

    ``received`` marks the pairs that produced a range; the other arrays hold values for every
    pair (meaningless where not received). Times in seconds, ranges in metres.
    """

    received: np.ndarray
    range_m: np.ndarray
    std_m: np.ndarray
    true_range_m: np.ndarray
    travel_time_s: np.ndarray


def travel_time(
    vessel_en: np.ndarray,
    target_en: np.ndarray,
    target_velocity_en: np.ndarray,
    depth_m: np.ndarray,
    sound_speed_m_s: float,
) -> np.ndarray:
    """One-way travel time tau (s) from each vessel (n_v, 2) to each moving target (n_t, 2).

    The target moves at constant velocity v while the sound travels: tau solves
    |d - v tau|^2 + depth^2 = (c tau)^2 with d = vessel - target, i.e.
    (c^2 - |v|^2) tau^2 + 2 (d . v) tau - (|d|^2 + depth^2) = 0, whose positive root is taken.
    """
    d = vessel_en[:, None, :] - target_en[None, :, :]
    v = target_velocity_en[None, :, :]
    a = sound_speed_m_s**2 - (v * v).sum(axis=-1)
    b = 2.0 * (d * v).sum(axis=-1)
    c = -((d * d).sum(axis=-1) + depth_m[None, :] ** 2)
    return (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def ping(
    vessel_en: np.ndarray,
    target_en: np.ndarray,
    target_velocity_en: np.ndarray,
    depth_m: np.ndarray,
    channel: AcousticChannel,
    uniform: np.ndarray,
    normal: np.ndarray,
) -> Pings:
    """Range every target from every vessel, with the targets' state at the send time.

    ``uniform`` (n_v, n_t, 2) holds U[0, 1) draws (dropout, outlier), ``normal`` (n_v, n_t, 2)
    standard normal draws (range noise, outlier error). The reported std is s(measured range),
    what a receiver that does not know the truth computes.
    """
    tau = travel_time(vessel_en, target_en, target_velocity_en, depth_m, channel.sound_speed_m_s)
    true_range = channel.sound_speed_m_s * tau
    outlier = uniform[..., 1] < channel.outlier_probability
    measured = (
        true_range
        + range_std(true_range, channel.noise) * normal[..., 0]
        + np.where(outlier, channel.outlier_std_m * normal[..., 1], 0.0)
    )
    received = (uniform[..., 0] >= channel.dropout) & (measured > 0.0)
    if channel.max_range_m is not None:
        received &= true_range <= channel.max_range_m
    return Pings(
        received=received,
        range_m=measured,
        std_m=range_std(np.abs(measured), channel.noise),
        true_range_m=true_range,
        travel_time_s=tau,
    )
