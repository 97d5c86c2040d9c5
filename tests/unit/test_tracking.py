"""Every target's EKF fed in rounds across the targets (sim.tracking) against one RangeEkf each."""

import numpy as np

from protocol.noise import NoiseModel, range_std
from sim.ekf import RangeEkf
from sim.tracking import RangeBatch, TargetTracker

NOISE = NoiseModel(0.1, 0.05, 1.0)
SETTINGS = {"process_noise": 1e-3, "gate_probability": 0.999, "initial_velocity_std": 0.5}


def stream(seed, n_targets=4, n_vessels=3, pings=40):
    """Ping cycles of ranges with travel-time jitter, dropouts and outliers, per cycle a batch."""
    rng = np.random.default_rng(seed)
    vessels = np.array([[0.0, 60.0], [52.0, -30.0], [-52.0, -30.0]])[:n_vessels]
    start = rng.uniform(-40, 40, (n_targets, 2))
    velocity = rng.uniform(-0.3, 0.3, (n_targets, 2))
    depth = rng.uniform(30, 80, n_targets)
    batches = []
    for k in range(pings):
        rows = []
        for i in range(n_vessels):
            for j in range(n_targets):
                if rng.random() < 0.15:
                    continue
                time_s = k + rng.uniform(0.02, 0.15)
                position = start[j] + velocity[j] * time_s
                true = np.sqrt(np.sum((position - vessels[i]) ** 2) + depth[j] ** 2)
                noise = rng.normal(0, 0.3) + (rng.normal(0, 15) if rng.random() < 0.05 else 0.0)
                rows.append((j, time_s, *vessels[i], true + noise))
        order = rng.permutation(len(rows))
        table = np.array(rows)[order]
        batches.append(
            RangeBatch(
                target=table[:, 0].astype(int),
                time_s=table[:, 1],
                vessel_en=table[:, 2:4],
                range_m=table[:, 4],
            )
        )
    return depth, batches


def test_the_estimate_of_some_targets_is_their_rows_of_every_targets_state():
    depth, batches = stream(seed=3)
    tracker = TargetTracker(depth, NOISE, **SETTINGS)
    for batch in batches:
        tracker.apply(batch)
    some = np.array([3, 1])
    x, P = tracker.estimate(some)
    np.testing.assert_array_equal(x, tracker.x[some])
    np.testing.assert_array_equal(P, tracker.P[some])
    assert x.shape == (2, 4) and P.shape == (2, 4, 4)


def test_rounds_across_targets_equal_one_range_ekf_per_target():
    depth, batches = stream(seed=7)
    tracker = TargetTracker(depth, NOISE, **SETTINGS)
    singles = [RangeEkf(float(d), NOISE, **SETTINGS) for d in depth]
    for batch in batches:
        changed = tracker.apply(batch)
        expected_changed = set()
        for k in np.lexsort((batch.time_s, batch.target)):
            j = batch.target[k]
            singles[j].update(batch.time_s[k], batch.vessel_en[k], batch.range_m[k])
            if singles[j].initialised:
                expected_changed.add(int(j))
        assert set(changed.tolist()) == expected_changed
        for j, single in enumerate(singles):
            assert tracker.initialised[j] == single.initialised
            if single.initialised:
                x, P = single.estimate()
                np.testing.assert_allclose(tracker.x[j], x, rtol=1e-9, atol=1e-12)
                np.testing.assert_allclose(tracker.P[j], P, rtol=1e-9, atol=1e-15)
                assert tracker.time_s[j] == single.time_s
    assert tracker.rejected.sum() > 0  # the outliers met the gate


def test_no_estimate_before_the_ranges_can_fix_a_position():
    depth = np.array([50.0])
    tracker = TargetTracker(depth, NOISE, **SETTINGS)
    one_vessel = RangeBatch(
        target=np.zeros(5, dtype=int),
        time_s=np.arange(5.0),
        vessel_en=np.tile([10.0, 0.0], (5, 1)),
        range_m=np.full(5, 52.0),
    )
    assert tracker.apply(one_vessel).size == 0 and not tracker.initialised[0]


def test_an_empty_batch_changes_nothing():
    depth, batches = stream(seed=3, pings=5)
    tracker = TargetTracker(depth, NOISE, **SETTINGS)
    for batch in batches:
        tracker.apply(batch)
    state, time_s = tracker.state.copy(), tracker.time_s.copy()
    empty = RangeBatch(np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 2)), np.zeros(0))
    assert tracker.apply(empty).size == 0
    np.testing.assert_array_equal(tracker.state, state)
    np.testing.assert_array_equal(tracker.time_s, time_s)


def test_a_launch_fix_starts_every_filter_and_one_moving_vessel_then_tracks():
    """[ekf] launch_std: the filter starts at its launch fix, and the ranges of one vessel that
    circles the AUV (single-beacon) pull it to the truth, which one vessel's ranges alone could
    never have started."""
    depth = np.array([50.0])
    truth = np.array([[10.0, -5.0]])
    launch = truth + np.array([[4.0, -3.0]])
    tracker = TargetTracker(
        depth,
        NOISE,
        process_noise=0.0,
        gate_probability=0.999,
        initial_velocity_std=0.1,
        launch_fix_en=launch,
        launch_std_m=5.0,
    )
    assert tracker.initialised.all()
    np.testing.assert_allclose(tracker.x[0], [14.0, -8.0, 0.0, 0.0])
    np.testing.assert_allclose(np.diag(tracker.P[0]), [25.0, 25.0, 0.01, 0.01])
    rng = np.random.default_rng(3)
    for k in range(1, 121):
        angle = 2.0 * np.pi * k / 120.0
        vessel = truth[0] + 56.0 * np.array([np.sin(angle), np.cos(angle)])
        true = np.sqrt(np.sum((truth[0] - vessel) ** 2) + depth[0] ** 2)
        tracker.apply(
            RangeBatch(
                target=np.array([0]),
                time_s=np.array([float(k)]),
                vessel_en=vessel[None, :],
                range_m=np.array([true + rng.normal(0.0, 0.4)]),
            )
        )
    assert np.hypot(*(tracker.x[0, :2] - truth[0])) < 0.5


def lane_end(tracker, seconds=150, turn_s=60.0, speed=1.5, seed=5):
    """An AUV at 1.5 m/s north that turns east at ``turn_s`` (a survey's lane end), ranged once a
    second by three vessels that keep their places around it; the error (m) at every second."""
    rng = np.random.default_rng(seed)
    offsets = np.array([[0.0, 60.0], [52.0, -30.0], [-52.0, -30.0]])
    errors = []
    for k in range(1, seconds + 1):
        t = float(k)
        north, east = min(t, turn_s) * speed, max(t - turn_s, 0.0) * speed
        truth = np.array([east, north])
        vessels = truth + offsets
        true = np.sqrt(np.sum((vessels - truth) ** 2, axis=1) + 50.0**2)
        tracker.apply(
            RangeBatch(
                target=np.zeros(3, dtype=int),
                time_s=np.full(3, t),
                vessel_en=vessels,
                range_m=true + rng.normal(0.0, range_std(true, NOISE)),
            )
        )
        errors.append(float(np.hypot(*(tracker.x[0, :2] - truth))))
    return np.array(errors)


def test_a_filter_the_gate_locks_out_after_a_turn_starts_again_near_the_truth():
    """A filter that believes in straight lines (q = 1e-4) overshoots the lane end, its gate then
    refuses every range, and it coasts on for ever; after lost_after_s of refusals it starts again
    from the multilateration of its latest round of ranges and tracks the AUV."""
    settings = {
        "process_noise": 1e-4,
        "gate_probability": 0.999,
        "initial_velocity_std": 2.0,
        "launch_fix_en": np.array([[0.0, 0.0]]),
        "launch_std_m": 1.0,
    }
    coasting = TargetTracker(np.array([50.0]), NOISE, lost_after_s=3600.0, **settings)
    lost = lane_end(coasting)
    assert lost[55] < 1.0 and lost[-1] > 50.0  # tracked the leg, lost at the turn, never back
    assert coasting.reinitialised[0] == 0 and coasting.rejected[0] > 150
    tracker = TargetTracker(np.array([50.0]), NOISE, lost_after_s=5.0, **settings)
    errors = lane_end(tracker)
    assert tracker.reinitialised[0] == 1
    # Lost 6 s after the turn (12.6 m off), back within 2 m from 10 s after it, for good.
    assert np.max(errors[:55]) < 1.0 and np.max(errors[70:]) < 2.0
    np.testing.assert_allclose(tracker.x[0, 2:], [1.5, 0.0], atol=0.3)  # its new velocity: east
