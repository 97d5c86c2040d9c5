"""The formation engine: pure numerics over numpy arrays, no I/O.

One entry point, :func:`optimize_formation`, in the manner of ``scipy.optimize.minimize``; the
pieces it is built from (noise model, FIM, objective and gradient, constraints, assignment) are
public too.
"""

from mission_planner.formation.assignment import assign_slots
from mission_planner.formation.constraints import Constraints
from mission_planner.formation.fim import crlb, crlb_rmse, fim
from mission_planner.formation.noise import NoiseModel, information_weight, range_std
from mission_planner.formation.objective import CRITERIA, evaluate, objective_and_gradient
from mission_planner.formation.optimize import (
    METHODS,
    FormationError,
    FormationResult,
    optimal_radius,
    optimize_formation,
)

__all__ = [
    "CRITERIA",
    "METHODS",
    "Constraints",
    "FormationError",
    "FormationResult",
    "NoiseModel",
    "assign_slots",
    "crlb",
    "crlb_rmse",
    "evaluate",
    "fim",
    "information_weight",
    "objective_and_gradient",
    "optimal_radius",
    "optimize_formation",
    "range_std",
]
