"""``recede report PATH``: a sweep's (or any runs') final returns per task and setting with 95 % bootstrap
intervals and the IQM over seeds (rliable), and learning curves beside the published ones."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import click

from recede.cli._common import emit_json

__all__ = ["report"]

_REFERENCE_ENV = "RECEDE_REFERENCE_RESULTS"


def _default_reference() -> str | None:
    """``$RECEDE_REFERENCE_RESULTS``, else ``../shared/reference-results`` from here when it exists."""
    env = os.environ.get(_REFERENCE_ENV)
    if env:
        return env
    here = Path("..") / "shared" / "reference-results"
    return str(here) if here.is_dir() else None


@click.command("report")
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--md", is_flag=True,
              help="Print the table as Markdown on stdout (to include in a README as it is) instead of the JSON line.")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Where report.md, report.json and curves_TASK.png go (default PATH/report).")
@click.option("--reference", type=click.Path(file_okay=False), default=None,
              help=f"Folder of published curves (tdmpc2/, dmc_vision/); default ${_REFERENCE_ENV}, else "
                   "../shared/reference-results if it exists. Missing: curves without references.")
@click.option("--reps", type=click.IntRange(min=100), default=2000, show_default=True,
              help="Bootstrap resamples of the intervals.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the bootstrap (same runs, same table).")
@click.option("--no-plots", is_flag=True, help="Only the table.")
def report(path: str, md: bool, out: str | None, reference: str | None, reps: int, seed: int,
           no_plots: bool) -> None:
    """Report the runs under PATH: a sweep directory, a directory of run directories, or one run directory.

    Per task and setting: seeds, the final return's mean with its 95 % stratified-bootstrap confidence interval
    and its interquartile mean over seeds (rliable), env steps and wall time per run; one PNG of learning curves
    per task (mean over seeds with a shaded 95 % interval) beside the published curves of dm_control tasks.
    """
    from recede._io import atomic_write_json, atomic_write_text
    from recede.sweep import collect_runs, markdown_table, plot_curves, summarize, unfinished_runs

    try:
        runs = collect_runs(path)
    except (FileNotFoundError, ValueError) as e:
        raise click.UsageError(f"PATH {path}: {e}") from None
    if not runs:
        raise click.UsageError(f"PATH {path}: no finished runs (a run directory has config.json and metrics.csv; a "
                               f"sweep's runs need their done record)")
    missing = unfinished_runs(path)
    if missing:
        click.echo(f"{len(missing)} run(s) of the sweep not finished (failed or not run), left out: "
                   f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}", err=True)
    out_dir = Path(out) if out is not None else Path(path) / "report"
    reference = reference if reference is not None else _default_reference()
    if reference is not None and not Path(reference).is_dir():
        click.echo(f"--reference {reference}: no such folder; curves without the published ones", err=True)
        reference = None
    try:
        summaries = summarize(runs, reps=reps, seed=seed)
        pictures = [] if no_plots else plot_curves(runs, out_dir, reference=reference, reps=reps, seed=seed)
    except ImportError as e:
        raise click.ClickException(str(e)) from None
    table = markdown_table(summaries, reps=reps, seed=seed)
    atomic_write_text(out_dir / "report.md", table + "".join(f"\n![{p.stem}]({p.name})\n" for p in pictures))
    record: dict[str, Any] = {"command": "report", "path": path, "out": str(out_dir), "runs": len(runs),
                              "groups": [g.to_dict() for g in summaries], "unfinished": missing,
                              "plots": [str(p) for p in pictures], "reference": reference}
    atomic_write_json(out_dir / "report.json", record)
    if md:
        click.echo(table, nl=False)
        return
    _show(summaries)
    click.echo(f"report in {out_dir}: report.md, report.json" + "".join(f", {p.name}" for p in pictures), err=True)
    emit_json(record)


def _show(summaries: list[Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="final return over seeds (95 % bootstrap CI of the mean; IQM)", title_justify="left")
    for col in ("task", "setting", "seeds", "mean", "95 % CI", "IQM", "env steps", "wall s/run"):
        table.add_column(col, justify="left" if col in ("task", "setting", "seeds") else "right")
    for g in summaries:
        table.add_row(g.task, g.setting, ", ".join(map(str, g.seeds)), f"{g.mean:.1f}",
                      f"{g.ci_low:.1f} – {g.ci_high:.1f}", f"{g.iqm:.1f}",
                      "–" if g.env_steps is None else f"{g.env_steps:.0f}",
                      "–" if g.wall_s is None else f"{g.wall_s:.1f}")
    Console(stderr=True).print(table)
