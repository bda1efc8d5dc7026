"""The report of many runs: per task and setting, the final return over seeds as a mean with its 95 % bootstrap
confidence interval and the interquartile mean (computed by ``rliable``), and learning curves with shaded
intervals beside the published curves.

Works on a sweep directory (the runs its ``sweep.json`` lists, each with its record) and on any directory of run
directories (every ``config.json`` under it), a single run included.
"""

from __future__ import annotations

import csv
import io
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recede._io import read_json
from recede.sweep._run import MANIFEST, read_record
from recede.sweep._spec import _safe
from recede.sweep._sweep import final_return

__all__ = ["RunResult", "GroupSummary", "collect_runs", "unfinished_runs", "summarize", "markdown_table", "plot_curves",
           "reference_curves", "PIXEL_RECIPES"]

#: recipes that learn from pixels: their published curves are dm_control-from-pixels ones
PIXEL_RECIPES = ("planet",)
_DMC_VISION_NAMES = {"cup-catch": "ball_in_cup_catch"}


def _rliable() -> tuple[Any, Any]:
    try:
        from rliable import library, metrics
    except ImportError as e:
        raise ImportError(f'the report\'s statistics are rliable\'s: pip install "recede[report]" ({e})') from None
    return library, metrics


@dataclass(frozen=True)
class RunResult:
    """One finished run, as the report reads it.

    Attributes:
        run_dir: the run directory.
        algo: its recipe (``config.json``'s ``algo``).
        env: its task.
        setting: the group it belongs to beside ``env``: a sweep's settings label (``lr=0.001``, ``default``), else
            the recipe and preset (``pets, preset debug``).
        seed: its seed.
        final_return: the figure it ended with (the closing JSON's evaluation return, else from ``metrics.csv``).
        env_steps: env steps it trained for.
        wall_s: its wall time (``None`` when unknown).
        curve_x, curve_y: its learning curve, return against env steps.
        curve_label: what ``curve_y`` is (``evaluation return`` or ``training episode return``).
    """

    run_dir: str
    algo: str
    env: str
    setting: str
    seed: int | None
    final_return: float | None
    env_steps: int | None
    wall_s: float | None
    curve_x: tuple[float, ...] = field(default=(), repr=False)
    curve_y: tuple[float, ...] = field(default=(), repr=False)
    curve_label: str = "return"


@dataclass(frozen=True)
class GroupSummary:
    """One task x setting over its seeds.

    Attributes:
        task, setting, algo: the group.
        seeds: the seeds with a final return.
        returns: their final returns, in the order of ``seeds``.
        mean, ci_low, ci_high: the mean final return and its 95 % stratified-bootstrap confidence interval.
        iqm, iqm_ci_low, iqm_ci_high: the interquartile mean and its interval.
        env_steps: mean env steps of the runs.
        wall_s: mean wall time per run (``None`` when unknown).
    """

    task: str
    setting: str
    algo: str
    seeds: tuple[int | None, ...]
    returns: tuple[float, ...]
    mean: float
    ci_low: float
    ci_high: float
    iqm: float
    iqm_ci_low: float
    iqm_ci_high: float
    env_steps: float | None
    wall_s: float | None

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


# ------------------------------------------------------------------------------------------------- reading
def _rows(run: Path) -> list[dict[str, str]]:
    try:
        return list(csv.DictReader(io.StringIO((run / "metrics.csv").read_text())))
    except FileNotFoundError:
        return []


def _num(row: dict[str, str], key: str) -> float | None:
    try:
        v = float(row[key]) if row.get(key) not in (None, "") else None
    except ValueError:
        return None
    return v if v is not None and math.isfinite(v) else None


def _score(row: dict[str, str]) -> float | None:
    """A board game's metrics row: mean score per game against the expert (+1 win, 0 draw, -1 loss)."""
    counts = [_num(row, f"{side}_{k}") for side in ("first", "second") for k in ("wins", "draws", "losses")]
    if any(c is None for c in counts) or not sum(counts):
        return None
    return (counts[0] + counts[3] - counts[2] - counts[5]) / sum(counts)


def _curve(rows: list[dict[str, str]]) -> tuple[list[float], list[float], str]:
    if rows and "eval_return" in rows[0]:  # one row per report: its evaluation (MuZero)
        pts = [(_num(r, "env_steps"), _num(r, "eval_return")) for r in rows]
        label = "evaluation return"
    elif rows and "first_wins" in rows[0]:
        pts = [(_num(r, "env_steps"), _score(r)) for r in rows]
        label = "score per game against the expert"
    else:
        evals = [r for r in rows if r.get("kind") == "eval"]
        use, label = ((evals, "evaluation return") if len(evals) >= 2 else
                      ([r for r in rows if r.get("kind") != "eval"], "training episode return"))
        pts = [(_num(r, "env_steps"), _num(r, "ret")) for r in use]
    pts = [(x, y) for x, y in pts if x is not None and y is not None]
    return [p[0] for p in pts], [p[1] for p in pts], label


def _from_metrics(rows: list[dict[str, str]]) -> tuple[float | None, int | None, float | None]:
    """A run without a sweep record: (final return, env steps, wall s) from its ``metrics.csv``, as ``recede
    train``'s closing line has them."""
    if not rows:
        return None, None, None
    last = rows[-1]
    steps = _num(last, "env_steps")
    if "eval_return" in last or "first_wins" in last:
        ret = _num(last, "eval_return") if "eval_return" in last else _score(last)
        return ret, None if steps is None else int(steps), _num(last, "wall_s")
    evals = [r for r in rows if r.get("kind") == "eval"]
    train = [r for r in rows if r.get("kind") != "eval"]
    ret = _num(evals[-1], "ret") if evals else (_num(train[-1], "ret") if train else None)
    walls = [_num(r, "episode_s") for r in train]
    wall = sum(w for w in walls if w is not None) if any(w is not None for w in walls) else None
    return ret, None if steps is None else int(steps), wall


def _read_run(run: Path, setting: str | None, result: dict[str, Any] | None, wall: float | None) -> RunResult:
    config = read_json(run / "config.json")
    algo = str(config.get("algo", "?"))
    inner = config.get("config", config.get(algo, {})) or {}
    env = str(inner.get("env", config.get("env", "?")))
    seed = inner.get("seed")
    rows = _rows(run)
    xs, ys, label = _curve(rows)
    ret, steps, wall_m = _from_metrics(rows)
    if result is not None:
        ret = final_return(result)
        steps = result.get("env_steps", steps)
        wall = result.get("wall_s", wall)
    if setting is None:
        preset = config.get("preset")
        setting = algo + (f", preset {preset}" if preset else "")
    return RunResult(str(run), algo, env, setting, None if seed is None else int(seed), ret,
                     None if steps is None else int(steps), wall if wall is not None else wall_m,
                     tuple(xs), tuple(ys), label)


def collect_runs(path: str | os.PathLike) -> list[RunResult]:
    """The finished runs under ``path``: a sweep directory's runs that are done (their records' results), or
    every run directory (a folder with a ``config.json``) under ``path``, ``path`` itself included."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    out = []
    if (path / MANIFEST).is_file():
        for r in read_json(path / MANIFEST)["runs"]:
            record = read_record(path, r["name"])
            run = path / r["name"]
            if record is None or record.get("state") != "done" or not (run / "config.json").is_file():
                continue
            out.append(_read_run(run, r["name"].split("/")[1], record.get("result"), record.get("wall_s")))
        return out
    runs = sorted({p.parent for p in path.rglob("config.json") if (p.parent / "metrics.csv").is_file()})
    for run in runs:
        record = read_record(run.parent, run.name)
        result = record.get("result") if record is not None and record.get("state") == "done" else None
        out.append(_read_run(run, None, result, None))
    return out


def unfinished_runs(path: str | os.PathLike) -> list[str]:
    """The runs of the sweep in ``path`` without a "done" record (failed, or not run yet); ``[]`` for a directory
    that is not a sweep's."""
    path = Path(path)
    if not (path / MANIFEST).is_file():
        return []
    return [r["name"] for r in read_json(path / MANIFEST)["runs"]
            if (read_record(path, r["name"]) or {}).get("state") != "done"]


# ------------------------------------------------------------------------------------------------- statistics
def summarize(runs: Sequence[RunResult], *, reps: int = 2000, seed: int = 0,
              confidence: float = 0.95) -> list[GroupSummary]:
    """Group ``runs`` by (task, setting) in the order first seen; per group, rliable's mean and IQM of the final
    returns with their stratified-bootstrap intervals (``reps`` resamples from ``seed``: the same runs give the same
    table)."""
    library, metrics = _rliable()
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for r in runs:
        groups.setdefault((r.env, r.setting), []).append(r)
    out = []
    for (task, setting), rs in groups.items():
        rs = sorted((r for r in rs if r.final_return is not None), key=lambda r: (r.seed is None, r.seed or 0))
        if not rs:
            continue
        scores = np.array([[r.final_return] for r in rs], dtype=float)  # [runs, tasks=1]

        def both(s: np.ndarray) -> np.ndarray:
            return np.array([metrics.aggregate_mean(s), metrics.aggregate_iqm(s)])

        # rliable 1.2 under arch 7 draws part of its bootstrap from numpy's global generator whatever random_state
        # says (the same call gave CI lows of 12.5, 14.9 and 15.0): seed that too, and give it back afterwards
        global_state = np.random.get_state()
        np.random.seed(seed)
        try:
            with warnings.catch_warnings():  # arch's notice that RandomState gives way to Generator one day
                warnings.simplefilter("ignore", FutureWarning)
                point, interval = library.get_interval_estimates(
                    {"g": scores}, both, reps=reps, confidence_interval_size=confidence,
                    random_state=np.random.RandomState(seed))
        finally:
            np.random.set_state(global_state)
        (mean, iqm), ci = point["g"], interval["g"]
        steps = [r.env_steps for r in rs if r.env_steps is not None]
        walls = [r.wall_s for r in rs if r.wall_s is not None]
        out.append(GroupSummary(task, setting, rs[0].algo, tuple(r.seed for r in rs),
                                tuple(float(r.final_return) for r in rs), float(mean), float(ci[0, 0]),
                                float(ci[1, 0]), float(iqm), float(ci[0, 1]), float(ci[1, 1]),
                                float(np.mean(steps)) if steps else None, float(np.mean(walls)) if walls else None))
    return out


def markdown_table(summaries: Sequence[GroupSummary], *, reps: int = 2000, seed: int = 0) -> str:
    """The table of :func:`summarize`, in Markdown a README can include as it is."""

    def f(x: float | None, nd: int = 1) -> str:
        return "–" if x is None or not math.isfinite(x) else f"{x:,.{nd}f}".replace(",", " ")

    lines = ["| task | setting | seeds | final return (mean) | 95 % CI | IQM | env steps | wall per run (s) |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for g in summaries:
        seeds = ", ".join("?" if s is None else str(s) for s in g.seeds)
        lines.append(f"| {g.task} | {g.setting} | {seeds} | **{f(g.mean)}** | {f(g.ci_low)} – {f(g.ci_high)} | "
                     f"{f(g.iqm)} | {f(g.env_steps, 0)} | {f(g.wall_s)} |")
    lines += ["", f"Final return: each run's closing evaluation as `recede train` reports it; mean and interquartile "
                  f"mean over seeds, 95 % stratified-bootstrap confidence interval of the mean ({reps} resamples, "
                  f"seed {seed}; rliable)."]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------- curves
def _read_reference(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A published ``step,reward,seed`` (or ``seed,step,return``) file: env steps, mean and spread over seeds."""
    by_step: dict[float, list[float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            y = row.get("reward", row.get("return"))
            try:
                by_step.setdefault(float(row["step"]), []).append(float(y))
            except (KeyError, TypeError, ValueError):
                continue
    if not by_step:
        return None
    xs = np.array(sorted(by_step))
    return xs, np.array([np.mean(by_step[x]) for x in xs]), np.array([np.std(by_step[x]) for x in xs])


def reference_curves(reference: str | os.PathLike | None, env: str, algo: str
                     ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Published curves of ``env`` under folder ``reference``: ``{method: (env steps, mean, std over seeds)}``.

    Only dm_control tasks (``dmc:DOMAIN-TASK``) have them: ``dmc_vision/METHOD_DOMAIN_TASK.csv`` (from pixels) for a
    pixel recipe (PlaNet), ``tdmpc2/METHOD__DOMAIN-TASK.csv`` and ``tdmpc2/tdmpc1_DOMAIN-TASK.csv`` (from states)
    for the others. A missing folder or file gives none.
    """
    if reference is None or not env.startswith("dmc:"):
        return {}
    root, task = Path(reference), env.split(":", 1)[1]
    if algo in PIXEL_RECIPES:
        name = _DMC_VISION_NAMES.get(task, task.replace("-", "_"))
        files = {p.name[: -len(f"_{name}.csv")]: p for p in sorted((root / "dmc_vision").glob(f"*_{name}.csv"))}
        suffix = " (pixels)"
    else:
        files = {p.name.split("__")[0]: p for p in sorted((root / "tdmpc2").glob(f"*__{task}.csv"))}
        if (root / "tdmpc2" / f"tdmpc1_{task}.csv").is_file():
            files["tdmpc1"] = root / "tdmpc2" / f"tdmpc1_{task}.csv"
        suffix = ""
    out = {}
    for method, p in files.items():
        curve = _read_reference(p)
        if curve is not None:
            out[method + suffix] = curve
    return out


def _band(ys: np.ndarray, reps: int, seed: int, confidence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs of ``ys [runs, points]`` and its pointwise stratified-bootstrap interval (rliable)."""
    library, metrics = _rliable()
    scores = ys[:, None, :]  # [runs, tasks=1, points]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        point, interval = library.get_interval_estimates(
            {"g": scores}, lambda s: s[:, 0, :].mean(axis=0), reps=reps, confidence_interval_size=confidence,
            random_state=np.random.RandomState(seed))
    return point["g"], interval["g"][0], interval["g"][1]


def plot_curves(runs: Sequence[RunResult], out_dir: str | os.PathLike, *, reference: str | os.PathLike | None = None,
                points: int = 100, reps: int = 2000, seed: int = 0, confidence: float = 0.95) -> list[Path]:
    """One PNG per task in ``out_dir`` (``curves_TASK.png``): per setting, the mean return over seeds on a common
    env-step grid (each run interpolated onto it, over the steps every seed reached) with its shaded 95 % interval,
    and the published curves of :func:`reference_curves` up to 1.5x the steps shown. Returns the files written."""
    from matplotlib.figure import Figure

    from recede._plots import save_figure

    by_task: dict[str, list[RunResult]] = {}
    for r in runs:
        if len(r.curve_x) >= 1:
            by_task.setdefault(r.env, []).append(r)
    out_dir = Path(out_dir)
    written = []
    for task, rs in by_task.items():
        fig = Figure(figsize=(7, 4.2))
        ax = fig.subplots()
        groups: dict[str, list[RunResult]] = {}
        for r in rs:
            groups.setdefault(r.setting, []).append(r)
        xmax = 0.0
        for setting, g in groups.items():
            lo = max(r.curve_x[0] for r in g)
            hi = min(r.curve_x[-1] for r in g)
            n = len(g)
            if hi > lo:
                grid = np.linspace(lo, hi, points)
                ys = np.stack([np.interp(grid, r.curve_x, r.curve_y) for r in g])
                mean, low, high = _band(ys, reps, seed, confidence) if n > 1 else (ys[0], ys[0], ys[0])
                (line,) = ax.plot(grid, mean, lw=1.8, label=f"{setting} (mean of {n} seed{'s' * (n > 1)})")
                if n > 1:
                    ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.25, lw=0)
                xmax = max(xmax, hi)
            else:  # the seeds share no stretch of env steps: each as it is
                for r in g:
                    ax.plot(r.curve_x, r.curve_y, "o-", ms=3, lw=1, label=f"{setting}, seed {r.seed}")
                    xmax = max(xmax, r.curve_x[-1])
        for method, (x, y, _) in reference_curves(reference, task, rs[0].algo).items():
            keep = x <= 1.5 * xmax
            if keep.sum() >= 2:
                ax.plot(x[keep], y[keep], "--", lw=1.1, label=f"{method} (published, mean of seeds)")
        ax.set_title(f"{task}: {rs[0].algo}")
        ax.set_xlabel("environment steps")
        ax.set_ylabel(rs[0].curve_label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        path = out_dir / f"curves_{_safe(task)}.png"
        save_figure(fig, path)
        written.append(path)
    return written
