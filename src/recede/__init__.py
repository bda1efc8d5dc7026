"""recede: planning in the latent space of learned world models.

The public API; implementation lives in private modules.
"""

from recede.algos import (
    PETS,
    TDMPC2,
    MuZero,
    MuZeroConfig,
    PETSConfig,
    RunDir,
    TDMPC2Config,
    load_agent,
    muzero_preset,
    pets_preset,
    tdmpc2_preset,
)
from recede.control import MPC, MPCResult
from recede.data import Episode, ReplayBuffer
from recede.envs import TicTacToeEnv, tictactoe_minimax
from recede.models import (
    RSSM,
    EnsembleModel,
    FunctionModel,
    MuZeroNet,
    MuZeroNetConfig,
    RSSMConfig,
    RSSMState,
    TDMPC2Model,
    TDMPC2ModelConfig,
    WorldModel,
    known_reward,
)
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
    make_planner,
    mppi_weights,
    planner_names,
)
from recede.planners.mcts import GumbelMuZeroSearch, MuZeroSearch, SearchResult

__version__ = "0.1.0"

__all__ = [
    # models
    "WorldModel", "FunctionModel", "EnsembleModel", "known_reward", "TDMPC2Model", "TDMPC2ModelConfig",
    "MuZeroNet", "MuZeroNetConfig", "RSSM", "RSSMConfig", "RSSMState",
    # the objective
    "Objective", "BoundObjective", "Trajectory",
    # shooting planners
    "ShootingPlanner", "RandomShooting", "CEM", "ICEM", "MPPI", "GradientPlanner", "GradientRefined",
    "PlanResult", "GaussianState", "ICEMState", "mppi_weights", "colored_noise", "make_planner", "planner_names",
    # tree search
    "MuZeroSearch", "GumbelMuZeroSearch", "SearchResult",
    # control
    "MPC", "MPCResult",
    # data, environments and recipes
    "ReplayBuffer", "Episode", "TicTacToeEnv", "tictactoe_minimax",
    "PETS", "PETSConfig", "pets_preset", "TDMPC2", "TDMPC2Config", "tdmpc2_preset",
    "MuZero", "MuZeroConfig", "muzero_preset", "RunDir", "load_agent",
]
