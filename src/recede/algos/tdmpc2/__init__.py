"""TD-MPC2 (Hansen, Su & Wang 2024) as a recipe: settings (``_config``), losses (``_losses``), the agent and its
data loop (``_agent``)."""

from recede.algos.tdmpc2._agent import TDMPC2, TDMPC2Task, summary
from recede.algos.tdmpc2._config import (
    TDMPC2_PRESETS,
    TDMPC2Config,
    heuristic_discount,
    task_names,
    tdmpc2_planner,
    tdmpc2_preset,
)
from recede.algos.tdmpc2._losses import RunningScale, policy_loss, td_targets, tdmpc2_losses

__all__ = ["TDMPC2", "TDMPC2Task", "TDMPC2Config", "tdmpc2_preset", "td_targets", "tdmpc2_losses", "policy_loss",
           "RunningScale", "TDMPC2_PRESETS", "heuristic_discount", "tdmpc2_planner", "task_names", "summary"]
