"""What the demo hears on the bus, folded in by one thread: truth, estimates, plans, clock."""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import zenoh

from mission_planner.loop.processes import LoopFiles
from protocol import keys
from protocol.messages import (
    DecodeError,
    FormationPlan,
    SimClock,
    TargetEstimate,
    TargetTruth,
    VesselState,
    decode,
)
from protocol.zenoh_config import zenoh_config

__all__ = ["DemoRecorder", "listening"]

_ELLIPSE_EVERY_S = 20.0


@dataclass
class DemoRecorder:
    """What the demo hears on the bus, folded in by one thread: truth, estimates, plans, clock."""

    target_ids: list[str]
    vessel_ids: list[str]
    time_s: float = 0.0
    truth: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """Each target's latest truth: (time, east, north)."""
    errors: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    tracks: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    modes: dict[str, str] = field(default_factory=dict)
    ellipses: list[TargetEstimate] = field(default_factory=list)
    plans: list[FormationPlan] = field(default_factory=list)
    _last_ellipse: dict[str, float] = field(default_factory=dict)
    _truth_velocity: dict[str, tuple[float, float]] = field(default_factory=dict)

    def fold(self, key: str, payload: bytes, namespace: str) -> None:
        """Take one sample from the bus."""
        try:
            if key == keys.sim_clock(namespace):
                self.time_s = decode(SimClock, payload).time
            elif key == keys.planner_plan(namespace):
                self.plans.append(decode(FormationPlan, payload))
            elif key.startswith(f"{namespace}/sim/truth/targets/"):
                truth = decode(TargetTruth, payload)
                self.truth[truth.target] = (truth.time, truth.east, truth.north)
                self._truth_velocity[truth.target] = (truth.ve, truth.vn)
            elif key.startswith(f"{namespace}/sim/truth/vessels/"):
                state = decode(VesselState, payload)
                self.tracks.setdefault(state.vessel, []).append(
                    (state.time, state.east, state.north)
                )
                self.modes[state.vessel] = state.mode
            elif key.endswith("/estimate"):
                self._estimate(decode(TargetEstimate, payload))
        except DecodeError:
            return

    def _estimate(self, estimate: TargetEstimate) -> None:
        truth = self.truth.get(estimate.target)
        if truth is not None:
            # The truth comes once a ping cycle, an estimate when its ranges arrive (up to a
            # travel time later): the truth carried to the estimate's time, or a 1.5 m/s AUV's
            # error would count its motion in that time too.
            time_s, east, north = truth
            ve, vn = self._truth_velocity[estimate.target]
            lead_s = estimate.time - time_s
            error = float(
                np.hypot(
                    estimate.east - (east + ve * lead_s), estimate.north - (north + vn * lead_s)
                )
            )
            self.errors.setdefault(estimate.target, []).append((estimate.time, error))
        if estimate.time - self._last_ellipse.get(estimate.target, -np.inf) >= _ELLIPSE_EVERY_S:
            self._last_ellipse[estimate.target] = estimate.time
            self.ellipses.append(estimate)

    def unestimated(self) -> list[str]:
        """The targets no estimate (with its truth) has been heard of."""
        return [target for target in self.target_ids if target not in self.errors]

    def mean_error(self, start_s: float, end_s: float) -> dict[str, float]:
        """Each target's time-mean EKF error (m) over [start_s, end_s]."""
        result = {}
        for target, samples in self.errors.items():
            values = [error for t, error in samples if start_s <= t <= end_s]
            if values:
                result[target] = float(np.mean(values))
        return result

    def position(self, vessel: str, at_s: float | None = None) -> tuple[float, float] | None:
        """A vessel's true position at (or just before) ``at_s``, or its latest."""
        track = self.tracks.get(vessel)
        if not track:
            return None
        if at_s is None:
            return track[-1][1:]
        before = [sample for sample in track if sample[0] <= at_s]
        return (before[-1] if before else track[0])[1:]


@contextlib.contextmanager
def listening(files: LoopFiles, recorder: DemoRecorder, namespace: str) -> Iterator[zenoh.Session]:
    """A zenoh peer on the loop that folds the truth, estimates, plans and clock into
    ``recorder`` on one thread (the callbacks only queue)."""
    inbox: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
    with zenoh.open(
        zenoh_config(mode="peer", listen=[files.demo_endpoint], connect=[files.sim_endpoint])
    ) as session:

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

        subscribers = [
            session.declare_subscriber(key, on_sample)
            for key in (
                keys.sim_clock(namespace),
                keys.sim_truth_all(namespace),
                keys.target_estimates_all(namespace),
                keys.planner_plan(namespace),
            )
        ]

        def drain() -> None:
            while (item := inbox.get()) is not None:
                recorder.fold(*item, namespace)

        worker = threading.Thread(target=drain, name="demo-recorder", daemon=True)
        worker.start()
        # Declared after the subscribers: whoever sees it alive can count on them.
        token = session.liveliness().declare_token(keys.alive(namespace, "demo", "recorder"))
        try:
            yield session
        finally:
            token.undeclare()
            for subscriber in subscribers:
                subscriber.undeclare()
            inbox.put(None)
            worker.join(10.0)
