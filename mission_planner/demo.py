"""`mission-planner demo`: the closed loop on one machine, joined as it would be in the field.

The simulator (`mission-sim run`) and the planner daemon (`mission-planner serve`) run as separate
processes on loopback: the simulator's embedded zenoh session listens on a free port, the daemon
and this process connect to it (and this process to the daemon's own endpoint), and every vessel
speaks MAVLink over UDP (vessels without a ``mavlink`` endpoint in the scenario get a free port).

The run: the vessels start where the scenario puts them and the EKF converges there for
``warmup_s`` (the "before" window is its last ``window_s``); then the daemon is started, plans,
and sends the fleet to the formation; the "after" window is the run's last ``window_s``. This
process records the ground truth, the estimates and the plans from the bus, shows progress, and
summarises: F and the EKF error before and after, and the CRLB.

The pieces (:class:`DemoRecorder`, :func:`summarise`, :class:`LoopProcesses`) are public so that
the closed-loop tests can put a lossy link or a dead vessel in between.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w
import zenoh

from mission_planner.formation import crlb_rmse, evaluate
from mission_planner.plan import objective_options
from mission_planner.service.bus import BusError, ask_status
from protocol import keys
from protocol.messages import (
    DecodeError,
    FormationPlan,
    PlannerStatus,
    SimClock,
    TargetEstimate,
    TargetTruth,
    VesselState,
    decode,
)
from protocol.scenario import Scenario, load_scenario
from protocol.zenoh_config import zenoh_config

__all__ = [
    "DemoError",
    "DemoRecorder",
    "DemoSummary",
    "LoopFiles",
    "LoopProcesses",
    "free_port",
    "planner_connection",
    "run_demo",
    "summarise",
    "write_loop_files",
]


class DemoError(RuntimeError):
    """The loop did not run as it should; the message says where to look."""


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port of 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def planner_connection(sim_endpoint: str) -> str:
    """The planner's side of a vessel's MAVLink endpoint in the simulator (udpin -> udpout,
    tcpin -> tcp)."""
    kind, _, address = sim_endpoint.partition(":")
    sides = {"udpin": "udpout", "tcpin": "tcp"}
    if kind not in sides:
        raise DemoError(f"vessel endpoint {sim_endpoint!r}: the demo needs udpin: or tcpin:")
    return f"{sides[kind]}:{address}"


@dataclass(frozen=True)
class LoopFiles:
    """What a closed-loop run needs on disk, and the endpoints it uses."""

    scenario: Path
    planner_config: Path
    plan_log: Path
    sim_endpoint: str
    planner_endpoint: str
    demo_endpoint: str
    vessel_endpoints: dict[str, str]


def write_loop_files(
    scenario_path: Path,
    work_dir: Path,
    *,
    policy: dict[str, object] | None = None,
    connections: dict[str, str] | None = None,
) -> LoopFiles:
    """The simulator's scenario (every vessel with a MAVLink endpoint) and the daemon's config.

    ``connections`` replaces the planner's side of some vessels' links (a proxy in between).
    """
    scenario = load_scenario(scenario_path)
    document = scenario.model_dump(mode="json", exclude_none=True)
    endpoints = {}
    for vessel in document["vessels"]:
        vessel.setdefault("mavlink", f"udpin:127.0.0.1:{free_port()}")
        endpoints[vessel["id"]] = vessel["mavlink"]
    sim_endpoint, planner_endpoint, demo_endpoint = (
        f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}" for _ in range(3)
    )
    document["zenoh"] = {"mode": "peer", "namespace": scenario.zenoh.namespace}
    work_dir.mkdir(parents=True, exist_ok=True)
    run_scenario = work_dir / "scenario.toml"
    run_scenario.write_text(tomli_w.dumps(document))
    plan_log = work_dir / "planner.sqlite"
    config = {
        "datum": scenario.datum.model_dump(),
        "noise": scenario.noise.model_dump(),
        "planner": scenario.planner.model_dump(exclude_none=True),
        "zenoh": {
            "mode": "peer",
            "namespace": scenario.zenoh.namespace,
            # The daemon starts last: it connects to the peers already up, so that nothing it
            # publishes is missed (peers do not relay for each other).
            "connect": [sim_endpoint, demo_endpoint],
            "listen": [planner_endpoint],
        },
        "policy": {"replan_threshold": 0.1, "min_interval_s": 30.0, **(policy or {})},
        "execution": {"backoff_initial_s": 0.5, "backoff_max_s": 5.0},
        "log": {"plan_log": str(plan_log)},
        "targets": [{"id": t.id, "weight": t.weight} for t in scenario.targets],
        "vessels": [
            {
                "id": v.id,
                "sysid": v.sysid,
                "compid": v.compid,
                "max_speed": v.max_speed,
                "loiter_radius": v.loiter_radius,
                "connection": (connections or {}).get(v.id, planner_connection(endpoints[v.id])),
                **({"signing_key": v.signing_key} if v.signing_key else {}),
            }
            for v in scenario.vessels
        ],
    }
    planner_config = work_dir / "planner.toml"
    planner_config.write_text(tomli_w.dumps(config))
    return LoopFiles(
        run_scenario,
        planner_config,
        plan_log,
        sim_endpoint,
        planner_endpoint,
        demo_endpoint,
        endpoints,
    )


class LoopProcesses:
    """The simulator and the daemon as child processes, each logging to a file of ``work_dir``;
    both stopped (SIGTERM, then a bounded wait) when the block ends."""

    def __init__(
        self,
        files: LoopFiles,
        work_dir: Path,
        *,
        speed: str,
        duration_s: float,
        waits: Sequence[tuple[float, str]] = (),
    ) -> None:
        self.files = files
        self.work_dir = work_dir
        self._speed = speed
        self._duration_s = duration_s
        self._waits = list(waits)
        self.sim: subprocess.Popen | None = None
        self.planner: subprocess.Popen | None = None
        self._logs: list = []

    def _spawn(self, name: str, arguments: list[str]) -> subprocess.Popen:
        log = (self.work_dir / f"{name}.log").open("ab")
        self._logs.append(log)
        return subprocess.Popen(
            [sys.executable, "-m", *arguments],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def start_sim(self) -> None:
        """`mission-sim run` on the loop's scenario, listening on the loop's zenoh endpoint,
        keeping to real time from each of ``waits`` (sim time, liveliness key) until that token
        is alive."""
        arguments = ["sim", "run", str(self.files.scenario), "--speed", self._speed]
        arguments += ["--duration", str(self._duration_s), "--listen", self.files.sim_endpoint]
        for at_s, key in self._waits:
            arguments += ["--wait-for", f"{at_s:g}:{key}"]
        self.sim = self._spawn("sim", arguments)

    def start_planner(self) -> None:
        """`mission-planner serve` on the loop's config."""
        self.planner = self._spawn(
            "planner", ["mission_planner", "serve", "--config", str(self.files.planner_config)]
        )

    def log(self, name: str) -> str:
        """The last lines a child wrote, for error messages."""
        path = self.work_dir / f"{name}.log"
        return (
            "\n".join(path.read_text(errors="replace").splitlines()[-15:]) if path.exists() else ""
        )

    def check(self) -> None:
        """DemoError if a child ended with an error."""
        for name, process in (("sim", self.sim), ("planner", self.planner)):
            if process is not None and process.poll() not in (None, 0):
                raise DemoError(f"{name} exited with {process.returncode}:\n{self.log(name)}")

    def __enter__(self) -> LoopProcesses:
        return self

    def __exit__(self, *exc_info: object) -> None:
        for process in (self.planner, self.sim):
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in (self.planner, self.sim):
            if process is None:
                continue
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(10)
        for log in self._logs:
            log.close()


_ELLIPSE_EVERY_S = 20.0
_MIN_WINDOW_S = 10.0
_TAKEOVER_TIMEOUT_S = 60.0


@dataclass
class DemoRecorder:
    """What the demo hears on the bus, folded in by one thread: truth, estimates, plans, clock."""

    target_ids: list[str]
    vessel_ids: list[str]
    time_s: float = 0.0
    truth: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    errors: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    tracks: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    modes: dict[str, str] = field(default_factory=dict)
    ellipses: list[TargetEstimate] = field(default_factory=list)
    plans: list[FormationPlan] = field(default_factory=list)
    _last_ellipse: dict[str, float] = field(default_factory=dict)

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
            error = float(np.hypot(estimate.east - truth[1], estimate.north - truth[2]))
            self.errors.setdefault(estimate.target, []).append((estimate.time, error))
        if estimate.time - self._last_ellipse.get(estimate.target, -np.inf) >= _ELLIPSE_EVERY_S:
            self._last_ellipse[estimate.target] = estimate.time
            self.ellipses.append(estimate)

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


@dataclass(frozen=True)
class DemoSummary:
    """The outcome of a closed-loop run (see :func:`summarise`)."""

    objective_before: float
    objective_after: float
    error_before: float
    error_after: float
    crlb_before: float
    crlb_after: float
    replans: int
    uploads: int
    elapsed_s: float
    per_target: dict[str, dict[str, float]]
    formation_before: dict[str, tuple[float, float]]
    formation_after: dict[str, tuple[float, float]]
    slots: dict[str, tuple[float, float]]
    settled: bool
    window_before: tuple[float, float]
    window_after: tuple[float, float]

    def undefined_reasons(self) -> dict[str, str]:
        """Why a value of :meth:`to_json` can be undefined (protocol.jsonout writes it as null
        with the reason beside it)."""
        singular = "F = -inf: the vessels' ranges do not fix every target (singular information)"
        return {
            "objective_before": singular,
            "objective_after": singular,
            "crlb_before": singular,
            "crlb_after": singular,
            "error_before": "no estimate with its truth in the window before the re-placement, "
            f"{self.window_before[0]:g}-{self.window_before[1]:g} s",
            "error_after": "no estimate with its truth in the last window of the run, "
            f"{self.window_after[0]:g}-{self.window_after[1]:g} s",
        }

    def to_json(self) -> dict[str, object]:
        """The JSON object of `mission-planner demo --json` (non-finite values still in)."""
        return {
            "window_before": list(self.window_before),
            "window_after": list(self.window_after),
            "objective_before": self.objective_before,
            "objective_after": self.objective_after,
            "error_before": self.error_before,
            "error_after": self.error_after,
            "crlb_before": self.crlb_before,
            "crlb_after": self.crlb_after,
            "replans": self.replans,
            "uploads": self.uploads,
            "elapsed_s": self.elapsed_s,
            "settled": self.settled,
            "per_target": self.per_target,
            "formation_before": {k: list(v) for k, v in self.formation_before.items()},
            "formation_after": {k: list(v) for k, v in self.formation_after.items()},
            "slots": {k: list(v) for k, v in self.slots.items()},
        }


def summarise(
    recorder: DemoRecorder,
    scenario: Scenario,
    *,
    before: tuple[float, float],
    after: tuple[float, float],
    status: PlannerStatus | None,
    elapsed_s: float,
    loiter_radius_m: float,
) -> DemoSummary:
    """F, EKF error and CRLB in the two windows; ``settled`` if every vessel was within
    ``loiter_radius_m`` (plus GPS slack) of its last slot through the "after" window."""
    noise = scenario.noise.model()
    targets = np.array([recorder.truth[t][1:] for t in recorder.target_ids])
    depth = np.array([t.depth for t in scenario.targets])
    weights = np.array([t.weight for t in scenario.targets])
    options = objective_options(scenario.planner)
    bound_options = {key: options[key] for key in ("full_gaussian", "max_range")}
    formations = {}
    for name, at_s in (("before", before[1]), ("after", after[1])):
        formations[name] = {v: recorder.position(v, at_s) for v in recorder.vessel_ids}
    objectives, bounds = {}, {}
    for name, formation in formations.items():
        points = np.array([formation[v] for v in recorder.vessel_ids])
        objectives[name] = evaluate(points, targets, depth, noise, weights=weights, **options)
        bounds[name] = crlb_rmse(points, targets, depth, noise, **bound_options)
    errors_before = recorder.mean_error(*before)
    errors_after = recorder.mean_error(*after)
    plan = recorder.plans[-1] if recorder.plans else None
    slots = {} if plan is None else {s.vessel: (s.east, s.north) for s in plan.slots}
    settled = bool(slots) and all(
        np.hypot(*(np.array(p[1:]) - slots[v])) <= loiter_radius_m + 3.0
        for v in slots
        for p in recorder.tracks.get(v, [])
        if after[0] <= p[0] <= after[1]
    )
    per_target = {
        target: {
            "error_before": errors_before.get(target, float("nan")),
            "error_after": errors_after.get(target, float("nan")),
            "crlb_before": float(bounds["before"][index]),
            "crlb_after": float(bounds["after"][index]),
        }
        for index, target in enumerate(recorder.target_ids)
    }
    return DemoSummary(
        objective_before=float(objectives["before"]),
        objective_after=float(objectives["after"]),
        error_before=float(np.mean(list(errors_before.values())))
        if errors_before
        else float("nan"),
        error_after=float(np.mean(list(errors_after.values()))) if errors_after else float("nan"),
        crlb_before=float(np.mean(bounds["before"])),
        crlb_after=float(np.mean(bounds["after"])),
        replans=0 if status is None else status.replans,
        uploads=0 if status is None else status.uploads,
        elapsed_s=elapsed_s,
        per_target=per_target,
        formation_before=formations["before"],
        formation_after=formations["after"],
        slots=slots,
        settled=settled,
        window_before=before,
        window_after=after,
    )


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


class _Takeover:
    """Says (a liveliness token) when the daemon has taken the fleet over: its plan's every
    vessel has its mission uploaded and started, or ``_TAKEOVER_TIMEOUT_S`` have gone by."""

    def __init__(self, session: zenoh.Session, namespace: str, key: str, *, wanted: bool) -> None:
        self._wanted = wanted  # only a run at full speed waits for the take-over
        self._session = session
        self._namespace = namespace
        self._key = key
        self._started_at: float | None = None
        self._next_check = 0.0
        self.token: zenoh.LivelinessToken | None = None

    def start(self) -> None:
        """The daemon has been started."""
        if self._wanted:
            self._started_at = time.monotonic()

    def check(self) -> None:
        """Ask the daemon every half second until it has taken over."""
        now = time.monotonic()
        if self._started_at is None or self.token is not None or now < self._next_check:
            return
        self._next_check = now + 0.5
        try:
            status = ask_status(self._session, self._namespace, timeout_s=1.0)
            done = status.plan is not None and status.uploads >= len(status.plan.slots)
        except BusError:
            done = False
        if done or now - self._started_at > _TAKEOVER_TIMEOUT_S:
            self.token = self._session.liveliness().declare_token(self._key)


def run_demo(
    scenario_path: Path,
    work_dir: Path,
    *,
    speed: str = "10",
    duration_s: float = 360.0,
    warmup_s: float = 60.0,
    window_s: float = 30.0,
    on_progress: Callable[[DemoRecorder], None] | None = None,
    connections: dict[str, str] | None = None,
    policy: dict[str, object] | None = None,
) -> tuple[DemoSummary, DemoRecorder, Scenario]:
    """Run the closed loop (see the module docstring) and summarise it.

    At ``speed`` max the simulator keeps to real time until this process's recorder is up and,
    from ``warmup_s``, until the daemon has taken the fleet over (every planned vessel's mission
    uploaded and started, or ``_TAKEOVER_TIMEOUT_S`` gone by): the daemon then acts in sim time
    as it would in the field, however fast the rest runs. The windows shrink to a third of what
    follows the warm-up (down to ``_MIN_WINDOW_S``) in a short run.

    ``on_progress`` is called with the recorder about ten times a second; ``connections`` and
    ``policy`` go to :func:`write_loop_files` (a proxy in a vessel's link, other replan settings).
    """
    window_s = min(window_s, (duration_s - warmup_s) / 3.0)
    if window_s < _MIN_WINDOW_S:
        raise DemoError(
            f"--duration {duration_s:g} s leaves no time to re-place the fleet after the "
            f"{warmup_s:g} s warm-up: give at least {warmup_s + 3.0 * _MIN_WINDOW_S:g} s"
        )
    started = time.monotonic()
    scenario = load_scenario(scenario_path)
    files = write_loop_files(scenario_path, work_dir, policy=policy, connections=connections)
    namespace = scenario.zenoh.namespace
    recorder = DemoRecorder([t.id for t in scenario.targets], [v.id for v in scenario.vessels])
    taken_over = keys.alive(namespace, "demo", "taken-over")
    status = None
    with (
        LoopProcesses(
            files,
            work_dir,
            speed=speed,
            duration_s=duration_s,
            waits=[(0.0, keys.alive(namespace, "demo", "recorder")), (warmup_s, taken_over)]
            if speed == "max"
            else [],
        ) as loop,
        listening(files, recorder, namespace) as session,
    ):
        loop.start_sim()
        takeover = _Takeover(session, namespace, taken_over, wanted=speed == "max")
        while loop.sim.poll() is None:
            loop.check()
            if loop.planner is None and recorder.time_s >= warmup_s:
                loop.start_planner()
                takeover.start()
            takeover.check()
            if on_progress is not None:
                on_progress(recorder)
            if loop.planner is not None and recorder.time_s >= duration_s - 1.0:
                with contextlib.suppress(Exception):
                    status = ask_status(session, namespace, timeout_s=2.0)
                break
            time.sleep(0.1)
        loop.check()
        if loop.planner is None:
            raise DemoError(f"the simulator ended before the warm-up was over:\n{loop.log('sim')}")
        if not recorder.plans:
            raise DemoError(f"the planner made no plan:\n{loop.log('planner')}")
        while loop.sim.poll() is None and time.monotonic() - started < duration_s * 10:
            time.sleep(0.1)
    summary = summarise(
        recorder,
        scenario,
        before=(warmup_s - window_s, warmup_s),
        after=(duration_s - window_s, duration_s),
        status=status,
        elapsed_s=time.monotonic() - started,
        loiter_radius_m=max(v.loiter_radius for v in scenario.vessels),
    )
    return summary, recorder, scenario
