"""Planners by name, for the command line and recipes that take a planner as a setting."""

from __future__ import annotations

from typing import Any

from recede.planners._base import ShootingPlanner
from recede.planners._cem import CEM
from recede.planners._gradient import GradientPlanner, GradientRefined
from recede.planners._icem import ICEM
from recede.planners._mppi import MPPI
from recede.planners._random_shooting import RandomShooting

__all__ = ["make_planner", "planner_names"]

_CLASSES: dict[str, type[ShootingPlanner]] = {
    "rs": RandomShooting,
    "cem": CEM,
    "icem": ICEM,
    "mppi": MPPI,
    "gradient": GradientPlanner,
}
_HYBRIDS = {"cem+gradient": "cem", "icem+gradient": "icem", "mppi+gradient": "mppi"}


def planner_names() -> list[str]:
    """The names :func:`make_planner` accepts."""
    return [*_CLASSES, *_HYBRIDS]


def make_planner(name: str, *, refine_steps: int = 10, refine_lr: float | None = None,
                 refine_relative_lr: float | None = None, **settings: Any) -> Any:
    """Build a planner by name with keyword settings (``horizon``, ``samples``, ``action_low``, ...).

    ``"X+gradient"`` wraps planner ``X`` in :class:`GradientRefined` with ``refine_steps`` Adam steps of
    ``refine_lr`` (action units) or ``refine_relative_lr`` (half-ranges of the bounds, the default).
    Settings left as ``None`` take the planner's default.
    """
    settings = {k: v for k, v in settings.items() if v is not None}
    if name in _HYBRIDS:
        return GradientRefined(make_planner(_HYBRIDS[name], **settings), steps=refine_steps, lr=refine_lr,
                               relative_lr=refine_relative_lr)
    if name not in _CLASSES:
        raise ValueError(f"unknown planner {name!r}; valid names: {', '.join(planner_names())}")
    return _CLASSES[name](**settings)
