"""The one objective every planner optimises: discounted predicted return of an action sequence."""

from recede.objectives._rollout import BoundObjective, Objective, Trajectory

__all__ = ["Objective", "BoundObjective", "Trajectory"]
