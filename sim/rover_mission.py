"""ArduPilot's mission sequencing (AP_Mission) as a pure object: which item runs when.

A mission is a list of items, item 0 being home. Items are navigation commands (ids up to
MAV_CMD_NAV_LAST, 95) or "do"/condition commands. One navigation command runs at a time. The do
and condition commands between two navigation commands start when the first of them is done,
together with the next navigation command, and run one after the other while it runs (a condition
holds back the do commands after it until it is met); when that navigation command completes, any
of them not yet run are left behind. DO_JUMP is never
run itself: looking for the next command follows it to its target while it has repeats left
(param2; -1 repeats for ever), counting one repeat each time the navigation command advances
through it.

The vehicle says what each command does through two callbacks: ``start(index, item) -> bool``
(False: the vehicle cannot run it; a navigation command is then passed over, a do command is
verified at once) and ``verify(index, item) -> bool`` (True once it is done). ``complete()`` is
called when the mission runs out of navigation commands. Do commands that the mission library
runs itself (servo, relay, camera, gripper, parachute) are started and verified here, without
effect.

State, as AP_Mission: STOPPED (also before the first start), RUNNING, COMPLETE. ``start`` runs
from the first item, resetting the DO_JUMP counters; ``resume`` restarts the navigation command
where the mission was stopped (a completed mission starts again); ``set_current`` moves to an item
(running: at once; stopped: on the next resume; a completed mission becomes stopped there);
``reset`` forgets where the mission was.

References
----------
ArduPilot libraries/AP_Mission/AP_Mission.cpp (start, resume, set_current_cmd, update,
advance_current_nav_cmd, get_next_cmd; behaviour, not code); docs/design.md, "MAVLink behaviour".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem, is_nav_command

__all__ = ["LIBRARY_COMMANDS", "MissionSequencer", "MissionState"]

LIBRARY_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_DO_GRIPPER,
        mavlink.MAV_CMD_DO_SET_SERVO,
        mavlink.MAV_CMD_DO_SET_RELAY,
        mavlink.MAV_CMD_DO_REPEAT_SERVO,
        mavlink.MAV_CMD_DO_REPEAT_RELAY,
        mavlink.MAV_CMD_DO_DIGICAM_CONFIGURE,
        mavlink.MAV_CMD_DO_DIGICAM_CONTROL,
        mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        mavlink.MAV_CMD_DO_PARACHUTE,
        mavlink.MAV_CMD_DO_SET_RESUME_REPEAT_DIST,
        mavlink.MAV_CMD_IMAGE_START_CAPTURE,
        mavlink.MAV_CMD_IMAGE_STOP_CAPTURE,
        mavlink.MAV_CMD_VIDEO_START_CAPTURE,
        mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
    }
)
"""Do commands the mission library carries out itself (here: accepted, without effect)."""
_REPEAT_FOREVER = -1
_MAX_JUMPS_PER_SEARCH = 64
_MAX_DO_COMMANDS_PER_ADVANCE = 255


class MissionState(Enum):
    """AP_Mission's mission_state."""

    STOPPED = "stopped"
    RUNNING = "running"
    COMPLETE = "complete"


@dataclass(frozen=True)
class _Loaded:
    """A command as it was when it was loaded (an upload changes the list, not what runs)."""

    index: int
    item: MissionItem


class MissionSequencer:
    """The mission of one vehicle (see the module docstring).

    Parameters
    ----------
    items : callable
        Returns the mission as it is now, item 0 being home.
    start, verify : callable
        ``(index, item) -> bool``: the vehicle's start and verify of a command.
    complete : callable
        Called when the mission has no navigation command left.
    """

    def __init__(
        self,
        items: Callable[[], list[MissionItem]],
        start: Callable[[int, MissionItem], bool],
        verify: Callable[[int, MissionItem], bool],
        complete: Callable[[], None],
    ) -> None:
        self._items = items
        self._start_fn = start
        self._verify_fn = verify
        self._complete_fn = complete
        self.state = MissionState.STOPPED
        self._nav: _Loaded | None = None
        self._nav_running = False
        self._do: _Loaded | None = None
        self._do_running = False
        self._do_all_done = False
        self._jumps: dict[int, int] = {}

    @property
    def nav_index(self) -> int | None:
        """The navigation command running (or to resume at); None before any."""
        return None if self._nav is None else self._nav.index

    def start(self) -> None:
        """Run from the first item, with fresh DO_JUMP counters."""
        self.state = MissionState.RUNNING
        self.reset()
        if not self._advance_nav():
            self._complete()

    def stop(self) -> None:
        """Stop running (leaving AUTO); ``resume`` carries on from here."""
        if self.state == MissionState.RUNNING:
            self.state = MissionState.STOPPED

    def resume(self) -> None:
        """Carry on where the mission stopped, restarting its navigation command."""
        if self.state == MissionState.COMPLETE:
            self.start()
            return
        if self.state == MissionState.STOPPED:
            self.state = MissionState.RUNNING
            if self._nav is None:
                self.start()
                return
        if self._nav is not None and self._nav.index >= len(self._items()):
            self.start()  # a shorter mission came: the old place in it is gone
            return
        if self._do_running and self._do is not None:
            self.set_current(self._do.index)
        elif self._nav_running and self._nav is not None:
            self.set_current(self._nav.index)

    def reset(self) -> None:
        """Forget where the mission was and how often each DO_JUMP jumped (state unchanged)."""
        self._nav = self._do = None
        self._nav_running = self._do_running = self._do_all_done = False
        self._jumps.clear()

    def abandon(self) -> None:
        """The mission was emptied under the running vehicle: it is complete, nothing loaded."""
        self.reset()
        self.state = MissionState.COMPLETE

    def reset_jumps(self) -> None:
        """Every DO_JUMP's repeats from the start again."""
        self._jumps.clear()

    def set_current(self, index: int) -> bool:
        """Make ``index`` the current item (0: the first); False if there is no such item."""
        items = self._items()
        if index >= len(items) or len(items) <= 1:
            return False
        self._do, self._do_running, self._do_all_done = None, False, False
        self._nav_running = False
        if index == 0 or self.state == MissionState.COMPLETE:
            self._jumps.clear()
            index = max(index, 1)
        if self.state != MissionState.RUNNING:
            # Point at the navigation command to resume at, running nothing yet.
            while not self._nav_running:
                found = self._next(index, count_jumps=True)
                if found is None:
                    self._nav = None
                    return False
                loaded = _Loaded(found, items[found])
                if is_nav_command(loaded.item.command):
                    self._nav, self._nav_running = loaded, True
                elif not self._do_running:
                    self._do, self._do_running = loaded, True
                index = found + 1
            self._do_all_done = not self._do_running
            self.state = MissionState.STOPPED
            return True
        if not self._advance_nav(index):
            self._complete()
            return False
        return True

    def restart_nav(self) -> bool:
        """Start the running navigation command again from the list as it is now."""
        if self.state != MissionState.RUNNING or self._nav is None:
            return False
        if not 0 < self._nav.index < len(self._items()):
            return False
        return self.set_current(self._nav.index)

    def update(self) -> None:
        """One step of a running mission: verify the commands running, start the next ones."""
        if self.state != MissionState.RUNNING or len(self._items()) <= 1:
            return
        if not self._nav_running or self._nav is None:
            if not self._advance_nav():
                self._complete()
                return
        elif self._verify(self._nav):
            self._nav_running = False
            if not self._advance_nav():
                self._complete()
                return
        if not self._do_running:
            self._advance_do()
        elif self._do is not None and self._verify(self._do):
            self._do_running = False

    # -- AP_Mission's search and advance --------------------------------------------------------

    def _complete(self) -> None:
        self.state = MissionState.COMPLETE
        self._complete_fn()

    def _start(self, loaded: _Loaded) -> bool:
        if loaded.item.command in LIBRARY_COMMANDS:
            return True
        return self._start_fn(loaded.index, loaded.item)

    def _verify(self, loaded: _Loaded) -> bool:
        if loaded.item.command in LIBRARY_COMMANDS:
            return True
        return self._verify_fn(loaded.index, loaded.item)

    def _next(self, index: int, *, count_jumps: bool) -> int | None:
        """The first item at or after ``index`` that is not a DO_JUMP, jumps followed."""
        items = self._items()
        first_jump = None
        jumps_left = _MAX_JUMPS_PER_SEARCH
        while index < len(items):
            item = items[index]
            if item.command != mavlink.MAV_CMD_DO_JUMP:
                return index
            jumps_left -= 1
            target = int(item.param1)
            if jumps_left < 0 or not 0 < target < len(items):
                return None
            if not count_jumps and first_jump == index:
                return None  # a loop that no advance will leave
            first_jump = index if first_jump is None else first_jump
            repeats = int(item.param2)
            if repeats == _REPEAT_FOREVER:
                index = target
            elif self._jumps.get(index, 0) < repeats:
                if count_jumps:
                    self._jumps[index] = self._jumps.get(index, 0) + 1
                index = target
            else:
                index += 1
        return None

    def next_nav_index(self, index: int) -> int | None:
        """The first navigation command at or after ``index`` (jumps followed, not counted)."""
        items = self._items()
        while index < len(items):
            found = self._next(index, count_jumps=False)
            if found is None:
                return None
            if is_nav_command(items[found].command):
                return found
            index = found + 1
        return None

    def _advance_nav(self, start_index: int | None = None) -> bool:
        """Load and start the next navigation command, and the first do command before it."""
        if self.state != MissionState.RUNNING or self._nav_running:
            return False
        self._do, self._do_running, self._do_all_done = None, False, False
        if start_index is not None:
            index = start_index
        else:
            index = 1 if self._nav is None else self._nav.index + 1
        items = self._items()
        do_commands_left = _MAX_DO_COMMANDS_PER_ADVANCE
        while not self._nav_running:
            found = self._next(index, count_jumps=True)
            if found is None:
                return False
            loaded = _Loaded(found, items[found])
            if is_nav_command(loaded.item.command):
                self._nav = loaded
                self._nav_running = self._start(loaded)
            elif not self._do_running:
                self._do, self._do_running = loaded, True
                self._start(loaded)
            else:
                do_commands_left -= 1
                if do_commands_left == 0:
                    return False
            index = found + 1
        self._do_all_done = not self._do_running
        return True

    def _advance_do(self) -> None:
        if self.state != MissionState.RUNNING or self._do_all_done:
            return
        if self._do is not None:
            index = self._do.index + 1
        else:
            index = 1 if self._nav is None else self._nav.index + 1
        items = self._items()
        found = self._next(index, count_jumps=False) if index < len(items) else None
        if found is None or is_nav_command(items[found].command):
            self._do_all_done = True
            return
        self._do, self._do_running = _Loaded(found, items[found]), True
        self._start(self._do)
