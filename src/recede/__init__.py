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

from recede.algos import PETS, PETSConfig, RunDir, load_agent, pets_preset  # noqa: E402
from recede.data import Episode, ReplayBuffer  # noqa: E402
from recede.models import EnsembleModel, known_reward  # noqa: E402

__all__ += ["EnsembleModel", "known_reward", "ReplayBuffer", "Episode", "PETS", "PETSConfig", "pets_preset",
            "RunDir", "load_agent"]

from recede.algos import TDMPC2, TDMPC2Config, tdmpc2_preset  # noqa: E402
from recede.models import TDMPC2Model, TDMPC2ModelConfig  # noqa: E402

__all__ += ["TDMPC2", "TDMPC2Config", "tdmpc2_preset", "TDMPC2Model", "TDMPC2ModelConfig"]

from recede.algos import MuZero, MuZeroConfig, muzero_preset  # noqa: E402
from recede.envs import TicTacToeEnv, tictactoe_minimax  # noqa: E402
from recede.models import MuZeroNet, MuZeroNetConfig  # noqa: E402

__all__ += ["MuZero", "MuZeroConfig", "muzero_preset", "MuZeroNet", "MuZeroNetConfig", "TicTacToeEnv",
            "tictactoe_minimax"]
