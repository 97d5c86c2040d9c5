"""EstimateGate and RateLimiter: which valid estimates the planner believes (no sockets)."""

from __future__ import annotations

import pytest

from mission_planner.service.ingest import EstimateGate, RateLimiter, Verdict, largest_std
from protocol.messages import TargetEstimate

NOW = 1000.0


def estimate(time: float, east: float = 0.0, north: float = 0.0, variance: float = 0.25):
    return TargetEstimate(
        target="auv1",
        time=time,
        east=east,
        north=north,
        depth=50.0,
        covariance=((variance, 0.0), (0.0, variance)),
    )


def gate(**limits) -> EstimateGate:
    options = {"future_s": 5.0, "restart_s": 10.0, "max_std_m": 100.0, **limits}
    return EstimateGate({"auv1": 2.0}, **options)


def test_an_auv_moving_at_its_speed_is_followed_every_second():
    judge = gate()
    verdicts = [judge.judge(estimate(t, east=1.9 * t), NOW) for t in range(0, 60)]
    assert set(verdicts) == {Verdict.ACCEPTED}


@pytest.mark.parametrize(
    ("second", "verdict"),
    [
        (estimate(NOW + 6.0), Verdict.FUTURE),
        (estimate(1e12), Verdict.FUTURE),
        (estimate(1.0, variance=101.0**2), Verdict.UNCERTAIN),
        (estimate(1.0, variance=1e300), Verdict.UNCERTAIN),
        (estimate(4.0, east=10_000.0), Verdict.JUMP),
        # 10 m in 1 s at 2 m/s: 8 m too far, within 5 sigma of both along it (5 sqrt(4.25) m).
        (estimate(1.0, east=10.0, variance=4.0), Verdict.ACCEPTED),
        (estimate(1.0, east=10.0, variance=0.25), Verdict.JUMP),
        (estimate(-5.0), Verdict.STALE),
    ],
    ids=["future", "1e12", "over-max-std", "1e300", "10-km", "noisy-ok", "sharp-jump", "older"],
)
def test_the_second_estimate_of_a_target(second, verdict):
    judge = gate()
    assert judge.judge(estimate(0.0), NOW) is Verdict.ACCEPTED
    assert judge.judge(second, NOW) is verdict


def test_a_jump_is_taken_once_the_speed_limit_explains_it():
    judge = gate()
    judge.judge(estimate(0.0), NOW)
    assert judge.judge(estimate(10.0, east=100.0), NOW) is Verdict.JUMP
    assert judge.judge(estimate(60.0, east=100.0), NOW) is Verdict.ACCEPTED  # 100 m in 60 s


def test_a_source_whose_clock_went_back_is_taken_as_restarted_on_the_second_estimate():
    judge = gate()
    judge.judge(estimate(500.0, east=30.0), NOW)
    assert judge.judge(estimate(0.0, east=-40.0), NOW) is Verdict.STALE  # one stray: not yet
    assert judge.judge(estimate(1.0, east=-39.0), NOW) is Verdict.RESTARTED
    assert judge.judge(estimate(2.0, east=-38.0), NOW) is Verdict.ACCEPTED


def test_a_lone_old_estimate_is_no_restart():
    judge = gate()
    judge.judge(estimate(500.0), NOW)
    assert judge.judge(estimate(0.0, east=-40.0), NOW) is Verdict.STALE
    assert judge.judge(estimate(501.0), NOW) is Verdict.ACCEPTED
    assert judge.judge(estimate(1.0, east=-40.0), NOW) is Verdict.STALE


def test_largest_std_is_the_major_axis():
    assert largest_std(((4.0, 0.0), (0.0, 1.0))) == pytest.approx(2.0)
    assert largest_std(((2.0, 1.0), (1.0, 2.0))) == pytest.approx(3.0**0.5)
    assert largest_std(((1e300, 0.0), (0.0, 1e300))) > 1e149


def test_the_rate_limiter_takes_bursts_then_one_per_interval():
    limiter = RateLimiter(6, 0.0)
    assert [limiter.allow(0.0) for _ in range(7)] == [True] * 6 + [False]
    assert limiter.wait_s() == pytest.approx(10.0)
    assert not limiter.allow(9.9)
    assert limiter.allow(10.0)
