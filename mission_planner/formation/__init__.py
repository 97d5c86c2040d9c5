"""The formation engine: pure numerics over numpy arrays, no I/O.

Two entry points in the manner of ``scipy.optimize.minimize``: :func:`optimize_formation` (static
slots) and :func:`optimize_horizon` (paths over a receding horizon, for moving targets); the
pieces they are built from (noise model, FIM, objective and gradient, PCRLB recursion,
constraints, assignment) are public too.
"""

import importlib
from typing import TYPE_CHECKING, Any

from mission_planner.formation.ambiguity import (
    MIRROR_MARGIN,
    mirror_ambiguous,
    mirror_images,
    mirror_margin,
)
from mission_planner.formation.assignment import assign_slots
from mission_planner.formation.constraints import CROWDED_M, Constraints, crowded_pairs
from mission_planner.formation.fim import crlb, crlb_rmse, fim
from mission_planner.formation.noise import NoiseModel, information_weight, range_std
from mission_planner.formation.objective import evaluate, objective_and_gradient
from mission_planner.formation.optimize import (
    FormationError,
    FormationResult,
    optimal_radius,
    optimize_formation,
)

if TYPE_CHECKING:
    from mission_planner.formation.horizon import (
        GRADIENTS,
        HorizonResult,
        SolveStoppedError,
        optimize_horizon,
        shift_paths,
    )
    from mission_planner.formation.paths import (
        FOLLOW_SPEED_FRACTION,
        FOLLOW_TURN_PER_STEP_DEG,
        PathLimits,
        followable_limits,
    )
    from mission_planner.formation.pcrlb import (
        HorizonBound,
        constant_velocity_model,
        horizon_objective_and_gradient,
        position_bounds,
        predict_states,
    )

# The horizon planner's modules load when one of their names is first asked for (PEP 562): a
# static plan starts some 20 ms sooner without them.
_HORIZON_NAMES = {
    "mission_planner.formation.horizon": (
        "GRADIENTS",
        "HorizonResult",
        "SolveStoppedError",
        "optimize_horizon",
        "shift_paths",
    ),
    "mission_planner.formation.paths": (
        "FOLLOW_SPEED_FRACTION",
        "FOLLOW_TURN_PER_STEP_DEG",
        "PathLimits",
        "followable_limits",
    ),
    "mission_planner.formation.pcrlb": (
        "HorizonBound",
        "constant_velocity_model",
        "horizon_objective_and_gradient",
        "position_bounds",
        "predict_states",
    ),
}
_LAZY = {name: module for module, names in _HORIZON_NAMES.items() for name in names}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "CROWDED_M",
    "FOLLOW_SPEED_FRACTION",
    "FOLLOW_TURN_PER_STEP_DEG",
    "GRADIENTS",
    "MIRROR_MARGIN",
    "Constraints",
    "FormationError",
    "FormationResult",
    "HorizonBound",
    "HorizonResult",
    "NoiseModel",
    "PathLimits",
    "SolveStoppedError",
    "assign_slots",
    "constant_velocity_model",
    "crlb",
    "crlb_rmse",
    "crowded_pairs",
    "evaluate",
    "fim",
    "followable_limits",
    "horizon_objective_and_gradient",
    "information_weight",
    "mirror_ambiguous",
    "mirror_images",
    "mirror_margin",
    "objective_and_gradient",
    "optimal_radius",
    "optimize_formation",
    "optimize_horizon",
    "position_bounds",
    "predict_states",
    "range_std",
    "shift_paths",
]
