"""recede: planning in the latent space of learned world models.

The public API; implementation lives in private modules.
"""

from recede.control import MPC, MPCResult
from recede.models import FunctionModel, WorldModel
from recede.objectives import BoundObjective, Objective, Trajectory
from recede.planners import (
    CEM,
    ICEM,
    MPPI,
    GaussianState,
    GradientPlanner,
    GradientRefined,
    ICEMState,
    PlanResult,
    RandomShooting,
    ShootingPlanner,
    colored_noise,
    mppi_weights,
)

__version__ = "0.1.0"

__all__ = [
    "WorldModel", "FunctionModel",
    "Objective", "BoundObjective", "Trajectory",
    "ShootingPlanner", "RandomShooting", "CEM", "ICEM", "MPPI", "GradientPlanner", "GradientRefined",
    "PlanResult", "GaussianState", "ICEMState", "mppi_weights", "colored_noise",
    "MPC", "MPCResult",
]
