"""`mission-planner solver` as a process on loopback, asked over zenoh (sim.solver_client): its
answers are the in-process ones; it refuses what does not decode; its death is an error, not a
hang; it is gone when the study is done, or stopped."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from mission_planner.service.solve import Solver, SolverStoppedError, answer
from protocol import keys
from protocol.messages import (
    ReplanError,
    SolveCase,
    SolveRequest,
    SolveVessel,
    TargetEstimate,
    decode,
    encode,
)
from protocol.scenario import DatumTable, Planner
from protocol.zenoh_config import zenoh_config
from sim.solver_client import SolverError, SolverProcess
from tests.support.net import free_port

pytestmark = pytest.mark.io


def request() -> SolveRequest:
    estimates = [
        TargetEstimate(
            target="auv1", time=3.0, east=-20.0, north=-20.0, depth=50.0,
            covariance=((0.5, 0.0), (0.0, 0.5)), ve=1.0, vn=0.0,
        ),
        TargetEstimate(
            target="auv2", time=3.0, east=25.0, north=10.0, depth=50.0,
            covariance=((0.5, 0.0), (0.0, 0.5)), ve=1.0, vn=0.0,
        ),
    ]  # fmt: skip
    vessels = [
        SolveVessel(id=f"asv{i}", east=east, north=-70.0, max_speed=2.5)
        for i, east in enumerate((-30.0, 0.0, 30.0))
    ]
    return SolveRequest(
        kind="policy",
        datum=DatumTable(lat=47.0, lon=8.0),
        planner=Planner(starts=4),
        cases=[SolveCase(time=3.0, estimates=estimates, vessels=vessels)] * 3,
    )


def test_the_solver_answers_as_the_service_does_in_process_then_stops():
    with SolverProcess(workers=1) as solver:
        process = solver._process
        assert process is not None
        remote = solver.ask(request())
        key = keys.planner_solve(solver.namespace)
        bad = list(solver._session.get(key, payload=b"{}", timeout=30))
        # An integer of 5000 digits: json.loads's own ValueError once ended the solver.
        too_long = b'{"schema": 1, "kind": ' + b"1" * 5000 + b"}"
        bad_number = list(solver._session.get(key, payload=too_long, timeout=30))
        again = solver.ask(request())
    assert process.poll() is not None  # stopped with the study
    local = answer(request())
    assert len(remote.outcomes) == 3
    for got, expected in zip(remote.outcomes, local.outcomes, strict=True):
        assert got.reason == expected.reason == "first plan"
        assert got.plan is not None and expected.plan is not None
        assert [s.east for s in got.plan.slots] == pytest.approx(
            [s.east for s in expected.plan.slots]
        )
    assert len(bad) == 1 and bad[0].ok is None
    assert decode(ReplanError, bad[0].err.payload.to_bytes()).error.startswith("bad solve request")
    assert len(bad_number) == 1 and bad_number[0].ok is None
    error = decode(ReplanError, bad_number[0].err.payload.to_bytes()).error
    assert error.startswith("bad solve request: not_json: Exceeds the limit")
    assert len(again.outcomes) == 3


def test_a_solver_that_dies_is_an_error_naming_its_exit():
    with SolverProcess(workers=1) as solver:
        assert solver._process is not None
        solver._process.send_signal(signal.SIGKILL)
        solver._process.wait()
        with pytest.raises(SolverError, match="died while solving: exit -9"):
            solver.ask(request())


def test_nothing_answers_outside_its_own_namespace():
    with SolverProcess(workers=1) as solver:
        assert solver._session is not None
        assert solver.namespace.startswith("study-")
        replies = list(solver._session.get(keys.planner_solve("auvloc"), payload=b"{}", timeout=1))
        assert replies == []


def _children(pid: int) -> list[int]:
    return [int(child) for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def test_a_study_stopped_by_sigterm_stops_its_solver_and_says_so():
    command = [sys.executable, "-m", "sim", "montecarlo", "survey", "--policies", "horizon"]
    command += ["--runs", "2", "--duration", "100000"]
    study = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while not (solvers := _children(study.pid)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert solvers, "the study started no solver"
        time.sleep(3.0)  # planning now, or still starting its workers
        study.send_signal(signal.SIGTERM)
        out, err = study.communicate(timeout=60)
    finally:
        study.kill()
    assert study.returncode == 1
    assert "montecarlo: interrupted; the solver is stopped, nothing was written" in err
    assert out == ""
    for solver in solvers:
        with pytest.raises(ProcessLookupError):
            os.kill(solver, 0)


def test_two_workers_answer_every_case_in_order_as_one_process_does():
    many = request().model_copy(update={"cases": request().cases * 4})
    with Solver(workers=2) as solver:
        pooled = solver.answer(many)
    local = answer(many)
    assert [o.plan.slots for o in pooled.outcomes] == [o.plan.slots for o in local.outcomes]


def test_a_stop_during_a_request_ends_it_without_solving_the_rest():
    many = request().model_copy(update={"cases": request().cases * 100})
    stop = threading.Event()
    with Solver(workers=2) as solver:
        threading.Timer(1.0, stop.set).start()  # 300 cases take several seconds on two workers
        with pytest.raises(SolverStoppedError):
            solver.answer(many, stop)


def test_ctrl_c_in_a_terminal_stops_the_solver_and_its_workers_with_one_line_and_exit_0():
    # A terminal's Ctrl-C is a SIGINT to the whole process group: the workers too.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    command = [sys.executable, "-m", "mission_planner", "solver", "--listen", endpoint]
    command += ["--workers", "2", "--namespace", "ctrl-c"]
    solver = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, start_new_session=True)
    many = request().model_copy(update={"cases": request().cases * 200})
    replies: list = []
    try:
        with zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session:
            key = keys.planner_solve("ctrl-c")
            deadline = time.monotonic() + 60.0
            while not list(session.get(key, payload=b"{}", timeout=1.0)):
                assert time.monotonic() < deadline, "the solver never answered"
            asking = threading.Thread(
                target=lambda: replies.extend(session.get(key, payload=encode(many), timeout=60.0))
            )
            asking.start()
            time.sleep(2.0)  # solving
            os.killpg(solver.pid, signal.SIGINT)
            asking.join(30.0)
            _, err = solver.communicate(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(solver.pid, signal.SIGKILL)
    assert solver.returncode == 0, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert len(replies) == 1 and replies[0].ok is None
    assert decode(ReplanError, replies[0].err.payload.to_bytes()).error == (
        "the solver is shutting down"
    )
