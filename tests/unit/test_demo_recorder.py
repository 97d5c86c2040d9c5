"""The demo's recorder (mission_planner.loop.recorder): what it makes of the bus, no bus."""

from __future__ import annotations

import math

import pytest

from mission_planner.loop.recorder import DemoRecorder
from protocol import keys
from protocol.messages import TargetEstimate, TargetTruth, encode

NAMESPACE = "test"


def fold_truth_then_estimate(lead_s: float, offset_m: float) -> DemoRecorder:
    """An AUV at 1.5 m/s, its truth at 100 s, then an estimate ``lead_s`` later, ``offset_m``
    east of where the AUV then is."""
    recorder = DemoRecorder(["auv1"], ["asv1"])
    truth = TargetTruth(
        target="auv1", time=100.0, east=10.0, north=20.0, depth=50.0, ve=1.2, vn=0.9
    )
    estimate = TargetEstimate(
        target="auv1",
        time=100.0 + lead_s,
        east=10.0 + 1.2 * lead_s + offset_m,
        north=20.0 + 0.9 * lead_s,
        depth=50.0,
        covariance=((1.0, 0.0), (0.0, 1.0)),
        ve=1.2,
        vn=0.9,
    )
    recorder.fold(keys.sim_truth(NAMESPACE, "targets", "auv1"), encode(truth), NAMESPACE)
    recorder.fold(keys.target_estimate(NAMESPACE, "auv1"), encode(estimate), NAMESPACE)
    return recorder


@pytest.mark.parametrize("lead_s", [0.0, 0.07, 0.7])
def test_an_estimate_is_compared_with_the_truth_at_its_own_time(lead_s):
    """The truth comes each ping, an estimate a travel time later (0.07 s at 100 m, 0.7 s at
    1 km): what the AUV moved in between is not the filter's error."""
    recorder = fold_truth_then_estimate(lead_s, offset_m=0.3)
    ((time_s, error_m),) = recorder.errors["auv1"]
    assert time_s == 100.0 + lead_s
    assert math.isclose(error_m, 0.3, abs_tol=1e-9)


def test_the_targets_never_estimated_are_named():
    recorder = fold_truth_then_estimate(0.0, offset_m=0.3)
    assert recorder.unestimated() == []
    two = DemoRecorder(["auv1", "auv2"], ["asv1"])
    assert two.unestimated() == ["auv1", "auv2"]
    for key, payload in (
        (keys.sim_truth(NAMESPACE, "targets", "auv1"), encode(TargetTruth(
            target="auv1", time=1.0, east=0.0, north=0.0, depth=50.0, ve=0.0, vn=0.0))),
        (keys.target_estimate(NAMESPACE, "auv1"), encode(TargetEstimate(
            target="auv1", time=1.0, east=0.5, north=0.0, depth=50.0,
            covariance=((1.0, 0.0), (0.0, 1.0))))),
    ):  # fmt: skip
        two.fold(key, payload, NAMESPACE)
    assert two.unestimated() == ["auv2"]
