"""COMMAND_LONG as a state machine (the command microservice), and the commands the planner sends.

Same shape as the mission transfers (transfer.py): ``start``/``handle``/``poll``/``cancel``,
``outcome`` with a CommandResult. A command is resent on timeout with ``confirmation`` counting the
resends; MAV_RESULT_IN_PROGRESS stops the resending and waits up to IN_PROGRESS_TIMEOUT_S for the
final COMMAND_ACK.

References
----------
MAVLink command protocol, https://mavlink.io/en/services/command.html; ArduPilot Rover mode
numbers, https://ardupilot.org/rover/docs/parameters.html#mode1.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum, auto

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink.link import Message
from mission_planner.mavlink.results import CommandResult
from mission_planner.mavlink.transfer import DEFAULT_TIMEOUTS, Timeouts, Transfer, items_named
from protocol.vocabulary import RoverMode

__all__ = [
    "IN_PROGRESS_TIMEOUT_S",
    "CommandStep",
    "CommandTransfer",
    "SetMissionCurrentCommand",
    "arm",
    "change_speed",
    "mission_start",
    "set_message_interval",
    "set_mode",
]

IN_PROGRESS_TIMEOUT_S = 10.0


class CommandStep(Enum):
    """Where a command is: sent and waiting for COMMAND_ACK, acknowledged as in progress, or
    accepted and waiting for the vessel to show its effect."""

    SEND_COMMAND = auto()
    IN_PROGRESS = auto()
    AWAIT_EFFECT = auto()


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"


class CommandTransfer(Transfer[CommandResult, CommandStep]):
    """COMMAND_LONG -> COMMAND_ACK for the same command."""

    results = CommandResult

    def __init__(
        self,
        command: int,
        params: Sequence[float],
        *,
        target_system: int,
        target_component: int,
        timeouts: Timeouts = DEFAULT_TIMEOUTS,
    ) -> None:
        super().__init__(CommandStep.SEND_COMMAND, target_system, target_component, timeouts)
        if len(params) != 7:
            raise ValueError(f"COMMAND_LONG takes 7 params, got {len(params)}")
        self.command = command
        self.name = _command_name(command)
        self._params = tuple(float(p) for p in params)

    def _message(self) -> Message:
        return mavlink.MAVLink_command_long_message(
            self.target_system,
            self.target_component,
            self.command,
            min(self._retries, 255),  # confirmation is a uint8
            *self._params,
        )

    def _first_messages(self) -> list[Message]:
        return [self._message()]

    def _resend_messages(self) -> list[Message]:
        return [self._message()]

    def poll(self, now: float) -> list[Message]:
        if self.step is CommandStep.IN_PROGRESS and self.outcome is None and now >= self.deadline:
            self._finish(
                CommandResult.TIMEOUT,
                f"{self.name} in progress, no final COMMAND_ACK within {IN_PROGRESS_TIMEOUT_S:g} s",
            )
            return []
        return super().poll(now)

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.outcome is not None or msg.get_type() != "COMMAND_ACK":
            return []
        if msg.command != self.command:
            return []
        result = CommandResult.from_mav(msg.result)
        if result is CommandResult.IN_PROGRESS:
            if self.step is not CommandStep.IN_PROGRESS:
                self.step = CommandStep.IN_PROGRESS
                self.deadline = now + IN_PROGRESS_TIMEOUT_S
            return []
        if result is CommandResult.ACCEPTED:
            self._accepted(now)
        elif result is CommandResult.UNKNOWN_RESULT:
            self._finish(result, f"vessel answered {self.name} with MAV_RESULT {msg.result}")
        else:
            self._finish(result, f"vessel answered {self.name} with {result.value}")
        return []

    def _accepted(self, now: float) -> None:
        """The vessel answered ACCEPTED: done (subclasses may wait for the effect)."""
        self._finish(CommandResult.ACCEPTED, f"vessel accepted {self.name}")

    def _timed_out(self) -> None:
        attempts = self.timeouts.retries + 1
        self._finish(
            CommandResult.TIMEOUT, f"no COMMAND_ACK for {self.name} after {attempts} tries"
        )


class SetMissionCurrentCommand(CommandTransfer):
    """MAV_CMD_DO_SET_MISSION_CURRENT(seq, param2 = 1) -> COMMAND_ACK, then MISSION_CURRENT.

    ArduPilot 4.5+ with param2 = 1 makes ``seq`` the current item, resets the DO_JUMP counters and
    resumes a stopped or completed mission; it answers COMMAND_ACK and volunteers MISSION_CURRENT.
    The command is done once both came (in either order): ACCEPTED alone is not enough, since it
    is MISSION_CURRENT that shows the vessel heading for ``seq``. It names one of ``reported``
    (default ``seq``): ArduPilot reports the navigation command it runs, the first at or after
    ``seq``, or one after it that a waypoint "here" led straight on to
    (protocol.missions.reported_current). After the ACK the vessel's MISSION_CURRENT stream is
    waited for as long as ``retries + 1`` answer timeouts, without sending the command again.
    """

    def __init__(
        self,
        seq: int,
        *,
        reported: Sequence[int] = (),
        target_system: int,
        target_component: int,
        timeouts: Timeouts = DEFAULT_TIMEOUTS,
    ) -> None:
        super().__init__(
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
            (seq, 1, 0, 0, 0, 0, 0),
            target_system=target_system,
            target_component=target_component,
            timeouts=timeouts,
        )
        self.seq = seq
        self.reported = tuple(reported) or (seq,)
        self._named: int | None = None  # the item the vessel's MISSION_CURRENT named

    def handle(self, msg: Message, now: float) -> list[Message]:
        if (
            self.outcome is None
            and msg.get_type() == "MISSION_CURRENT"
            and msg.seq in self.reported
        ):
            self._named = msg.seq
            if self.step is CommandStep.AWAIT_EFFECT:
                self._done()
            return []
        return super().handle(msg, now)

    def poll(self, now: float) -> list[Message]:
        if self.step is CommandStep.AWAIT_EFFECT:
            if self.outcome is None and now >= self.deadline:
                self._finish(
                    CommandResult.TIMEOUT,
                    f"vessel accepted {self.name} but no MISSION_CURRENT named item "
                    f"{items_named(self.reported)}",
                )
            return []
        return super().poll(now)

    def _accepted(self, now: float) -> None:
        self.step = CommandStep.AWAIT_EFFECT
        if self._named is not None:
            self._done()
        else:
            self.deadline = now + self.timeouts.timeout_s * (self.timeouts.retries + 1)

    def _done(self) -> None:
        named = self._named
        heading = "" if named is None or named == self.seq else f", heading for item {named}"
        self._finish(
            CommandResult.ACCEPTED, f"vessel runs the mission from item {self.seq}{heading}"
        )


def set_mode(
    mode: RoverMode,
    *,
    target_system: int,
    target_component: int,
    timeouts: Timeouts = DEFAULT_TIMEOUTS,
) -> CommandTransfer:
    """MAV_CMD_DO_SET_MODE with an ArduPilot Rover custom mode."""
    return CommandTransfer(
        mavlink.MAV_CMD_DO_SET_MODE,
        (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode), 0, 0, 0, 0, 0),
        target_system=target_system,
        target_component=target_component,
        timeouts=timeouts,
    )


def mission_start(
    first_item: int = 0,
    *,
    target_system: int,
    target_component: int,
    timeouts: Timeouts = DEFAULT_TIMEOUTS,
) -> CommandTransfer:
    """MAV_CMD_MISSION_START from ``first_item`` to the last (param2 0). ArduPilot denies any
    first or last item but 0, and in AUTO it does nothing."""
    return CommandTransfer(
        mavlink.MAV_CMD_MISSION_START,
        (first_item, 0, 0, 0, 0, 0, 0),
        target_system=target_system,
        target_component=target_component,
        timeouts=timeouts,
    )


def arm(
    armed: bool = True,
    *,
    target_system: int,
    target_component: int,
    timeouts: Timeouts = DEFAULT_TIMEOUTS,
) -> CommandTransfer:
    """MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms (an ArduPilot boat drives only
    armed)."""
    return CommandTransfer(
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        (1 if armed else 0, 0, 0, 0, 0, 0, 0),
        target_system=target_system,
        target_component=target_component,
        timeouts=timeouts,
    )


def change_speed(
    speed_m_s: float,
    *,
    target_system: int,
    target_component: int,
    timeouts: Timeouts = DEFAULT_TIMEOUTS,
) -> CommandTransfer:
    """MAV_CMD_DO_CHANGE_SPEED: ground speed ``speed_m_s``, throttle unchanged. Rover takes it
    only while it drives to a point (AUTO, or GUIDED with a position target), until the next mode
    change; while keeping station it answers FAILED."""
    return CommandTransfer(
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        (mavlink.SPEED_TYPE_GROUNDSPEED, speed_m_s, -1, 0, 0, 0, 0),
        target_system=target_system,
        target_component=target_component,
        timeouts=timeouts,
    )


def set_message_interval(
    message_id: int,
    interval_s: float,
    *,
    target_system: int,
    target_component: int,
    timeouts: Timeouts = DEFAULT_TIMEOUTS,
) -> CommandTransfer:
    """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``message_id`` every ``interval_s`` seconds."""
    return CommandTransfer(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        (message_id, interval_s * 1e6, 0, 0, 0, 0, 0),
        target_system=target_system,
        target_component=target_component,
        timeouts=timeouts,
    )
