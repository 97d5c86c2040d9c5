"""The simulated world (sim.world): one seeded clock, ranges, estimates, truth, no I/O."""

import copy
import tomllib

import numpy as np
import pytest

from protocol.messages import decode, encode
from protocol.noise import range_std
from protocol.scenario import MIN_RANGE_STD_M, ScenarioError, parse_scenario
from protocol.scenarios import scenario_dir
from sim.world import World, _NormalDraws, concern_rng

SCENARIOS = scenario_dir()
PAPER = tomllib.loads((SCENARIOS / "paper-multi.toml").read_text())


def scenario(**sim):
    data = copy.deepcopy(PAPER)
    data["sim"] = {"gps_std": 0.0, **sim}
    return parse_scenario(data)


def run(world, seconds):
    ticks = []
    while world.time_s < seconds - 1e-9:
        ticks.append(world.step(0.0))
    return ticks


def streams(ticks):
    return (
        [encode(r) for t in ticks for r in t.ranges],
        [encode(e) for t in ticks for e in t.estimates],
    )


def test_the_same_seed_gives_the_same_streams_and_another_seed_other_ones():
    settings = {"gps_std": 0.5, "dropout": 0.1, "outlier_probability": 0.05}
    first = streams(run(World(scenario(**settings)), 30.0))
    again = streams(run(World(scenario(**settings)), 30.0))
    other = streams(run(World(scenario(**settings), seed=1), 30.0))
    assert first == again
    assert first[0] != other[0] and first[1] != other[1]
    assert len(first[0]) > 200 and len(first[1]) > 50


def test_adding_a_vessel_leaves_the_other_pairs_noise_alone():
    data = copy.deepcopy(PAPER)
    data["sim"] = {"dropout": 0.2, "outlier_probability": 0.1}
    three = World(parse_scenario(data))
    data["vessels"].append({"id": "asv4", "sysid": 4, "east": 80.0, "north": 80.0})
    four = World(parse_scenario(data))
    key = lambda r: (r.vessel, r.target, r.sent_time)  # noqa: E731
    ranges_three = {key(r): r for t in run(three, 20.0) for r in t.ranges}
    ranges_four = {key(r): r for t in run(four, 20.0) for r in t.ranges if r.vessel != "asv4"}
    assert ranges_three == ranges_four


def test_draws_made_ahead_are_the_numbers_each_generator_gives_draw_by_draw():
    names = ("asv1", "asv2", "asv3")
    ahead = _NormalDraws([concern_rng(3, 2, name) for name in names], (3,), 4, block=5)
    one_by_one = [concern_rng(3, 2, name) for name in names]
    for _ in range(12):  # across two refills
        expected = np.stack([rng.standard_normal(4) for rng in one_by_one])
        np.testing.assert_array_equal(ahead.next(), expected)


def test_a_range_is_sent_from_the_gps_fix_and_arrives_after_its_travel_time():
    world = World(scenario(sound_speed=1500.0))
    ranges = [r for t in run(world, 5.0) for r in t.ranges]
    vessels = {v.id: v for v in world.scenario.vessels}
    for r in ranges:
        assert (r.vessel_east, r.vessel_north) == (vessels[r.vessel].east, vessels[r.vessel].north)
        assert r.sent_time == round(r.sent_time)  # pings at whole seconds
        travel = r.time - r.sent_time
        assert travel == pytest.approx(r.range_m / 1500.0, abs=5 * r.std_m / 1500.0)
        assert r.std_m == pytest.approx(float(range_std(r.range_m, world.channel.noise)))


def test_nothing_comes_back_beyond_the_modem_range():
    data = copy.deepcopy(PAPER)
    data["planner"]["max_range"] = 90.0
    world = World(parse_scenario(data))
    ranges = [r for t in run(world, 5.0) for r in t.ranges]
    assert ranges and all(r.range_m < 90.0 + 2.0 for r in ranges)
    assert world.status().ranges_lost > 0


def test_estimates_start_from_the_ranges_and_converge_on_the_truth():
    world = World(scenario())
    ticks = run(world, 120.0)
    first = {}
    for tick in ticks:
        for estimate in tick.estimates:
            first.setdefault(estimate.target, estimate)
    assert set(first) == {"auv1", "auv2", "auv3"}
    assert all(e.time <= 1.0 for e in first.values())  # one ping cycle from three vessels
    errors = world.status().estimate_errors_m
    assert max(errors.values()) < 1.0
    truth = {t.target: t for tick in ticks[-4:] for t in tick.target_truth}
    last = {e.target: e for tick in ticks[-8:] for e in tick.estimates}
    for target, estimate in last.items():
        spread = np.sqrt(np.trace(np.array(estimate.covariance)))
        error = np.hypot(estimate.east - truth[target].east, estimate.north - truth[target].north)
        assert error < 5 * spread + 0.05


@pytest.mark.parametrize("sigma", [MIN_RANGE_STD_M, 1e-3])
def test_the_finest_range_noise_accepted_is_tracked_as_any_other(sigma):
    # At sigma 1e-10 m (then accepted) the filters' covariances were no longer positive definite
    # and the simulator's own estimates failed their validation, ending the run.
    data = copy.deepcopy(PAPER)
    data["noise"]["sigma"] = sigma
    world = World(parse_scenario(data))
    ticks = run(world, 60.0)
    assert sum(len(tick.estimates) for tick in ticks) >= 3 * 59
    assert max(world.status().estimate_errors_m.values()) < 1.0
    data["noise"]["sigma"] = MIN_RANGE_STD_M / 10.0
    with pytest.raises(ScenarioError, match=r"noise\.sigma"):
        parse_scenario(data)


def test_one_vessel_that_waits_gets_estimates_only_from_a_launch_fix():
    data = copy.deepcopy(PAPER)
    data["vessels"] = data["vessels"][:1]
    data["targets"] = data["targets"][:1]
    without = World(parse_scenario(data))
    assert not any(tick.estimates for tick in run(without, 20.0))
    data["ekf"] = {**data.get("ekf", {}), "launch_std": 5.0}
    world = World(parse_scenario(data), seed=4)
    estimates = [e for tick in run(world, 20.0) for e in tick.estimates]
    assert len(estimates) == 20  # one a ping, from the first
    start = data["targets"][0]
    offset = np.hypot(estimates[0].east - start["east"], estimates[0].north - start["north"])
    assert 0.0 < offset < 5.0 * 5.0  # drawn around the launch point, the same for a seed
    again = [e for tick in run(World(parse_scenario(data), seed=4), 20.0) for e in tick.estimates]
    assert [encode(e) for e in again] == [encode(e) for e in estimates]


def test_every_published_message_decodes():
    world = World(scenario(gps_std=0.5, outlier_probability=0.05))
    for tick in run(world, 10.0):
        for message in (*tick.ranges, *tick.estimates, *tick.target_truth, *tick.vessel_truth):
            assert decode(type(message), encode(message)) == message
        assert tick.clock.time == tick.time_s


def test_a_disarmed_fleet_drifts_with_the_current():
    world = World(scenario(current_east=0.1, current_north=-0.2))
    ticks = run(world, 10.0)
    start = {v.id: (v.east, v.north) for v in world.scenario.vessels}
    truth = [state for tick in ticks for state in tick.vessel_truth if state.time == 9.0]
    assert len(truth) == 3
    for state in truth:
        assert state.mode == "MANUAL" and not state.armed
        assert state.east == pytest.approx(start[state.vessel][0] + 0.9)
        assert state.north == pytest.approx(start[state.vessel][1] - 1.8)


def test_the_tick_divides_the_ping_interval():
    world = World(scenario(ping_interval=0.6))
    assert world.ping_every * world.dt_s == pytest.approx(0.6) and world.dt_s <= 0.25
    sent = sorted({r.sent_time for t in run(world, 6.0) for r in t.ranges})
    np.testing.assert_allclose(np.diff(sent), 0.6)


def test_ranges_reach_the_filters_in_time_order_when_sound_takes_longer_than_a_ping_cycle():
    data = copy.deepcopy(PAPER)
    data["sim"] = {"ping_interval": 0.5}
    data["vessels"][2].update(east=2500.0, north=0.0)  # 1.7 s of travel, over three cycles
    world = World(parse_scenario(data))
    ticks = run(world, 20.0)
    for target in ("auv1", "auv2", "auv3"):
        times = [r.time for t in ticks for r in t.ranges if r.target == target]
        assert times == sorted(times) and len(times) > 90
        far = [r for t in ticks for r in t.ranges if r.target == target and r.vessel == "asv3"]
        assert far and all(r.time - r.sent_time > 1.5 for r in far)


def test_a_vessel_nobody_hears_sends_nothing_and_its_telemetry_keeps_its_schedule():
    """No ground station, no subscriber: the world builds none of asv1's telemetry, and nothing
    else changes; heard again, asv1 reports on the schedule it would have kept."""
    heard_world, world = World(scenario(gps_std=0.5)), World(scenario(gps_std=0.5))
    asv1_sent = {True: 0, False: 0}
    for k in range(160):  # 40 s at 4 Hz: heartbeats, positions, mission state of each vessel
        nobody = k < 80
        expected = heard_world.step(0.0)
        tick = world.step(0.0, heard=[not nobody, True, True])
        sent = [(index, out.message.to_dict()) for index, out in tick.mavlink]
        wanted = [
            (index, out.message.to_dict())
            for index, out in expected.mavlink
            if index != 0 or not nobody
        ]
        assert sent == wanted
        assert streams([tick]) == streams([expected])
        assert [encode(v) for v in tick.vessel_truth] == [encode(v) for v in expected.vessel_truth]
        asv1_sent[nobody] += sum(index == 0 for index, _ in expected.mavlink)
    assert asv1_sent[True] > 40 and asv1_sent[False] > 40  # what it would have sent, each half
