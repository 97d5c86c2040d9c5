"""Of two planner daemons that command the same vessels, the one that started later stops."""

from __future__ import annotations

from mission_planner.service.node import rival
from protocol.messages import PlannerStatus, VesselStatus


def status(
    pid: int, started_at: float | None, vessels: list[str], host: str = "boat"
) -> PlannerStatus:
    return PlannerStatus(
        time=0.0,
        state="planning",
        vessels=[VesselStatus(vessel=v, online="online") for v in vessels],
        pid=pid,
        host=host,
        plan_log=f"/var/lib/auvloc/{pid}.sqlite",
        started_at=started_at,
    )


def test_the_later_daemon_yields_to_the_first_and_the_first_goes_on():
    first = status(100, 1000.0, ["asv1", "asv2", "asv3"])
    second = status(200, 1005.0, ["asv2", "asv3", "asv4"])
    assert rival(second, first) == (
        "vessels asv2, asv3 are commanded by another planner daemon: process 100 on boat "
        "(plan log /var/lib/auvloc/100.sqlite), which started first"
    )
    assert rival(first, second) is None


def test_daemons_for_other_vessels_and_a_daemons_own_status_are_no_rivals():
    ours = status(100, 1000.0, ["asv1"])
    assert rival(ours, status(200, 900.0, ["asv2"])) is None
    assert rival(ours, ours) is None


def test_a_tie_is_broken_the_same_way_on_both_sides():
    one, other = status(100, 1000.0, ["asv1"]), status(200, 1000.0, ["asv1"])
    assert (rival(one, other) is None) != (rival(other, one) is None)


def test_a_daemon_that_does_not_say_when_it_started_counts_as_the_first():
    assert rival(status(100, 1000.0, ["asv1"]), status(200, None, ["asv1"])) is not None
