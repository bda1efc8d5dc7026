"""What a sweep is: one recipe, a grid of envs x settings x seeds, and each point of it an ordinary
``recede train RECIPE ...`` command. Everything here is plain data, checked when it is built, so a bad sweep
fails with one error naming the key before any run starts."""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["RunSpec", "SweepSpec", "spec_from_mapping", "setting_text", "split_values", "SPEC_KEYS", "RUN_KEYS"]

#: keys of a sweep file that say *what* runs (they must match on ``--resume``)
SPEC_KEYS = ("recipe", "env", "seeds", "settings", "flags")
#: keys of a sweep file that say *how* it runs (they may change between a sweep and its resumption)
RUN_KEYS = ("out", "workers", "retries", "executor", "address", "cpus_per_run", "gpus_per_run")
EXECUTORS = ("auto", "ray", "local")

# the sweep sets these itself, for every run
_RESERVED = {"env": "the sweep's env list", "seed": "the sweep's seeds", "out": "the sweep's run directories",
             "resume": "recede sweep --resume"}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_UNSAFE = re.compile(r"[^A-Za-z0-9._=+,\[\]-]")


def setting_text(value: Any) -> str:
    """The command-line text of a setting's value, as ``--set NAME=VALUE`` reads it back (JSON, else text):
    ``1e-3 -> "0.001"``, ``True -> "true"``, ``[64, 64] -> "[64,64]"``; a string stays as it is."""
    if isinstance(value, str):
        return value
    if value is None or isinstance(value, (bool, int, float, list, tuple, dict)):
        return json.dumps(value, separators=(",", ":"))
    raise ValueError(f"a setting's value must be a string, number, bool, list or table, got {value!r}")


def split_values(text: str) -> list[str]:
    """``"1e-3,3e-4" -> ["1e-3", "3e-4"]``: the values of one ``--set NAME=V1,V2`` axis, split at the commas that
    are not inside brackets or quotes (``"[64,64],[128,128]"`` is two values)."""
    out, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur))
    return out


def _safe(text: str) -> str:
    """A path component from ``text``: characters other than letters, digits and ``._=+,[]-`` become ``_``."""
    safe = _UNSAFE.sub("_", text) or "_"
    if safe in (".", ".."):
        safe = safe.replace(".", "_")
    if len(safe) > 120:  # keep paths usable; the digest keeps distinct long names distinct
        safe = safe[:100] + "-" + hashlib.sha1(text.encode()).hexdigest()[:10]
    return safe


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: the ``recede train`` command it is, and where its run directory goes.

    Attributes:
        name: the run directory relative to the sweep directory, ``ENV/SETTINGS/seed-N``.
        recipe: ``pets``, ``tdmpc2``, ``planet``, ``muzero``.
        env: the ``--env`` of the run.
        seed: the ``--seed`` of the run.
        settings: the sweep's settings of this run, ``((name, text), ...)`` in the sweep's order.
        args: the arguments after ``recede`` (``train RECIPE --env ENV --seed N ... ``), without ``--out``.
    """

    name: str
    recipe: str
    env: str
    seed: int
    settings: tuple[tuple[str, str], ...]
    args: tuple[str, ...]

    @property
    def label(self) -> str:
        """The settings part of :attr:`name` (``default`` when the sweep sets none)."""
        return self.name.split("/")[1]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "recipe": self.recipe, "env": self.env, "seed": self.seed,
                "settings": dict(self.settings), "args": list(self.args)}


@dataclass(frozen=True)
class SweepSpec:
    """The runs of a sweep: ``recipe`` on every env of ``envs`` x every combination of ``settings`` x ``seeds``.

    Args:
        recipe: the ``recede train`` subcommand (``pets``, ``tdmpc2``, ``planet``, ``muzero``).
        envs: ``--env`` of the runs, one or more; ``"A+B"`` is one multi-task run (TD-MPC2's ``--env A,B``), since
            the comma separates the sweep's envs.
        seeds: ``--seed`` of the runs, one or more ints.
        settings: ``{name: values}``; a list of values is a grid axis, a single value is the same for every run.
            A name that is one of ``options`` becomes that option of the recipe (``horizon`` -> ``--horizon 10``),
            any other ``--set name=value``. Values are text as on the command line, or numbers, bools, lists
            (:func:`setting_text`).
        flags: more arguments of ``recede train RECIPE`` for every run (``["--preset", "debug"]``); they mean
            exactly what they mean there.
        options: ``{setting name: option}`` of the recipe (``{"horizon": "--horizon"}``; the CLI fills it in).
        switches: the names among ``options`` that are on/off flags (their values must be ``true``/``false``).
        threads: torch threads of each run (``--threads``; a ``--threads`` in ``flags`` wins).
    """

    recipe: str
    envs: tuple[str, ...]
    seeds: tuple[int, ...]
    settings: tuple[tuple[str, tuple[str, ...]], ...] = ()
    flags: tuple[str, ...] = ()
    options: tuple[tuple[str, str], ...] = field(default=(), compare=False)
    switches: tuple[str, ...] = field(default=(), compare=False)
    threads: int = 1

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.recipe, str) or not _NAME.match(self.recipe):
            raise ValueError(f"recipe must be a recipe's name (pets, tdmpc2, planet, muzero), got {self.recipe!r}")
        envs = (self.envs,) if isinstance(self.envs, str) else tuple(self.envs)
        if not envs or not all(isinstance(e, str) and e for e in envs):
            raise ValueError(f"env must be one env name or a list of them, got {self.envs!r}")
        if len(set(envs)) != len(envs):
            raise ValueError(f"env lists an env twice: {list(envs)}")
        set_(self, "envs", envs)
        seeds = (self.seeds,) if isinstance(self.seeds, int) and not isinstance(self.seeds, bool) else self.seeds
        if isinstance(seeds, str) or not isinstance(seeds, Iterable):
            raise ValueError(f"seeds must be a list of ints, got {self.seeds!r}")
        seeds = tuple(seeds)
        if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
            raise ValueError(f"seeds must be a non-empty list of ints, got {self.seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds lists a seed twice: {list(seeds)}")
        set_(self, "seeds", seeds)
        set_(self, "settings", _settings(self.settings))
        if isinstance(self.flags, str) or not all(isinstance(f, str) for f in self.flags):
            raise ValueError(f"flags must be a list of strings (command-line arguments), got {self.flags!r}")
        set_(self, "flags", tuple(self.flags))
        for f in self.flags:
            opt = f.split("=", 1)[0]
            if opt.startswith("--") and opt[2:] in _RESERVED:
                raise ValueError(f"flags: {opt} is set by the sweep for every run ({_RESERVED[opt[2:]]}); drop it")
        set_(self, "options", tuple(sorted(dict(self.options).items())))
        set_(self, "switches", tuple(sorted(self.switches)))
        if not isinstance(self.threads, int) or isinstance(self.threads, bool) or self.threads < 1:
            raise ValueError(f"threads must be an int >= 1, got {self.threads!r}")
        self.runs()  # names must be distinct, switches true/false

    # ---------------------------------------------------------------------------------------------- the grid
    def runs(self) -> list[RunSpec]:
        """Every run, env by env, then settings (the product of the axes, in the order given), then seed."""
        options, switches = dict(self.options), set(self.switches)
        names = [n for n, _ in self.settings]
        out, seen = [], {}
        for env in self.envs:
            for values in itertools.product(*(v for _, v in self.settings)):
                pairs = tuple(zip(names, values, strict=True))
                label = ",".join(f"{n}={v}" for n, v in pairs) or "default"
                args = ["train", self.recipe, "--env", env.replace("+", ",")]  # A+B: one multi-task run
                for n, v in pairs:
                    if n in switches:
                        if v.lower() not in ("true", "false"):
                            raise ValueError(f"settings.{n}: {options[n]} is an on/off flag; its values must be "
                                             f"true or false, got {v!r}")
                        args += [options[n]] if v.lower() == "true" else []
                    elif n in options:
                        args += [options[n], v]
                    else:
                        args += ["--set", f"{n}={v}"]
                args += ["--threads", str(self.threads), *self.flags]
                for seed in self.seeds:
                    name = f"{_safe(env)}/{_safe(label)}/seed-{seed}"
                    if name in seen:
                        raise ValueError(f"settings {seen[name]!r} and {label!r} of env {env} give the same run "
                                         f"directory {name}; make the values differ in letters or digits")
                    seen[name] = label
                    out.append(RunSpec(name, self.recipe, env, seed, pairs,
                                       (*args[:4], "--seed", str(seed), *args[4:])))
        return out

    def to_dict(self) -> dict[str, Any]:
        """The sweep's spec as a sweep file's keys (``settings`` values as text)."""
        return {"recipe": self.recipe, "env": list(self.envs), "seeds": list(self.seeds),
                "settings": {n: list(v) for n, v in self.settings}, "flags": list(self.flags),
                "threads": self.threads, "options": dict(self.options), "switches": list(self.switches)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SweepSpec:
        """Rebuild from :meth:`to_dict` (a sweep's ``sweep.json``)."""
        return cls(d["recipe"], tuple(d["env"]), tuple(d["seeds"]), d.get("settings", {}), tuple(d.get("flags", ())),
                   tuple(d.get("options", {}).items()), tuple(d.get("switches", ())), d.get("threads", 1))


def _settings(settings: Any) -> tuple[tuple[str, tuple[str, ...]], ...]:
    items = settings.items() if isinstance(settings, Mapping) else settings
    out: list[tuple[str, tuple[str, ...]]] = []
    for item in items:
        name, values = item
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(f"settings: {name!r} is not a setting name (letters, digits and _)")
        if name in _RESERVED:
            raise ValueError(f"settings.{name}: {name} is set by the sweep itself ({_RESERVED[name]})")
        if isinstance(values, Mapping):
            raise ValueError(f"settings.{name}: a value or a list of values, not a table")
        seq = tuple(values) if isinstance(values, (list, tuple)) else (values,)
        if not seq:
            raise ValueError(f"settings.{name}: an empty list of values")
        texts = tuple(setting_text(v) for v in seq)
        if len(set(texts)) != len(texts):
            raise ValueError(f"settings.{name}: a value is listed twice: {list(texts)}")
        if name in {n for n, _ in out}:
            raise ValueError(f"settings.{name} is given twice")
        out.append((name, texts))
    return tuple(out)


def _check(key: str, value: Any, ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(f"{key} must be {what}, got {value!r}")


def spec_from_mapping(d: Mapping[str, Any], *, options: Mapping[str, str] | None = None,
                      switches: Sequence[str] = ()) -> tuple[SweepSpec, dict[str, Any]]:
    """A sweep file's table (parsed TOML) -> ``(spec, how)``: the :class:`SweepSpec` and the keys that say how it
    runs (``out``, ``workers``, ``retries``, ``executor``, ``address``, ``cpus_per_run``, ``gpus_per_run``).

    Keys: ``recipe`` (str), ``env`` (str or list), ``seeds`` (list of ints), ``[settings]`` (name -> a list of
    values, a grid axis, or one value for every run), ``flags`` (list of ``recede train`` arguments), ``threads``,
    and the keys above. An unknown key, or a value of the wrong kind, raises one ``ValueError`` naming the key.
    """
    valid = (*SPEC_KEYS, "threads", *RUN_KEYS)
    for key in d:
        if key not in valid:
            raise ValueError(f"unknown key {key!r}; valid keys: {', '.join(valid)}")
    for key in ("recipe", "env", "seeds"):
        if key not in d:
            raise ValueError(f"missing key {key!r} (a sweep needs recipe, env and seeds)")
    how: dict[str, Any] = {}
    for key in RUN_KEYS:
        if key not in d:
            continue
        v = d[key]
        if key in ("out", "address"):
            _check(key, v, isinstance(v, str) and bool(v), "a non-empty string")
        elif key == "executor":
            _check(key, v, v in EXECUTORS, f"one of {', '.join(EXECUTORS)}")
        elif key in ("workers", "retries"):
            low = 1 if key == "workers" else 0
            _check(key, v, isinstance(v, int) and not isinstance(v, bool) and v >= low, f"an int >= {low}")
        else:
            _check(key, v, isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0, "a number >= 0")
        how[key] = v
    settings = d.get("settings", {})
    _check("settings", settings, isinstance(settings, Mapping), "a table (name = value or [values])")
    flags = d.get("flags", [])
    _check("flags", flags, isinstance(flags, list) and all(isinstance(f, str) for f in flags),
           'a list of strings (e.g. ["--preset", "debug"])')
    env = d["env"]
    _check("env", env, isinstance(env, str) or (isinstance(env, list) and all(isinstance(e, str) for e in env)),
           "an env name or a list of them")
    seeds = d["seeds"]
    _check("seeds", seeds, isinstance(seeds, list) and all(isinstance(s, int) and not isinstance(s, bool)
                                                           for s in seeds), "a list of ints")
    _check("recipe", d["recipe"], isinstance(d["recipe"], str), "a recipe's name")
    for name, values in settings.items():
        vals = values if isinstance(values, list) else [values]
        for v in vals:
            if isinstance(v, Mapping) or not isinstance(v, (str, int, float, bool, list)):
                raise ValueError(f"settings.{name} must be a value or a list of values, got {values!r}")
    spec = SweepSpec(d["recipe"], (env,) if isinstance(env, str) else tuple(env), tuple(seeds), settings,
                     tuple(flags), tuple((options or {}).items()), tuple(switches), d.get("threads", 1))
    return spec, how
