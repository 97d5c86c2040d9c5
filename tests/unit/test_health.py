"""The daemon's thread health: faults counted, logged without flooding the log, never hidden."""

from __future__ import annotations

import logging
import sqlite3

from mission_planner.service.health import ThreadHealth
from mission_planner.service.vessels import VesselError


def test_a_new_kind_of_fault_is_logged_at_once_and_a_repeated_one_once_a_minute(caplog):
    health = ThreadHealth()
    with caplog.at_level(logging.ERROR, logger="auvloc.planner"):
        for _ in range(50):  # a vessel that keeps failing, every second
            with health.guard("vessel-asv1"):
                raise VesselError("TIMEOUT", "no answer")
        with health.guard("vessel-asv1"):  # then the disk fills up
            raise sqlite3.OperationalError("database or disk is full")
    logged = [record.getMessage() for record in caplog.records]
    assert len(logged) == 2
    assert "TIMEOUT" in logged[0] and "(carrying on; 1 fault(s) so far)" in logged[0]
    assert "disk is full" in logged[1] and "51 fault(s)" in logged[1]
    (status,) = health.statuses()
    assert status.errors == 51 and "disk is full" in status.last_error
