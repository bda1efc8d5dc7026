"""What the benchmark scripts share to train their seeds as one ``recede sweep`` (``recede.sweep``): each seed is
the ordinary run directory ``recede train RECIPE --env ENV --seed N FLAGS`` writes, under one sweep directory, and
a script then reads each run's result from its directory."""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from recede._io import read_json

__all__ = ["add_sweep_options", "train_sweep", "check_done", "sweep_name", "latest_state"]


def add_sweep_options(parser: argparse.ArgumentParser, *, out: str) -> None:
    """A benchmark's ``--seeds`` (``--seed N`` alike), ``--out`` (``out``: what it defaults to), ``--workers`` and
    ``--executor``: which seeds its sweep trains, where and how."""
    parser.add_argument("--seeds", "--seed", type=int, nargs="+", default=[0], help="seeds, trained as one sweep")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"the sweep directory (default: {out}); an existing sweep there is resumed")
    parser.add_argument("--workers", type=int, default=1,
                        help="seeds trained at once (default 1, as the recorded wall times were: one seed at a time)")
    parser.add_argument("--executor", choices=("local", "ray", "auto"), default="local",
                        help="the sweep's executor: the local process pool, Ray, or Ray where it is installed")


def sweep_name(stem: str, seeds: Sequence[int]) -> str:
    """``STEM_sweep_s0-1-2``: a benchmark's default sweep directory for ``seeds``."""
    return f"{stem}_sweep_s{'-'.join(map(str, seeds))}"


def train_sweep(recipe: str, env: str, seeds: Sequence[int], flags: Sequence[str], where: Path, *,
                settings: Mapping[str, Any] | None = None, threads: int = 1, workers: int = 1,
                executor: str = "local") -> Any:
    """Run ``recede train RECIPE --env ENV --seed N FLAGS`` for every seed as one sweep in ``where`` (resumed when
    it holds one: its finished runs are kept), printing each run as it ends; returns the ``SweepResult``.

    ``settings`` (``{name: value}``, one value each) become the recipe's own option where it has one
    (``horizon`` -> ``--horizon 5``, an on/off one -> the flag) and ``--set name=value`` otherwise, as ``recede
    sweep --set`` passes them; they name the runs' directories (``ENV/NAME=VALUE,.../seed-N``). A sweep that cannot
    start (a bad setting, or ``where`` holding another sweep) ends the script with one message."""
    from recede.sweep import Sweep, SweepSpec, setting_text

    options, switches = {}, set()
    if settings:
        from recede.cli._sweep import recipe_options

        options, switches, _ = recipe_options(recipe)
    shown: set[str] = set()

    def show(statuses: list) -> None:
        for st in statuses:
            if st.state in ("done", "failed", "skipped") and st.name not in shown:
                shown.add(st.name)
                print(f"{st.name}: {st.state}" + (f" ({st.error})" if st.error else
                                                  f", {st.env_steps} env steps, {st.elapsed_s or 0:.0f} s"),
                      flush=True)

    try:
        spec = SweepSpec(recipe, [env], tuple(seeds), {k: setting_text(v) for k, v in (settings or {}).items()},
                         flags=tuple(flags), options=tuple(options.items()), switches=tuple(switches), threads=threads)
        sweep = Sweep(spec, where, workers=workers, executor=executor, retries=0)
        return sweep.run(resume=(where / "sweep.json").is_file(), on_update=show)
    except (ValueError, FileExistsError) as e:
        raise SystemExit(f"sweep {where}: {e} (--out DIR starts a sweep elsewhere)") from None


def check_done(result: Any) -> None:
    """End the script with one message naming every run of ``result`` that did not finish."""
    failed = [r for r in result.runs if r.state != "done"]
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed: " + "; ".join(f"{r.name}: {r.error}" for r in failed))


def latest_state(run_dir: str | Path) -> dict[str, Any]:
    """The JSON state of a run's latest checkpoint (``checkpoints/latest/state.json``): its counters and its metric
    rows as they were logged (``metrics_rows``, numbers as numbers), the final evaluation's included."""
    return read_json(Path(run_dir) / "checkpoints" / "latest" / "state.json")
