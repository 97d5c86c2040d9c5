"""Every target's range-only EKF, fed as ranges arrive, as array operations across the targets.

Each target has its own filter (sim.ekf): it starts from multilateration of its own first ranges
(an :class:`sim.ekf.RangeEkf` buffers them and makes the fix, never the truth), or, given a launch
fix, from that at t = 0 (:func:`launch_state`: one vessel alone can never multilaterate from where
it waits), then takes each of its ranges in time order: predict to the range's time, update
(sim.ekf.transition_packed, range_update_packed, on the packed state of all targets).
The ranges of one batch reach different targets at different times and in different numbers, so
the batch is taken in rounds: round k updates every target with its k-th earliest range at once,
with NaN (no range) for a target that has fewer. Every round's predict is known from the ranges'
times before the first: they are built for the whole batch at once, one matrix product a round.
The result is that of one RangeEkf per target fed the same ranges (to rounding), at a fraction
of the cost. A filter whose gate has refused ranges for
``lost_after_s`` without taking three in a row (sim.ekf.RefusalStreak) has lost its target: it
starts again from its latest round of ranges (sim.ekf.reinitialise).

References
----------
sim/ekf.py; docs/math.md, "The EKF".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.noise import NoiseModel
from sim.ekf import (
    DEFAULT_LOST_AFTER_S,
    ROUND_WINDOW_S,
    STATE_ROWS,
    RangeEkf,
    RefusalStreak,
    pack,
    range_update_packed,
    reinitialise,
    transition_packed,
    unpack,
)

__all__ = ["LATEST_RANGES", "RangeBatch", "TargetTracker", "launch_state"]

LATEST_RANGES = 16
"""Ranges each target's tracker keeps for a new start: more than a round of pings of a fleet."""


def launch_state(
    fix_en: np.ndarray, launch_std_m: float, initial_velocity_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """(x (..., 4), P (..., 4, 4)): filters started from launch fixes ``fix_en`` (..., 2), ENU m.

    Velocity 0; P = blockdiag(``launch_std_m``^2 I, ``initial_velocity_std``^2 I) (m, m/s).
    """
    fix = np.asarray(fix_en, dtype=float)
    x = np.concatenate([fix, np.zeros_like(fix)], axis=-1)
    P = np.zeros((*fix.shape[:-1], 4, 4))
    P[..., 0, 0] = P[..., 1, 1] = launch_std_m**2
    P[..., 2, 2] = P[..., 3, 3] = initial_velocity_std**2
    return x, P


@dataclass(frozen=True)
class RangeBatch:
    """Ranges to apply, one entry each: target index, time (s), vessel (east, north) m, range m."""

    target: np.ndarray
    time_s: np.ndarray
    vessel_en: np.ndarray
    range_m: np.ndarray


class TargetTracker:
    """The EKFs of n targets at known depths (m), with the scenario's [ekf] settings.

    With ``launch_fix_en`` (n, 2), ENU m, every filter starts there at t = 0, ``launch_std_m``
    uncertain per axis (:func:`launch_state`), instead of from its first ranges. ``rejected``
    counts each target's refused ranges, ``reinitialised`` its filter's new starts.
    """

    def __init__(
        self,
        depth_m: np.ndarray,
        noise: NoiseModel,
        *,
        process_noise: float,
        gate_probability: float,
        initial_velocity_std: float,
        launch_fix_en: np.ndarray | None = None,
        launch_std_m: float | None = None,
        lost_after_s: float = DEFAULT_LOST_AFTER_S,
    ) -> None:
        self.depth_m = np.asarray(depth_m, dtype=float)
        n = self.depth_m.size
        self.noise = noise
        self.process_noise = process_noise
        self.gate_probability = gate_probability
        self._starters: list[RangeEkf | None] = [
            RangeEkf(
                float(depth),
                noise,
                process_noise=process_noise,
                gate_probability=gate_probability,
                initial_velocity_std=initial_velocity_std,
            )
            for depth in self.depth_m
        ]
        self.initialised = np.zeros(n, dtype=bool)
        self.time_s = np.zeros(n)
        self.state = pack(np.zeros((n, 4)), np.tile(np.eye(4), (n, 1, 1)))
        """Every target's packed state (sim.ekf.pack), (14, n)."""
        self.rejected = np.zeros(n, dtype=int)
        self.reinitialised = np.zeros(n, dtype=int)
        self.initial_velocity_std = initial_velocity_std
        self.lost_after_s = lost_after_s
        self._streak = RefusalStreak.none((n,))
        self._streaking = False  # is a streak on anywhere
        # Each target's latest ranges, a ring of rows (time, vessel east, north, range): a lost
        # filter's new start.
        self._latest = np.full((LATEST_RANGES, n, 4), np.nan)
        self._written = np.zeros(n, dtype=int)
        if launch_fix_en is not None:
            if launch_std_m is None:
                raise ValueError("a launch fix needs its launch_std_m")
            self.state = pack(*launch_state(launch_fix_en, launch_std_m, initial_velocity_std))
            self.initialised[:] = True
            self._starters = [None] * n

    @property
    def x(self) -> np.ndarray:
        """The targets' states (n, 4) at :attr:`time_s`."""
        return unpack(self.state)[0]

    @property
    def P(self) -> np.ndarray:  # noqa: N802 (the covariance's name in every reference)
        """The targets' covariances (n, 4, 4) at :attr:`time_s`."""
        return unpack(self.state)[1]

    def estimate(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x (k, 4), P (k, 4, 4)) of the targets of index ``targets`` (k,), at their
        :attr:`time_s`: one unpack of their columns (new arrays)."""
        return unpack(self.state[:, targets])

    def apply(self, batch: RangeBatch) -> np.ndarray:
        """Apply a batch of ranges; returns the indices of the targets whose estimate changed.

        Within a target the ranges are taken in time order (ties by their order in the batch);
        each must be no older than the target's filter.
        """
        n = self.depth_m.size
        order = np.lexsort((batch.time_s, batch.target))
        targets = batch.target[order]
        counts = np.bincount(targets, minlength=n)
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
        rank = np.arange(targets.size) - starts[targets]
        # Round k, target j: the batch entry of that target's k-th range, gathered once per batch.
        entry = np.full((int(counts.max(initial=0)), n), -1)
        entry[rank, targets] = order
        heard = entry >= 0
        time_s = batch.time_s[entry]
        if heard.size and (heard[0] & self.initialised & (time_s[0] < self.time_s)).any():
            raise ValueError("a range is older than its target's estimate")
        # Every round's predict, built at once: a target's filter is at its previous range's
        # time (a filter that starts in a round is at that range's time); no range, no change.
        previous_s = np.concatenate((self.time_s[None], time_s[:-1]))
        rounds = _Rounds(
            time_s,
            batch.vessel_en[entry],
            np.where(heard, batch.range_m[entry], np.nan),
            *transition_packed(np.where(heard, time_s - previous_s, 0.0), self.process_noise),
        )
        started = np.zeros(n, dtype=bool)
        if self.initialised.all():  # every filter tracks (after the first pings): take them all
            took = heard
            for k in range(len(heard)):
                self._update(rounds, took, k, rounds.range_m[k])
            self._remember(rounds, took)
            return np.flatnonzero(took.any(axis=0))
        took = np.zeros_like(heard)  # the ranges the filters took (the starts' are not theirs)
        for k, in_round in enumerate(heard):
            took[k] = in_round & self.initialised
            if not self.initialised.all():
                for target in np.flatnonzero(in_round & ~self.initialised):
                    self._start(int(target), batch, int(entry[k, target]))
                    if self.initialised[target]:  # at this range's time: no predict now
                        started[target] = True
                        rounds.transition[k, target] = np.eye(STATE_ROWS)
                        rounds.offset[k, target] = 0.0
            if took[k].any():
                self._update(rounds, took, k, np.where(took[k], rounds.range_m[k], np.nan))
        self._remember(rounds, took)
        return np.flatnonzero(took.any(axis=0) | started)

    def _start(self, target: int, batch: RangeBatch, entry: int) -> None:
        starter = self._starters[target]
        assert starter is not None
        starter.update(float(batch.time_s[entry]), batch.vessel_en[entry], batch.range_m[entry])
        if starter.initialised:
            x, P = starter.estimate()
            self.state[:, target] = pack(x, P)
            assert starter.time_s is not None
            self.time_s[target] = starter.time_s
            self.initialised[target] = True
            self._starters[target] = None

    def _update(self, rounds: _Rounds, took: np.ndarray, k: int, range_m: np.ndarray) -> None:
        """Round k's ranges ``range_m`` (m) of the targets that take them (``took[k]``); the
        others predict by 0 s and take none (NaN in ``range_m``)."""
        vectorised = took[k]
        # M s + c for every target's state s at once (sim.ekf.transition_packed), made (14, n)
        # contiguous: the update's twenty-odd row operations run faster on it than on a view
        predicted = np.ascontiguousarray(
            (np.matmul(rounds.transition[k], self.state.T[..., None])[..., 0] + rounds.offset[k]).T
        )
        self.state, _nis, accepted = range_update_packed(
            predicted,
            rounds.vessel_en[k],
            self.depth_m,
            range_m,
            self.noise,
            gate_probability=self.gate_probability,
        )
        time_s = np.where(vectorised, rounds.time_s[k], self.time_s)
        self.time_s = time_s
        refused = vectorised & ~accepted
        # With no streak on and no range refused, the streaks stay as they are (none).
        if not (self._streaking or refused.any()):
            return
        self.rejected += refused
        self._streak = self._streak.after(time_s, vectorised, accepted)
        self._streaking = bool(np.isfinite(self._streak.since_s).any())
        for target in np.flatnonzero(self._streak.lost(time_s, self.lost_after_s)):
            self._reinitialise(int(target), rounds, took, k)

    def _remember(self, rounds: _Rounds, took: np.ndarray) -> None:
        """Write the ranges the filters took into each target's ring of its latest."""
        written = np.cumsum(took, axis=0)  # a range's count in its target's batch, from 1
        latest = took & (written > written[-1] - LATEST_RANGES) if took.size else took
        k, target = np.nonzero(latest)
        slot = (self._written[target] + written[k, target] - 1) % LATEST_RANGES
        self._latest[slot, target] = np.column_stack(
            [rounds.time_s[k, target], rounds.vessel_en[k, target], rounds.range_m[k, target]]
        )
        if took.size:
            self._written += written[-1]

    def _reinitialise(self, target: int, rounds: _Rounds, took: np.ndarray, k: int) -> None:
        """Start a lost filter again from its latest round of ranges (this batch's up to round k
        after the ring's)."""
        kept = took[: k + 1, target]
        ranges = np.concatenate(
            [
                np.roll(self._latest[:, target], -self._written[target], axis=0),  # oldest first
                np.column_stack(
                    [
                        rounds.time_s[: k + 1, target][kept],
                        rounds.vessel_en[: k + 1, target][kept],
                        rounds.range_m[: k + 1, target][kept],
                    ]
                ),
            ]
        )[-LATEST_RANGES:]
        latest = ranges[ranges[:, 0] > np.nanmax(ranges[:, 0]) - ROUND_WINDOW_S]
        x, P = unpack(self.state[:, target])
        x, P = reinitialise(
            x,
            P,
            latest[:, 1:3],
            latest[:, 3],
            float(self.depth_m[target]),
            self.noise,
            initial_velocity_std=self.initial_velocity_std,
        )
        self.state[:, target] = pack(x, P)
        self._streak = self._streak.ended(np.arange(self.depth_m.size) == target)
        self._streaking = bool(np.isfinite(self._streak.since_s).any())
        self.reinitialised[target] += 1


@dataclass(frozen=True)
class _Rounds:
    """A batch's ranges by round (first axis) and target (second): times (s), vessel (east, north)
    m, ranges m (times and positions meaningless where a target has no k-th range)."""

    time_s: np.ndarray
    vessel_en: np.ndarray
    range_m: np.ndarray
    """NaN where a target has no k-th range."""
    transition: np.ndarray
    """Each round's predict of each target, M (rounds, n, 14, 14) (sim.ekf.transition_packed)."""
    offset: np.ndarray
    """... and its c (rounds, n, 14)."""
