"""`mission-planner demo`: the closed loop on one machine, joined as it would be in the field.

The loop is a harness that spans the planner and the simulator as processes; it imports neither
side's internals (only protocol, the formation engine for its summary, and the bus helpers):

- :mod:`.processes`: the run's files (the simulator's scenario, the daemon's config, written
  from their models), its loopback endpoints, and the two child processes;
- :mod:`.recorder`: what this process hears on the bus (truth, estimates, plans, clock);
- :mod:`.summary`: F, the EKF error and the CRLB before and after the re-placement;
- :mod:`.run`: :func:`run_demo`, the run itself.

The pieces are public so that the closed-loop tests can put a lossy link or a dead vessel in
between.
"""

from mission_planner.loop.processes import (
    DemoError,
    DemoInputError,
    LoopFiles,
    LoopProcesses,
    free_port,
    planner_connection,
    write_loop_files,
)
from mission_planner.loop.recorder import DemoRecorder, listening
from mission_planner.loop.run import DemoRun, run_demo
from mission_planner.loop.summary import DemoSummary, summarise

__all__ = [
    "DemoError",
    "DemoInputError",
    "DemoRecorder",
    "DemoRun",
    "DemoSummary",
    "LoopFiles",
    "LoopProcesses",
    "free_port",
    "listening",
    "planner_connection",
    "run_demo",
    "summarise",
    "write_loop_files",
]
