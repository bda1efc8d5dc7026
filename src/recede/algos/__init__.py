"""Published systems as recipes that compose models, objectives, planners and control (PETS, ...)."""

from recede.algos._agent import Agent, EvalResult, NonFiniteLossError
from recede.algos._config import PlanningError, RecipeConfig, ResumeError, resume_config
from recede.algos._pets import PETS, PRESETS, PETSConfig, pets_preset
from recede.algos._run import RunDir, load_agent, recipe_names, register_recipe

__all__ = ["Agent", "EvalResult", "NonFiniteLossError", "PlanningError", "RecipeConfig", "ResumeError", "resume_config",
           "PETS", "PETSConfig", "pets_preset", "PRESETS", "RunDir", "load_agent", "register_recipe", "recipe_names"]

from recede.algos.tdmpc2 import (  # noqa: E402
    TDMPC2,
    TDMPC2_PRESETS,
    TDMPC2Config,
    TDMPC2Task,
    heuristic_discount,
    policy_loss,
    td_targets,
    tdmpc2_losses,
    tdmpc2_planner,
    tdmpc2_preset,
)

__all__ += ["TDMPC2", "TDMPC2Config", "TDMPC2Task", "tdmpc2_preset", "TDMPC2_PRESETS", "td_targets",
            "tdmpc2_losses", "policy_loss", "heuristic_discount", "tdmpc2_planner"]

from recede.algos.muzero import (  # noqa: E402
    MUZERO_PRESETS,
    MuZero,
    MuZeroConfig,
    muzero_loss,
    muzero_preset,
    n_step_targets,
    play_vs_expert,
    play_vs_minimax,
)

__all__ += ["MuZero", "MuZeroConfig", "muzero_preset", "MUZERO_PRESETS", "muzero_loss", "n_step_targets",
            "play_vs_expert", "play_vs_minimax"]

from recede.algos.planet import PLANET_PRESETS, PlaNet, PlaNetConfig, planet_preset  # noqa: E402

__all__ += ["PlaNet", "PlaNetConfig", "planet_preset", "PLANET_PRESETS"]
