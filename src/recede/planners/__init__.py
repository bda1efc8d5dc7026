"""Search: shooting planners that see only an objective ``f(actions [B,N,H,A]) -> returns [B,N]``."""

from recede.planners._base import GaussianState, PlanResult, ShootingPlanner
from recede.planners._cem import CEM
from recede.planners._gradient import GradientPlanner, GradientRefined
from recede.planners._icem import ICEM, ICEMState, colored_noise
from recede.planners._mppi import MPPI, RELATIVE_TEMPERATURE, mppi_weights, normalized_mppi_weights
from recede.planners._random_shooting import RandomShooting
from recede.planners._registry import make_planner, planner_names

__all__ = [
    "PlanResult", "GaussianState", "ICEMState", "ShootingPlanner",
    "RandomShooting", "CEM", "ICEM", "MPPI", "GradientPlanner", "GradientRefined",
    "mppi_weights", "normalized_mppi_weights", "RELATIVE_TEMPERATURE", "colored_noise", "make_planner",
    "planner_names",
]
