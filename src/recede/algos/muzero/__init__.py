"""MuZero (Schrittwieser et al. 2020) as a recipe: settings and presets (``_config``), value targets (``_targets``),
the replay of searched games (``_replay``), the unrolled loss (``_loss``), the agent and its self-play loop
(``_agent``), and evaluation against experts (``_evaluation``)."""

from recede.algos.muzero._agent import MuZero
from recede.algos.muzero._config import MUZERO_PRESETS, MuZeroConfig, muzero_preset
from recede.algos.muzero._evaluation import evaluate_returns, play_vs_expert, play_vs_minimax
from recede.algos.muzero._loss import muzero_loss
from recede.algos.muzero._replay import MuZeroBatch, MuZeroReplay
from recede.algos.muzero._targets import n_step_parts, n_step_targets

__all__ = ["MuZero", "MuZeroConfig", "muzero_preset", "MUZERO_PRESETS", "n_step_targets", "n_step_parts",
           "muzero_loss", "MuZeroReplay", "MuZeroBatch", "play_vs_expert", "play_vs_minimax", "evaluate_returns"]
