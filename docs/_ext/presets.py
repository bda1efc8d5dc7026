"""An MkDocs hook for the docs build: the recipe pages' preset tables, read from the code when the site is built.

A page writes ``<!-- presets: pets -->`` (or ``tdmpc2``, ``muzero``, ``planet``) on a line of its own; the hook
replaces it with a Markdown table of the main settings of every preset, resolved through the recipe's own preset
function (``pets_preset``, ``tdmpc2_preset``, ``muzero_preset``), so the tables cannot drift from the code.
"""

from __future__ import annotations

import re
from typing import Any

_MARKER = re.compile(r"^<!-- presets: (\w+) -->$", re.MULTILINE)


def _fmt(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, int):
        return f"{value:,}".replace(",", " ") if value >= 10_000 else str(value)
    if isinstance(value, dict):
        return ", ".join(f"{k} {_fmt(v)}" for k, v in value.items())
    return f"`{value}`"


def _table(columns: list[tuple[str, Any]], fields: list[str]) -> str:
    head = "| setting | " + " | ".join(name for name, _ in columns) + " |"
    rule = "|---|" + "---:|" * len(columns)
    rows = [f"| `{f}` | " + " | ".join(_fmt(getattr(cfg, f)) for _, cfg in columns) + " |" for f in fields]
    return "\n".join([head, rule, *rows])


def _pets() -> str:
    from recede.algos import PRESETS, pets_preset

    envs = list(PRESETS["default"])
    columns = [(f"`default`, {env}", pets_preset(env)) for env in envs]
    columns.append(("`debug` (any env)", pets_preset(envs[0], "debug")))
    fields = ["episodes", "seed_episodes", "members", "elites", "hidden", "layers", "propagation", "learned_reward",
              "planner", "horizon", "samples", "iterations", "planner_elites", "particles", "discount",
              "uncertainty_penalty", "max_steps", "max_episode_steps", "precision"]
    return _table(columns, fields)


def _tdmpc2() -> str:
    from recede.algos import TDMPC2_PRESETS, tdmpc2_preset

    columns = [(f"`{name}`", tdmpc2_preset("dmc:cartpole-balance", name)) for name in TDMPC2_PRESETS]
    fields = ["size", "steps", "seed_steps", "batch_size", "horizon", "lr", "tau", "samples", "policy_samples",
              "elites", "iterations", "temperature", "std_min", "std_max", "execute", "final_eval_episodes",
              "max_episode_steps"]
    return _table(columns, fields)


def _muzero() -> str:
    from recede.algos import MUZERO_PRESETS, muzero_preset

    columns = [(f"{env}, `{name}`", muzero_preset(env, name)) for env, presets in MUZERO_PRESETS.items()
               for name in presets if name == "default"]
    fields = ["search", "num_simulations", "eval_simulations", "num_envs", "env_steps", "discount", "unroll_steps",
              "td_steps", "batch_size", "lr", "lr_schedule", "updates_per_step", "warmup_steps", "replay_capacity",
              "value_loss_weight", "reanalyse_value", "explore_moves", "augment", "net"]
    return _table(columns, fields)


def _planet() -> str:
    from recede.algos import PLANET_PRESETS, planet_preset

    columns = [(f"`{name}`", planet_preset("dmc:cartpole-swingup", name)) for name in PLANET_PRESETS]
    fields = ["size", "steps", "seed_episodes", "updates_per_episode", "batch_size", "chunk_length", "lr",
              "free_nats", "horizon", "samples", "iterations", "elites", "warm_start", "sample_prior",
              "explore_std", "precision", "final_eval_episodes"]
    return _table(columns, fields)


_TABLES = {"pets": _pets, "tdmpc2": _tdmpc2, "muzero": _muzero, "planet": _planet}


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    def replace(match: re.Match[str]) -> str:
        name = match.group(1)
        if name not in _TABLES:
            raise ValueError(f"presets marker names {name!r}; known: {', '.join(_TABLES)}")
        return _TABLES[name]()

    return _MARKER.sub(replace, markdown)
