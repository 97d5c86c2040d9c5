"""Which valid estimates the planner believes, and how often an operator may ask: pure logic.

:class:`EstimateGate` judges each decoded TargetEstimate against the last one accepted for its
target:

- ``future``: its time is more than ``future_s`` ahead of the reference clock (the simulator's
  clock when one is heard, else UNIX time): refused, so that one estimate stamped 1e12 cannot
  make every real one look old;
- ``uncertain``: the covariance's largest standard deviation exceeds ``max_std_m``: refused, it
  says nothing about where the target is;
- ``jump``: it lies farther from the last accepted estimate than the target's ``max_speed`` over
  the time between them, by more than JUMP_GATE_SIGMA standard deviations of both covariances
  along the jump: refused (the gate widens as time passes, so a target that really moved is
  taken again once its speed limit explains the distance);
- ``stale``: older than the last accepted one (out of order, or repeated late): counted, not used;
- ``restarted``: older by more than ``restart_s``, twice in a row and in order (a tracker or the
  simulator that restarted, its clock back at zero): logged, counted, and used from then on.

:class:`RateLimiter` is a token bucket for operator requests.

References
----------
README.md, "The planner daemon" and "Security".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from protocol.messages import TargetEstimate

__all__ = ["JUMP_GATE_SIGMA", "EstimateGate", "RateLimiter", "Verdict", "largest_std"]

JUMP_GATE_SIGMA = 5.0
"""How many standard deviations (of both estimates, along the jump) a jump may exceed the
target's speed limit by: beyond 5 sigma a Gaussian tracker is wrong, not unlucky."""


class Verdict(StrEnum):
    """What became of one valid estimate."""

    ACCEPTED = "accepted"
    RESTARTED = "restarted"
    STALE = "stale"
    FUTURE = "future"
    UNCERTAIN = "uncertain"
    JUMP = "jump"

    @property
    def used(self) -> bool:
        """True if the estimate becomes its target's latest."""
        return self in (Verdict.ACCEPTED, Verdict.RESTARTED)

    @property
    def refused(self) -> bool:
        """True if the estimate counts as rejected input (a cause in ``status``)."""
        return self in (Verdict.FUTURE, Verdict.UNCERTAIN, Verdict.JUMP)


def largest_std(covariance: tuple[tuple[float, float], tuple[float, float]]) -> float:
    """sqrt of the largest eigenvalue of a symmetric 2x2 covariance, metres (inf on overflow)."""
    (a, b), (_, d) = covariance
    half = (a - d) / 2.0
    # lambda_max = (a + d) / 2 + sqrt(((a - d) / 2)^2 + b^2); products, not **, so that 1e300
    # overflows to inf instead of raising.
    return math.sqrt(max((a + d) / 2.0 + math.sqrt(half * half + b * b), 0.0))


def _along(
    covariance: tuple[tuple[float, float], tuple[float, float]], ue: float, un: float
) -> float:
    """u' P u: the variance of a covariance along the unit vector (ue, un)."""
    (a, b), (_, d) = covariance
    return a * ue * ue + 2.0 * b * ue * un + d * un * un


@dataclass
class _Track:
    last: TargetEstimate
    restart_candidate: TargetEstimate | None = None


class EstimateGate:
    """The judge of every target's estimates (see the module docstring); not thread-safe."""

    def __init__(
        self,
        max_speed_m_s: dict[str, float],
        *,
        future_s: float,
        restart_s: float,
        max_std_m: float,
    ) -> None:
        self._max_speed = dict(max_speed_m_s)
        self._future_s = future_s
        self._restart_s = restart_s
        self._max_std_m = max_std_m
        self._tracks: dict[str, _Track] = {}

    def judge(self, estimate: TargetEstimate, reference_time: float) -> Verdict:
        """The verdict on ``estimate``; a used one becomes its target's last accepted."""
        if estimate.time > reference_time + self._future_s:
            return Verdict.FUTURE
        if not largest_std(estimate.covariance) <= self._max_std_m:
            return Verdict.UNCERTAIN
        track = self._tracks.get(estimate.target)
        if track is None:
            self._tracks[estimate.target] = _Track(estimate)
            return Verdict.ACCEPTED
        if estimate.time < track.last.time - self._restart_s:
            candidate = track.restart_candidate
            if (
                candidate is not None
                and estimate.time >= candidate.time
                and self._explained(candidate, estimate)
            ):
                self._tracks[estimate.target] = _Track(estimate)
                return Verdict.RESTARTED
            track.restart_candidate = estimate
            return Verdict.STALE
        track.restart_candidate = None
        if estimate.time < track.last.time:
            return Verdict.STALE
        if not self._explained(track.last, estimate):
            return Verdict.JUMP
        track.last = estimate
        return Verdict.ACCEPTED

    def _explained(self, before: TargetEstimate, after: TargetEstimate) -> bool:
        """True if ``after`` is within reach of ``before``: speed limit times the time between
        them, plus JUMP_GATE_SIGMA standard deviations of both along the jump."""
        de, dn = after.east - before.east, after.north - before.north
        distance = math.hypot(de, dn)
        reach = self._max_speed[after.target] * abs(after.time - before.time)
        if distance <= reach:
            return True
        ue, un = de / distance, dn / distance
        variance = _along(before.covariance, ue, un) + _along(after.covariance, ue, un)
        return distance - reach <= JUMP_GATE_SIGMA * math.sqrt(max(variance, 0.0))


class RateLimiter:
    """A token bucket: ``per_minute`` requests a minute on average, bursts of up to as many."""

    def __init__(self, per_minute: int, now_s: float) -> None:
        self._capacity = float(per_minute)
        self._rate_per_s = per_minute / 60.0
        self._tokens = self._capacity
        self._at = now_s

    def allow(self, now_s: float) -> bool:
        """Take one token at ``now_s`` (monotonic seconds) if there is one."""
        self._tokens = min(self._capacity, self._tokens + (now_s - self._at) * self._rate_per_s)
        self._at = now_s
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True

    def wait_s(self) -> float:
        """Seconds until the next token, from the last call."""
        return max(0.0, (1.0 - self._tokens) / self._rate_per_s)
