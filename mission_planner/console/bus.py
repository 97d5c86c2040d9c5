"""The console on the zenoh bus: subscribers that feed a ConsoleModel, and the operator's requests.

The subscribers (planner status and plans, target estimates, the simulator's truth) only copy
each sample into a bounded queue; one thread decodes and folds them into the model, so that the
web server never waits for the bus. The status is also asked for once on connecting, not to wait
for the daemon's next publication. A payload that does not decode is counted per cause and
logged at most once per cause every 10 s, as the daemon does. The requests (replan, pause,
resume, hold) are the CLI's (:mod:`mission_planner.service.bus`), blocking and bounded.
"""

from __future__ import annotations

import functools
import logging
import queue
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from mission_planner.console.model import ConsoleModel
from mission_planner.service.bus import (
    BusError,
    ask_control,
    ask_replan,
    ask_status,
    open_session,
)
from mission_planner.service.rejections import RejectionCounter
from protocol import keys
from protocol.messages import (
    ControlReply,
    ControlRequest,
    DecodeError,
    FormationPlan,
    PlannerStatus,
    ReplanRequest,
    TargetEstimate,
    TargetTruth,
    VesselState,
    decode,
)
from protocol.zenoh_config import ZenohMode

__all__ = ["ConsoleBus"]

log = logging.getLogger("auvloc.console")

_POLL_S = 0.1
_RETRY_LOG_INTERVAL_S = 10.0


class ConsoleBus:
    """Feed ``model`` from the bus until :meth:`close`; use as a context manager.

    The session (``mode``, ``connect``, ``listen``, ``config_file`` as for :func:`open_session`)
    is opened on a thread of its own, and opened again every ``retry_s`` until it opens, so that
    the console can start before the router or the daemon it connects to; until then every
    request raises BusError saying so.
    """

    def __init__(
        self,
        model: ConsoleModel,
        *,
        namespace: str,
        mode: ZenohMode | None = None,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        config_file: Path | None = None,
        retry_s: float = 1.0,
        inbox_capacity: int = 20_000,
    ) -> None:
        self._model = model
        self._namespace = namespace
        self._open_session = functools.partial(
            open_session, mode=mode, connect=connect, listen=listen, config_file=config_file
        )
        self._retry_s = retry_s
        self.rejected = RejectionCounter(logger=log)
        self._inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=inbox_capacity)
        self._stop = threading.Event()
        self._session: zenoh.Session | None = None
        self._status_key = keys.planner_status(namespace)
        self._plan_key = keys.planner_plan(namespace)
        self._truth_targets = f"{namespace}/sim/truth/targets/"
        self._threads = [
            threading.Thread(target=self._run_session, name="console-session", daemon=True),
            threading.Thread(target=self._fold, name="console-bus", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def __enter__(self) -> ConsoleBus:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop folding, undeclare everything and close the session (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        for thread in self._threads:
            thread.join(10.0)

    @property
    def connected(self) -> bool:
        """True once the session is open."""
        return self._session is not None

    def _run_session(self) -> None:
        last_said = -float("inf")
        while not self._stop.is_set():
            try:
                with self._open_session() as session:
                    self._serve(session)
                return
            except BusError as exc:
                if time.monotonic() - last_said >= _RETRY_LOG_INTERVAL_S:
                    last_said = time.monotonic()
                    log.warning("%s; trying again every %g s", exc, self._retry_s)
                self._stop.wait(self._retry_s)

    def _serve(self, session: zenoh.Session) -> None:
        subscribers = [
            session.declare_subscriber(key, self._on_sample)
            for key in (
                self._status_key,
                self._plan_key,
                keys.target_estimates_all(self._namespace),
                keys.sim_truth_all(self._namespace),
            )
        ]
        self._session = session
        log.info("on the bus; waiting for the planner's status on %s", self._status_key)
        try:
            status = ask_status(session, self._namespace, timeout_s=3.0)
            self._model.fold_status(status, time.time())
        except BusError as exc:  # not up yet, or elsewhere: its publications will come
            log.info("%s", exc)
        self._stop.wait()
        self._session = None
        for subscriber in subscribers:
            subscriber.undeclare()

    def _live_session(self) -> zenoh.Session:
        session = self._session
        if session is None:
            raise BusError("the console is not on the bus yet (is its router up?)")
        return session

    # The operator's requests (blocking; BusError says why not) --------------------------------

    def replan(self, request: ReplanRequest, *, timeout_s: float = 30.0) -> FormationPlan:
        """A replan, a dry run or the commit of a dry run; the plan."""
        return ask_replan(self._live_session(), self._namespace, request, timeout_s=timeout_s)

    def control(self, control: str, request: ControlRequest) -> ControlReply:
        """Pause, resume or hold; the daemon's reply."""
        return ask_control(self._live_session(), self._namespace, control, request)

    # Folding ----------------------------------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            self.rejected.reject("overload", "console inbox full; sample dropped")

    def _fold(self) -> None:
        while not self._stop.is_set():
            try:
                key, payload = self._inbox.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            try:
                self._fold_one(key, payload)
            except DecodeError as exc:
                self.rejected.reject(exc.cause, f"{key}: {exc.detail}")
            except Exception:  # one message must not end what the page is shown
                log.exception("console: a message on %s could not be shown; it is dropped", key)

    def _fold_one(self, key: str, payload: bytes) -> None:
        if key == self._status_key:
            self._model.fold_status(decode(PlannerStatus, payload), time.time())
        elif key == self._plan_key:
            self._model.fold_plan(decode(FormationPlan, payload), time.time())
        elif key.endswith("/estimate"):
            self._model.fold_estimate(decode(TargetEstimate, payload))
        elif key.startswith(self._truth_targets):
            self._model.fold_truth(decode(TargetTruth, payload))
        else:
            self._model.fold_truth(decode(VesselState, payload))
