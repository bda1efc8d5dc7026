"""A lazy registry of environments by name.

An entry names what to build (a Gymnasium id, or ``"module:attr"`` for a factory) and the optional
modules it needs; nothing is imported until :func:`make` is called, so a missing optional dependency
(dm_control, mujoco, ...) raises its real ImportError, with an install hint, only when it is used.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

__all__ = ["make", "names", "register", "EnvEntry"]


@dataclass(frozen=True)
class EnvEntry:
    """One registered environment.

    Attributes:
        name: the name :func:`make` accepts.
        entry_point: a Gymnasium id (passed to ``gymnasium.make``) or ``"package.module:factory"``
            (imported and called with the keyword arguments of :func:`make`).
        requires: modules imported first; a missing one raises ImportError naming ``install``.
        install: the install hint shown when a module of ``requires`` is missing.
        description: one line for listings.
    """

    name: str
    entry_point: str
    requires: tuple[str, ...] = ()
    install: str | None = None
    description: str = ""


_REGISTRY: dict[str, EnvEntry] = {}


def register(
    name: str,
    entry_point: str,
    *,
    requires: tuple[str, ...] | list[str] = (),
    install: str | None = None,
    description: str = "",
    overwrite: bool = False,
) -> EnvEntry:
    """Register ``name`` for :func:`make`. Re-registering a name raises unless ``overwrite``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"environment {name!r} is already registered")
    entry = EnvEntry(name, entry_point, tuple(requires), install, description)
    _REGISTRY[name] = entry
    return entry


def names() -> tuple[str, ...]:
    """Every name :func:`make` accepts, sorted."""
    return tuple(sorted(_REGISTRY))


def _entry(name: str) -> EnvEntry:
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown environment {name!r}; valid names: {', '.join(names())}") from None


def _require(entry: EnvEntry) -> None:
    for module in entry.requires:
        try:
            importlib.import_module(module)
        except ImportError as e:
            hint = f" Install it with: {entry.install}" if entry.install else ""
            msg = f"environment {entry.name!r} needs the optional dependency {module!r} ({e}).{hint}"
            raise type(e)(msg) from e


def _factory(entry_point: str) -> Callable[..., gym.Env]:
    module, _, attr = entry_point.partition(":")
    return getattr(importlib.import_module(module), attr)


def make(name: str, **kwargs: Any) -> gym.Env:
    """Build the environment registered as ``name`` (see :func:`names`), passing ``kwargs`` on.

    Raises:
        ValueError: ``name`` is not registered (the message lists the valid names).
        ImportError: an optional dependency of the environment is missing (with an install hint).
    """
    entry = _entry(name)
    _require(entry)
    if ":" in entry.entry_point:
        return _factory(entry.entry_point)(**kwargs)
    return gym.make(entry.entry_point, **kwargs)
