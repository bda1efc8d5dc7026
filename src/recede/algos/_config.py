"""One typed, validated config base for every recipe, and the one rule for what ``--resume`` may change.

A recipe's config is a frozen dataclass deriving from :class:`RecipeConfig`. Building one checks every
setting against its annotation (``int``, ``float``, ``bool``, ``str``, ``dict``, ``X | None``; an ``int``
given for a ``float`` is stored as a float), then runs the recipe's own range checks (:meth:`validate`),
so a bad value fails at once with its name instead of deep inside an optimiser.

Resuming a run keeps its settings. :func:`resume_config` applies what a user gives on resume when it is a
budget (``RESUMABLE``: episodes, steps, minutes, evaluation size) and refuses any other change with one
error naming the setting, the saved value and the given one. Nothing is dropped silently.

A trained agent may search differently from how it was trained: :meth:`RecipeConfig.with_planning` applies the
settings that decide only how a loaded agent plans (``PLANNING``: the search's horizon, samples, iterations, ...;
``load_agent(run, planning={...})``, ``recede eval RUN --set horizon=6``) and refuses any setting of the model
or of training, which the saved weights were made with.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

__all__ = ["PlanningError", "RecipeConfig", "ResumeError", "resume_config"]

_KINDS: dict[str, type | tuple[type, ...]] = {"int": int, "float": float, "bool": bool, "str": str, "dict": dict,
                                              "list": (list, tuple), "tuple": (list, tuple)}


class ResumeError(ValueError):
    """A setting given on resume differs from the run's saved one and is not a budget."""

    def __init__(self, name: str, saved: Any, given: Any, resumable: tuple[str, ...]) -> None:
        self.name, self.saved, self.given = name, saved, given
        super().__init__(f"--resume: {name}={given!r} differs from the run's saved {name}={saved!r}; a resumed run "
                         f"keeps its settings (only {', '.join(resumable)} can change): drop it, or start a new run")


class PlanningError(ValueError):
    """A planning setting given to a loaded agent is not one (``PLANNING``) or has a bad value."""


@dataclasses.dataclass(frozen=True)
class RecipeConfig:
    """Base of every recipe's settings (kept in the run's ``config.json``).

    Subclasses declare fields with plain annotations and may override :meth:`validate` for ranges;
    ``RESUMABLE`` names the budgets a resumed run may change; ``PLANNING`` the settings a loaded agent may plan
    with instead of its saved ones; ``RECIPE`` names the recipe in errors.
    """

    RECIPE: ClassVar[str] = "recipe"
    RESUMABLE: ClassVar[tuple[str, ...]] = ()
    PLANNING: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        self._check_types()
        self.validate()

    def validate(self) -> None:
        """Range checks of the recipe's settings (raise ``ValueError`` naming the setting)."""

    def _check_types(self) -> None:
        for f in dataclasses.fields(self):
            kinds = [k.strip().split("[", 1)[0] for k in str(f.type).split("|")]
            v = getattr(self, f.name)
            if v is None and "None" in kinds:
                continue
            if "float" in kinds and isinstance(v, int) and not isinstance(v, bool):
                object.__setattr__(self, f.name, float(v))
                continue
            ok = any(k in _KINDS and isinstance(v, _KINDS[k]) and not (k != "bool" and isinstance(v, bool))
                     for k in kinds)
            if not ok:
                real = [k for k in kinds if k != "None"]
                article = "an" if real and real[0][0] in "aeiou" else "a"
                raise ValueError(f"{f.name} must be {'None or ' if 'None' in kinds else ''}{article} "
                                 f"{' or '.join(real)}, got {v!r}")

    @staticmethod
    def check_positive_ints(config: Any, *names: str) -> None:
        """Raise naming the first of ``names`` that is not an int >= 1."""
        for name in names:
            v = getattr(config, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def replace(self, **changes: Any) -> Any:
        """A copy with ``changes`` (an unknown name raises, listing the valid ones)."""
        unknown = sorted(set(changes) - set(self.field_names()))
        if unknown:
            raise ValueError(f"unknown {self.RECIPE} settings {unknown}; valid: {', '.join(self.field_names())}")
        return dataclasses.replace(self, **changes)

    def with_planning(self, changes: Mapping[str, Any] | None) -> Any:
        """A copy that plans with ``changes`` (names of ``PLANNING``, checked like any setting); a setting of the
        model or of training, or a bad value, raises :class:`PlanningError` naming it."""
        if not changes:
            return self
        other = sorted(set(changes) - set(self.PLANNING))
        if other:
            kind = "a setting" if other[0] in self.field_names() else "no setting"
            raise PlanningError(f"{other[0]!r} is {kind} of {self.RECIPE} that a trained agent cannot change; the "
                                f"settings it can plan with instead of its saved ones: {', '.join(self.PLANNING)}")
        try:
            return dataclasses.replace(self, **changes)
        except ValueError as e:
            raise PlanningError(str(e)) from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Any:
        """Rebuild from :meth:`to_dict` output (an unknown key raises: a run of a newer recede)."""
        unknown = sorted(set(d) - set(cls.field_names()))
        if unknown:
            raise ValueError(f"{cls.RECIPE} config has unknown settings {unknown} (made by another recede version?)")
        return cls(**d)


def resume_config(saved: RecipeConfig, given: Mapping[str, Any]) -> Any:
    """The config a resumed run continues with: ``saved`` with the budgets in ``given`` applied.

    ``given`` holds only what the user gave on resume. A setting equal to the saved one passes; a budget
    (``saved.RESUMABLE``) is applied; any other difference raises :class:`ResumeError`.
    """
    changes: dict[str, Any] = {}
    names = saved.field_names()
    for name, value in given.items():
        if name not in names:
            raise ValueError(f"unknown {saved.RECIPE} setting {name!r}; valid: {', '.join(names)}")
        old = getattr(saved, name)
        if _same(old, value):
            continue
        if name not in saved.RESUMABLE:
            raise ResumeError(name, old, value, saved.RESUMABLE)
        changes[name] = value
    return saved.replace(**changes) if changes else saved


def _same(a: Any, b: Any) -> bool:
    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if number(a) and number(b):
        return float(a) == float(b)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return list(a) == list(b)
    return type(a) is type(b) and bool(a == b)
