"""How a mission transfer or a command ended: one result enum each, one outcome type for both.

MissionResult names every MAV_MISSION_RESULT (value: its MAVLink name) and adds the ways a transfer
ends that the vessel does not report (TIMEOUT, NO_HEARTBEAT, ...). CommandResult does the same for
MAV_RESULT. An Outcome reads as one line that names the cause: ``str(outcome)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem

__all__ = ["CommandResult", "MissionResult", "Outcome"]


class MissionResult(Enum):
    """The end of a mission transfer. Members valued ``MAV_MISSION_*`` are the vessel's own answer."""

    SUCCESS = "MAV_MISSION_ACCEPTED"
    ERROR = "MAV_MISSION_ERROR"
    UNSUPPORTED_FRAME = "MAV_MISSION_UNSUPPORTED_FRAME"
    UNSUPPORTED = "MAV_MISSION_UNSUPPORTED"
    NO_SPACE = "MAV_MISSION_NO_SPACE"
    INVALID = "MAV_MISSION_INVALID"
    INVALID_PARAM1 = "MAV_MISSION_INVALID_PARAM1"
    INVALID_PARAM2 = "MAV_MISSION_INVALID_PARAM2"
    INVALID_PARAM3 = "MAV_MISSION_INVALID_PARAM3"
    INVALID_PARAM4 = "MAV_MISSION_INVALID_PARAM4"
    INVALID_PARAM5_X = "MAV_MISSION_INVALID_PARAM5_X"
    INVALID_PARAM6_Y = "MAV_MISSION_INVALID_PARAM6_Y"
    INVALID_PARAM7 = "MAV_MISSION_INVALID_PARAM7"
    INVALID_SEQUENCE = "MAV_MISSION_INVALID_SEQUENCE"
    DENIED = "MAV_MISSION_DENIED"
    OPERATION_CANCELLED = "MAV_MISSION_OPERATION_CANCELLED"
    # Ours: the vessel did not say.
    TIMEOUT = "timeout"
    NO_HEARTBEAT = "no heartbeat"
    CANCELLED = "cancelled"
    PROTOCOL_ERROR = "protocol error"
    INVALID_INPUT = "invalid input"
    BUSY = "busy"
    MISMATCH = "mission differs"
    LINK_ERROR = "link error"

    @classmethod
    def from_mav(cls, code: int) -> MissionResult:
        """The member for a MAV_MISSION_RESULT code; codes this dialect does not know are ERROR."""
        entry = mavlink.enums["MAV_MISSION_RESULT"].get(code)
        try:
            return cls(entry.name) if entry is not None else cls.ERROR
        except ValueError:
            return cls.ERROR


class CommandResult(Enum):
    """The end of a COMMAND_LONG. Members valued ``MAV_RESULT_*`` are the vessel's COMMAND_ACK.

    The MAV_RESULT values of pymavlink's message set; newer codes (CANCELLED, ...) arrive as
    UNKNOWN_RESULT, with the number in the outcome's detail.
    """

    ACCEPTED = "MAV_RESULT_ACCEPTED"
    TEMPORARILY_REJECTED = "MAV_RESULT_TEMPORARILY_REJECTED"
    DENIED = "MAV_RESULT_DENIED"
    UNSUPPORTED = "MAV_RESULT_UNSUPPORTED"
    FAILED = "MAV_RESULT_FAILED"
    IN_PROGRESS = "MAV_RESULT_IN_PROGRESS"
    COMMAND_LONG_ONLY = "MAV_RESULT_COMMAND_LONG_ONLY"
    COMMAND_INT_ONLY = "MAV_RESULT_COMMAND_INT_ONLY"
    # Ours.
    UNKNOWN_RESULT = "unknown MAV_RESULT"
    TIMEOUT = "timeout"
    CANCELLED = "cancelled"
    NO_HEARTBEAT = "no heartbeat"
    BUSY = "busy"
    LINK_ERROR = "link error"

    @classmethod
    def from_mav(cls, code: int) -> CommandResult:
        """The member for a MAV_RESULT code; codes this dialect does not know are UNKNOWN_RESULT."""
        entry = mavlink.enums["MAV_RESULT"].get(code)
        try:
            return cls(entry.name) if entry is not None else cls.UNKNOWN_RESULT
        except ValueError:
            return cls.UNKNOWN_RESULT


_SUCCESS = (MissionResult.SUCCESS, CommandResult.ACCEPTED)


@dataclass(frozen=True)
class Outcome:
    """How an operation ended.

    ``step`` is the last step the transfer reached (an enum member of its step type, None when it
    never started); ``items`` are the items uploaded (placeholder included) or downloaded.
    """

    result: MissionResult | CommandResult
    detail: str
    step: Enum | None = None
    items: tuple[MissionItem, ...] = ()

    @property
    def ok(self) -> bool:
        """True if the vessel accepted (mission) or acknowledged ACCEPTED (command)."""
        return self.result in _SUCCESS

    def __str__(self) -> str:
        where = f" [step {self.step.name}]" if self.step is not None else ""
        return f"{self.result.value}: {self.detail}{where}"
