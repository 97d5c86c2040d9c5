"""The stateless solve service: ``{ns}/planner/solve`` answers batched SolveRequests.

Whoever holds its own state (the Monte Carlo policy study of `mission-sim montecarlo
--policies`, which runs many fleets at once) asks the planner to decide for it, one SolveCase per
fleet, and gets back one SolveOutcome per case. A case carries everything the daemon would know
at that moment: the estimates, the vessels' positions, headings and limits, the current plan, and
the replan policy's memory; nothing stays behind in the service.

- ``kind = "policy"``: one step of the daemon in static mode, through the daemon's own functions
  (service/policy.py): the plan's drift (:func:`~mission_planner.service.policy.plan_drift`),
  the replan rule (:func:`~mission_planner.service.policy.decide`), then the drift re-placement
  or the new plan (:func:`~mission_planner.service.policy.replan`). The outcome is the decision,
  its reason, the new plan if any and the policy's memory to send with the next case.
- ``kind = "horizon"``: each vessel's path over ``[planner.horizon]``, warm-started from the
  case's plan (:func:`~mission_planner.plan.solve_horizon`), within what the vessel can follow
  as the daemon plans it: the case carries the vessels' own limits, the rule
  (:func:`~mission_planner.formation.paths.followable_limits`) is applied here.

:class:`Solver` answers a request's cases on a pool of worker processes (one per core by
default); :func:`serve_solver` puts it on the bus (`mission-planner solver`).

References
----------
docs/design.md, "The solve service"; README, "The policy study".
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import queue
import signal
import threading
import time
import uuid
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool

import numpy as np
import zenoh

from mission_planner.formation import FormationError, NoiseModel
from mission_planner.plan import formation_plan, horizon_formation_plan, solve_horizon
from mission_planner.service.policy import PolicyState, decide, plan_drift, replan
from protocol import keys
from protocol.messages import (
    ENCODING,
    MAX_SOLVE_PAYLOAD_BYTES,
    DecodeError,
    PolicyMemory,
    ReplanError,
    SolveCase,
    SolveOutcome,
    SolveReply,
    SolveRequest,
    decode,
    encode,
)

__all__ = ["Solver", "SolverStoppedError", "answer", "answer_case", "serve_solver"]

log = logging.getLogger("auvloc.planner.solve")

_POLL_S = 0.1


def _memory(state: PolicyState) -> PolicyMemory:
    return PolicyMemory(
        plan_id=state.plan_id, floor=state.floor, last_drift_replan=state.last_drift_replan
    )


def _policy_step(request: SolveRequest, case: SolveCase, noise: NoiseModel) -> SolveOutcome:
    """What the daemon does in one step of its loop in static mode, for this case."""
    positions = {v.id: (v.east, v.north) for v in case.vessels}
    speeds = {v.id: v.max_speed for v in case.vessels}
    weights = None if request.weights is None else np.array(request.weights)
    plan = case.plan
    gap = None
    if plan is not None:
        gap = plan_drift(
            plan,
            positions,
            speeds,
            case.estimates,
            case.time,
            noise,
            request.planner,
            interval_s=request.policy.min_interval_s,
            weights=weights,
            predict_arrival=request.policy.predict_arrival,
            reshape_threshold=request.policy.replan_threshold,
        )
    memory = case.memory
    decision = decide(
        now=case.time,
        policy=request.policy,
        state=PolicyState(memory.plan_id, memory.floor, memory.last_drift_replan),
        missing_targets=[],
        online=list(positions),
        planned=None if plan is None else [slot.vessel for slot in plan.slots],
        gap=gap,
        plan_id=None if plan is None else plan.plan_id,
        configured=len(positions),
    )
    held = SolveOutcome(
        replanned=False,
        reason=decision.reason,
        memory=_memory(decision.state),
        gap=gap if gap is None or math.isfinite(gap) else None,  # infinite: the reason says
    )
    if not decision.replan:
        return held
    try:
        result, targets = replan(
            plan if decision.drift else None,
            positions,
            speeds,
            case.estimates,
            case.time,
            noise,
            request.planner,
            request.policy,
            weights=weights,
        )
    except FormationError as exc:
        return held.model_copy(update={"error": str(exc)[:1000]})
    if not np.isfinite(result.objective):
        return held.model_copy(update={"error": "no formation observes every target (F = -inf)"})
    new = formation_plan(
        result,
        datum=request.datum.geo(),
        vessel_ids=list(positions),
        target_ids=[e.target for e in case.estimates],
        targets=targets,
        depth_m=np.array([e.depth for e in case.estimates]),
        plan_id=uuid.uuid4().hex[:12],
        time=case.time,
        reason=decision.reason,
    )
    return held.model_copy(update={"replanned": True, "plan": new})


def _horizon_step(request: SolveRequest, case: SolveCase, noise: NoiseModel) -> SolveOutcome:
    """Each vessel's path over the horizon, warm-started from the case's plan."""
    vessels = case.vessels
    vessel_ids = [v.id for v in vessels]
    turn_rates = [v.max_turn_rate for v in vessels]
    try:
        result = solve_horizon(
            request.planner,
            noise,
            np.array([[v.east, v.north] for v in vessels]),
            case.estimates,
            case.time,
            max_speed=np.array([v.max_speed for v in vessels]),
            max_turn_rate=None if None in turn_rates else np.array(turn_rates),
            heading_deg=np.array([v.heading for v in vessels]),
            process_noise=request.process_noise,
            ping_interval_s=request.ping_interval,
            weights=None if request.weights is None else np.array(request.weights),
            previous=case.plan,
            vessel_ids=vessel_ids,
        )
    except FormationError as exc:
        return SolveOutcome(replanned=False, reason="horizon plan failed", error=str(exc)[:1000])
    warm = "warm" if result.warm_started else "cold"
    plan = horizon_formation_plan(
        result,
        datum=request.datum.geo(),
        vessel_ids=vessel_ids,
        target_ids=[e.target for e in case.estimates],
        depth_m=np.array([e.depth for e in case.estimates]),
        plan_id=uuid.uuid4().hex[:12],
        time=case.time,
        reason=f"horizon ({warm} start, {result.n_iterations} iterations)",
    )
    return SolveOutcome(replanned=True, reason=plan.reason, plan=plan)


def answer_case(request: SolveRequest, case: SolveCase) -> SolveOutcome:
    """The outcome of one case of ``request`` (its ``kind``: module docstring)."""
    noise = request.noise.model()
    if request.kind == "policy":
        return _policy_step(request, case, noise)
    return _horizon_step(request, case, noise)


class SolverStoppedError(RuntimeError):
    """The solver was asked to stop while it answered a request (its answer is not sent)."""


def answer(request: SolveRequest, stop: threading.Event | None = None) -> SolveReply:
    """Every case of ``request``, in order, in this process; SolverStoppedError before the next
    case once ``stop`` is set."""
    started = time.perf_counter()
    outcomes = []
    for case in request.cases:
        if stop is not None and stop.is_set():
            raise SolverStoppedError
        outcomes.append(answer_case(request, case))
    return SolveReply(outcomes=outcomes, elapsed_s=time.perf_counter() - started)


def _answer_chunk(request: SolveRequest) -> list[SolveOutcome]:
    return answer(request).outcomes


def _ready() -> int:
    return os.getpid()


def _leave_interrupts_to_the_parent() -> None:
    # A terminal's Ctrl-C goes to the whole process group: the parent stops the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


_CHUNKS_PER_WORKER = 8  # a stop waits for at most the chunks running, an eighth of a share each


class Solver:
    """Answers SolveRequests, their cases spread over ``workers`` processes (default: the cores;
    1: in this process). Use as a context manager: the workers are started on entry (spawned,
    never forked from a process that may hold a zenoh session) and stopped on exit."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> Solver:
        if self.workers > 1:
            self._pool = ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_leave_interrupts_to_the_parent,
            )
            # Each worker imports the planner now, not while the first request waits.
            for started in [self._pool.submit(_ready) for _ in range(self.workers)]:
                started.result()
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def answer(self, request: SolveRequest, stop: threading.Event | None = None) -> SolveReply:
        """Every case of ``request``, in order; SolverStoppedError as soon as ``stop`` is set (the
        cases being solved then are finished, no other is begun)."""
        cases = request.cases
        if self._pool is None or len(cases) == 1:
            return answer(request, stop)
        started = time.perf_counter()
        outcomes: list[SolveOutcome] = []
        size = math.ceil(len(cases) / (_CHUNKS_PER_WORKER * self.workers))
        chunks: list[Future[list[SolveOutcome]]] = [
            self._pool.submit(
                _answer_chunk, request.model_copy(update={"cases": cases[k : k + size]})
            )
            for k in range(0, len(cases), size)
        ]
        try:
            for chunk in chunks:
                while True:
                    try:
                        outcomes += chunk.result(timeout=_POLL_S)
                        break
                    except FutureTimeout:
                        if stop is not None and stop.is_set():
                            raise SolverStoppedError from None
        finally:
            for chunk in chunks:
                chunk.cancel()
        return SolveReply(outcomes=outcomes, elapsed_s=time.perf_counter() - started)


def serve_solver(
    session: zenoh.Session,
    namespace: str,
    solver: Solver,
    stop: threading.Event,
    *,
    name: str = "solver",
) -> None:
    """Answer ``{ns}/planner/solve`` on ``session`` until ``stop`` is set.

    The queryable's callback only queues the query; this thread decodes it (at most
    MAX_SOLVE_PAYLOAD_BYTES), answers it with ``solver`` and replies with the SolveReply, or
    with a ReplanError naming what is wrong with a request that does not decode. A liveliness
    token ``{ns}/alive/planner/{name}`` says it is up.
    """
    key = keys.planner_solve(namespace)
    pending: queue.Queue[zenoh.Query] = queue.Queue()
    encoding = zenoh.Encoding(ENCODING)
    queryable = session.declare_queryable(key, pending.put_nowait)
    token = session.liveliness().declare_token(keys.alive(namespace, "planner", name))
    log.info("answering %s with %d worker(s)", key, solver.workers)
    try:
        while not stop.is_set():
            try:
                query = pending.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            with query:
                raw = b"" if query.payload is None else query.payload.to_bytes()
                try:
                    request = decode(SolveRequest, raw, max_bytes=MAX_SOLVE_PAYLOAD_BYTES)
                except DecodeError as exc:
                    log.warning("bad solve request: %s", exc)
                    error = ReplanError(error=f"bad solve request: {exc}"[:1000])
                    query.reply_err(encode(error), encoding=encoding)
                    continue
                try:
                    reply = solver.answer(request, stop)
                except SolverStoppedError:
                    log.info("stopping: %d case(s) left unanswered", len(request.cases))
                    error = ReplanError(error="the solver is shutting down")
                    query.reply_err(encode(error), encoding=encoding)
                    break
                except BrokenProcessPool:
                    error = ReplanError(error="a worker process of the solver died")
                    query.reply_err(encode(error), encoding=encoding)
                    raise
                log.debug(
                    "%d %s case(s) in %.3f s", len(request.cases), request.kind, reply.elapsed_s
                )
                query.reply(key, encode(reply), encoding=encoding)
    finally:
        token.undeclare()
        queryable.undeclare()
        while not pending.empty():
            with pending.get_nowait() as query:
                query.reply_err(encode(ReplanError(error="the solver is shutting down")))
        log.info("solver stopped")
