"""A vessel's link state as the client judges it: its silence counts only while the link is read."""

from __future__ import annotations

import math

from mission_planner.mavlink.state import HEARTBEAT_LOST_AFTER_S, HEARTBEAT_STALE_AFTER_S
from protocol.vocabulary import LinkState
from tests.support.fake_link import client_for
from tests.support.vessel import ScriptedVessel


def test_a_vessel_that_falls_silent_goes_stale_then_lost_while_the_link_is_read():
    vessel = ScriptedVessel()
    client, _ = client_for(vessel)
    client.poll(2.0)
    assert client.link_status() is LinkState.ONLINE

    vessel.heartbeat_period_s = math.inf  # one more beat, then none
    client.poll(1.0 + HEARTBEAT_STALE_AFTER_S)
    assert client.link_status() is LinkState.STALE
    client.poll(HEARTBEAT_LOST_AFTER_S)
    assert client.link_status() is LinkState.LOST


def test_our_own_stall_is_not_taken_for_the_vessels_silence():
    """The daemon's process stopped for 6 s (SIGSTOP, a suspend, a starved CPU: at a simulator's
    20x, a minute of sim time) while the vessel kept beating: asked before the link is read again,
    the client judges the vessel as it was, not STALE (the daemon would re-plan the fleet without
    it, then again with it); read, the waiting heartbeat makes it ONLINE on its own."""
    vessel = ScriptedVessel()
    client, link = client_for(vessel)
    client.poll(2.0)

    link.clock.t += 6.0  # nobody reads the link
    assert client.link_status() is LinkState.ONLINE
    client.poll(0.1)
    assert client.link_status() is LinkState.ONLINE
    assert client.state.heartbeat_at_s is not None
    assert client.state.heartbeat_at_s >= link.clock.t - 0.1


def test_a_link_nobody_reads_for_the_lost_timeout_is_judged_on_the_clock():
    vessel = ScriptedVessel()
    client, link = client_for(vessel)
    client.poll(2.0)

    link.clock.t += HEARTBEAT_LOST_AFTER_S
    assert client.link_status() is LinkState.LOST
