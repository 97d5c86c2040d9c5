"""The planner's formation for a scenario, asked of `mission-planner plan --json` as its own program.

`sim` never imports `mission_planner` (docs/design.md, "Packages and what each may import"): the
Monte Carlo study and the sweep run the planner as a process and read what it prints, a
:class:`protocol.messages.PlanReport`.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from protocol.jsonout import without_reasons
from protocol.messages import PlanReport

__all__ = ["PLANNER_TIMEOUT_S", "PlannerInputError", "planner_formation"]

PLANNER_TIMEOUT_S = 600.0
"""How long `mission-planner plan` may take for one formation before the study gives up."""


class PlannerInputError(ValueError):
    """The planner refused the scenario (its exit 2): its own message, naming the file and key."""


def planner_formation(scenario_path: Path, method: str | None = None) -> np.ndarray:
    """The slots (n, 2), ENU metres, of `mission-planner plan SCENARIO --mode static [--method
    METHOD] --json`: the static formation, also of a scenario planned in horizon mode.

    Without ``method`` the scenario's [planner] table decides. Raises PlannerInputError when the
    planner refuses the scenario (bad input here too), RuntimeError, with the planner's own
    message, when it fails, times out or prints no formation.
    """
    options = ["--mode", "static", *([] if method is None else ["--method", method])]
    name = " ".join(["`mission-planner plan", *options]) + "`"
    command = [sys.executable, "-m", "mission_planner", "plan", str(scenario_path), *options]
    try:
        done = subprocess.run(
            [*command, "--json"],
            capture_output=True,
            text=True,
            timeout=PLANNER_TIMEOUT_S,
            check=False,
        )
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"{name} took more than {PLANNER_TIMEOUT_S:g} s") from None
    if done.returncode == 2:
        raise PlannerInputError(done.stderr.strip())
    if done.returncode != 0:
        raise RuntimeError(
            f"{name} failed (exit {done.returncode}): {done.stderr.strip() or done.stdout.strip()}"
        )
    try:
        document = json.loads(done.stdout)
        if not isinstance(document, dict):
            raise ValueError("not a JSON object")
        # a null objective_before comes with its reason (protocol.jsonout): not the plan's
        report = PlanReport.model_validate(without_reasons(document))
    except ValueError as exc:  # pydantic's ValidationError is one
        raise RuntimeError(f"{name} printed no formation: {exc}") from None
    return np.array([[slot.east, slot.north] for slot in report.slots])
