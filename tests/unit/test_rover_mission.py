"""ArduPilot's mission sequencing (sim.rover_mission) against scripted start and verify callbacks."""

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem
from sim.rover_mission import MissionSequencer, MissionState

HOME = MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=0, y=0)


def waypoint():
    return MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=1, y=1)


def do(command=mavlink.MAV_CMD_DO_CHANGE_SPEED, **params):
    return MissionItem(command=command, x=0, y=0, **params)


class Vehicle:
    """Starts every command it is given; a navigation command is done when ``done`` says so."""

    def __init__(self, items):
        self.items = [HOME, *items]
        self.started = []
        self.done = set()
        self.completed = 0
        self.mission = MissionSequencer(lambda: self.items, self.start, self.verify, self.complete)

    def start(self, index, item):
        self.started.append(index)
        return item.command != mavlink.MAV_CMD_NAV_TAKEOFF

    def verify(self, index, item):
        return index in self.done or item.command != mavlink.MAV_CMD_NAV_WAYPOINT

    def complete(self):
        self.completed += 1

    def finish(self, index, steps=3):
        self.done.add(index)
        for _ in range(steps):
            self.mission.update()


def test_do_commands_between_two_waypoints_start_when_the_first_is_done_in_order():
    vehicle = Vehicle([waypoint(), do(), do(), waypoint()])
    vehicle.mission.start()
    assert vehicle.started == [1]
    vehicle.mission.update()
    assert vehicle.started == [1]  # the do commands wait for waypoint 1
    vehicle.finish(1)
    assert vehicle.started == [1, 2, 4, 3]  # the first do with the next waypoint, then the other
    vehicle.finish(4)
    assert vehicle.mission.state == MissionState.COMPLETE and vehicle.completed == 1


def test_a_navigation_command_the_vehicle_cannot_run_is_passed_over():
    vehicle = Vehicle([MissionItem(command=mavlink.MAV_CMD_NAV_TAKEOFF, x=1, y=1), waypoint()])
    vehicle.mission.start()
    assert vehicle.started == [1, 2] and vehicle.mission.nav_index == 2


def test_a_jump_for_ever_loops_until_the_current_item_is_set_past_it():
    vehicle = Vehicle(
        [waypoint(), do(mavlink.MAV_CMD_DO_JUMP, param1=1.0, param2=-1.0), waypoint()]
    )
    vehicle.mission.start()
    for _ in range(5):
        vehicle.finish(1, steps=1)
        vehicle.done.discard(1)
    assert vehicle.started.count(1) == 6 and 3 not in vehicle.started
    assert vehicle.mission.set_current(3)
    assert vehicle.mission.nav_index == 3


def test_set_current_while_stopped_runs_nothing_until_resumed_there():
    vehicle = Vehicle([waypoint(), waypoint(), waypoint()])
    vehicle.mission.start()
    vehicle.mission.stop()
    assert vehicle.mission.set_current(3)
    assert vehicle.started == [1] and vehicle.mission.state == MissionState.STOPPED
    vehicle.mission.resume()
    assert vehicle.started == [1, 3] and vehicle.mission.state == MissionState.RUNNING


def test_a_completed_mission_set_current_stays_stopped_and_resume_starts_there():
    vehicle = Vehicle([waypoint()])
    vehicle.mission.start()
    vehicle.finish(1)
    assert vehicle.mission.state == MissionState.COMPLETE
    assert vehicle.mission.set_current(1)
    assert vehicle.mission.state == MissionState.STOPPED
    vehicle.mission.update()
    assert vehicle.started == [1]
    vehicle.mission.resume()
    assert vehicle.started == [1, 1]
