"""Which oracle model is the exact twin of which ``recede.envs`` environment."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from recede.models.oracles._base import OracleModel
from recede.models.oracles._cartpole import CartPoleModel
from recede.models.oracles._mountain_car import MountainCarContinuousModel
from recede.models.oracles._pendulum import PendulumModel

__all__ = ["oracle_for", "oracle_names"]


def _cartpole(task: str) -> Callable[..., OracleModel]:
    def build(**kwargs: Any) -> OracleModel:
        return CartPoleModel(task=task, **kwargs)

    return build


_ORACLES: dict[str, Callable[..., OracleModel]] = {
    "Pendulum-v1": PendulumModel,
    "MountainCarContinuous-v0": MountainCarContinuousModel,
    "cartpole-balance": _cartpole("balance"),
    "recede/CartPoleBalance-v0": _cartpole("balance"),
    "cartpole-swingup": _cartpole("swingup"),
    "recede/CartPoleSwingUp-v0": _cartpole("swingup"),
}


def oracle_names() -> tuple[str, ...]:
    """The environment names (as ``recede.envs.make`` takes them) that have an oracle, sorted."""
    return tuple(sorted(_ORACLES))


def oracle_for(env_name: str, **kwargs: Any) -> OracleModel:
    """The exact world model of environment ``env_name``.

    ``kwargs`` are the env's own settings that change its dynamics (e.g. ``g`` for ``Pendulum-v1``,
    ``goal_velocity`` for ``MountainCarContinuous-v0``); pass the same to ``recede.envs.make``.

    Raises:
        ValueError: no oracle for ``env_name`` (the message lists the names that have one).
    """
    try:
        build = _ORACLES[env_name]
    except (KeyError, TypeError):
        valid = ", ".join(oracle_names())
        raise ValueError(f"no oracle model for environment {env_name!r}; valid names: {valid}") from None
    return build(**kwargs)
