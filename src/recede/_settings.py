"""``NAME=VALUE`` settings from a command line (``--set lr=1e-3``), shared by the CLI and the benchmarks."""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

__all__ = ["parse_settings"]


def parse_settings(pairs: Iterable[str], *, option: str = "--set") -> dict[str, Any]:
    """``["lr=1e-3", "explore=false", "execute=sample"]`` -> ``{"lr": 0.001, "explore": False, "execute": "sample"}``.

    Each value is read as JSON (numbers, ``true``/``false``, ``null``), else kept as text. A pair without ``=``
    or without a name raises ``ValueError`` naming ``option``; a name given twice keeps the last value.
    """
    out: dict[str, Any] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"{option} expects NAME=VALUE, got {pair!r}")
        try:
            out[name] = json.loads(value)
        except json.JSONDecodeError:
            out[name] = value
    return out
