"""Settings that follow the problem's scale: one given in the problem's units or relative to a scale, and the
per-candidate std factors of a search at several scales at once (issue 14 §5)."""

from __future__ import annotations

import math

import torch

from recede._shapes import check_positive, check_range

__all__ = ["absolute_or_relative", "mixture_scales"]


def mixture_scales(n: int, fraction: float, scale_range: float) -> torch.Tensor | None:
    """Per-candidate std factors ``[n]`` for a first iteration that searches at several scales at once.

    The first ``n − k`` candidates keep factor 1; the last ``k = round(fraction · n)`` get factors spaced
    evenly in log from 1 down to ``1 / scale_range``. Selection then picks the scale that pays, as
    step-size self-adaptation does in evolution strategies (Beyer & Schwefel 2002), so a warm-started plan
    can be refined far below the bounds' range in one step. ``None`` when ``k = 0`` (no mixture).
    """
    check_range("scale_mixture", fraction, 0.0, 1.0)
    if not scale_range >= 1.0:
        raise ValueError(f"scale_range must be >= 1, got {scale_range!r}")
    k = int(round(fraction * n))
    if k == 0:
        return None
    factors = torch.ones(n)
    factors[n - k:] = torch.logspace(0.0, -math.log10(scale_range), k)
    return factors


def absolute_or_relative(absolute: tuple[str, float | None], relative: tuple[str, float | None], *,
                         default_absolute: float | None = None,
                         default_relative: float | None = None) -> tuple[float | None, float | None]:
    """Resolve a setting that is given either in the problem's own units or relative to a scale.

    ``absolute`` and ``relative`` are ``(name, value)`` pairs; at most one value may be given. Returns
    ``(absolute value, None)`` or ``(None, relative value)``: the one given, else the form that has a default
    (exactly one of ``default_absolute`` / ``default_relative``).
    """
    (abs_name, abs_value), (rel_name, rel_value) = absolute, relative
    if abs_value is not None and rel_value is not None:
        raise ValueError(f"give {abs_name} or {rel_name}, not both (got {abs_name}={abs_value!r}, "
                         f"{rel_name}={rel_value!r})")
    if abs_value is None and rel_value is None:
        abs_value, rel_value = default_absolute, default_relative
    if abs_value is not None:
        check_positive(abs_name, abs_value)
        return float(abs_value), None
    check_positive(rel_name, rel_value)
    return None, float(rel_value)
