"""Published systems as recipes that compose models, objectives, planners and control (PETS, ...)."""

from recede.algos._pets import PETS, PRESETS, PETSConfig, pets_preset
from recede.algos._run import RunDir, load_agent, recipe_names, register_recipe

__all__ = ["PETS", "PETSConfig", "pets_preset", "PRESETS", "RunDir", "load_agent", "register_recipe", "recipe_names"]
