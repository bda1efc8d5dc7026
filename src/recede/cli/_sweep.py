"""``recede sweep``: many ``recede train`` runs at once (envs x settings x seeds) on Ray or a local pool, with a live
view of every run, retries, and ``--resume`` after a kill."""

from __future__ import annotations

import re
import signal
import threading
import time
from pathlib import Path
from typing import Any

import click

from recede.cli._common import emit_json

__all__ = ["sweep", "recipe_options", "RECIPES"]

RECIPES = ("pets", "tdmpc2", "planet", "muzero")
_NOT_SETTINGS = {"env", "out", "resume", "seed", "set", "help"}


def _recipe_command(recipe: str) -> click.Command:
    from recede.cli._train import train

    return train.commands[recipe]


def _config_class(recipe: str) -> Any:
    from recede.algos import MuZeroConfig, PETSConfig, PlaNetConfig, TDMPC2Config

    return {"pets": PETSConfig, "tdmpc2": TDMPC2Config, "planet": PlaNetConfig, "muzero": MuZeroConfig}[recipe]


def _config_flags(recipe: str) -> dict[str, str]:
    """The config settings that ``recede train RECIPE`` takes as options of their own (``--set`` refuses them)."""
    if recipe == "pets":
        from recede.cli._train import _PETS_FLAGS as flags
    elif recipe == "tdmpc2":
        from recede.cli._train_tdmpc2 import _FLAGS as flags
    elif recipe == "planet":
        from recede.cli._train_planet import _FLAGS as flags
    else:
        from recede.cli._muzero import _FLAGS as flags
    return dict(flags)


def recipe_options(recipe: str) -> tuple[dict[str, str], set[str], set[str]]:
    """``(options, switches, valid)`` of ``recede train RECIPE`` for a sweep's settings: ``options`` maps a setting
    name to the recipe's own option (``horizon`` -> ``--horizon``, MuZero's ``num_simulations`` ->
    ``--simulations``), ``switches`` are the on/off ones, ``valid`` every name a setting may have (the options and
    the config's fields)."""
    command = _recipe_command(recipe)
    options: dict[str, str] = {}
    switches: set[str] = set()
    by_opt: dict[str, click.Option] = {}
    for p in command.params:
        if not isinstance(p, click.Option):
            continue
        for opt in p.opts:
            if opt.startswith("--"):
                by_opt[opt] = p
                name = opt[2:].replace("-", "_")
                if name not in _NOT_SETTINGS:
                    options[name] = opt
    for name, opt in _config_flags(recipe).items():
        if name not in _NOT_SETTINGS and opt in by_opt:
            options[name] = opt
    for name, opt in options.items():
        if by_opt[opt].is_flag:
            switches.add(name)
    valid = set(options) | set(_config_class(recipe).field_names()) - _NOT_SETTINGS
    return options, switches, valid


def _parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` or ``"0-4"`` (or both: ``"0-2,7"``)."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(-?\d+)-(-?\d+)", part)
        try:
            if m:
                a, b = int(m.group(1)), int(m.group(2))
                if b < a:
                    raise ValueError
                seeds += range(a, b + 1)
            else:
                seeds.append(int(part))
        except ValueError:
            raise click.UsageError(f"--seeds {text!r}: give ints or ranges, e.g. --seeds 0,1,2 or --seeds 0-4") \
                from None
    return tuple(seeds)


def _read_file(path: str) -> dict[str, Any]:
    """A sweep file (TOML)."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ImportError:
            raise click.ClickException("--file: reading TOML needs Python >= 3.11 or pip install tomli") from None
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise click.UsageError(f"--file {path}: not valid TOML ({e})") from None


def _validate(spec: Any, valid: set[str]) -> None:
    """Every run's arguments parse for ``recede train RECIPE`` (its own error otherwise), and every setting is one
    the recipe has: a typo fails here, before any run starts."""
    recipe = spec.recipe
    for name, _ in spec.settings:
        if name not in valid:
            raise click.UsageError(f"--set {name}=...: recede train {recipe} has no setting {name!r}; valid: "
                                   f"{', '.join(sorted(valid))}")
    command = _recipe_command(recipe)
    seen = set()
    for run in spec.runs():
        args = list(run.args[2:])  # --env ENV --seed N ...
        key = (*args[:2], *args[4:])  # runs that differ only in their seed parse alike
        if key in seen:
            continue
        seen.add(key)
        try:
            command.make_context(f"recede train {recipe}", list(args))  # (click consumes the list it parses)
        except click.exceptions.Exit:
            raise
        except click.ClickException as e:
            raise click.UsageError(f"run {run.name}: recede train {recipe} {' '.join(args)}: "
                                   f"{e.format_message()}") from None
    if recipe in ("tdmpc2", "planet"):  # their --env is free text, checked when a run starts
        from recede.envs import names

        for env in (e for joined in spec.envs for e in joined.split("+")):
            if env not in names():
                raise click.UsageError(f"--env: unknown environment {env!r}; valid: {', '.join(names())}")


class _Terminated(KeyboardInterrupt):
    """SIGTERM to the sweep: stop every run, keep every finished record (a KeyboardInterrupt, as SIGINT's: Ray's
    waits let that one through as it is)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _View:
    """The live view on stderr: a rich table of every run refreshed about once a second on a terminal; else one
    line per run that ends."""

    def __init__(self, names: list[str]) -> None:
        from rich.console import Console

        self.console = Console(stderr=True)
        self.live: Any = None
        self.reported: set[str] = set()
        self.tty = self.console.is_terminal
        self.names = names

    def __enter__(self) -> _View:
        if self.tty:
            from rich.live import Live

            self.live = Live(console=self.console, refresh_per_second=1, transient=False)
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            self.live.__exit__(*exc)

    def __call__(self, statuses: list[Any]) -> None:
        if self.live is not None:
            self.live.update(self._table(statuses))
            return
        for s in statuses:
            if s.state in ("done", "failed", "skipped") and s.name not in self.reported:
                self.reported.add(s.name)
                click.echo(f"{s.state:7s} {s.name}: {self._figures(s)}", err=True)

    @staticmethod
    def _figures(s: Any) -> str:
        if s.state == "failed":
            return f"attempt {s.attempt}: {s.error}"
        ret = "–" if s.latest_return is None else f"{s.latest_return:.1f}"
        steps = "–" if s.env_steps is None else str(s.env_steps)
        wall = "" if s.elapsed_s is None else f", {s.elapsed_s:.1f} s"
        return f"return {ret}, {steps} env steps{wall}"

    def _table(self, statuses: list[Any]) -> Any:
        from rich.table import Table

        counts = {k: sum(s.state == k for s in statuses) for k in ("done", "skipped", "running", "failed", "pending")}
        table = Table(title="recede sweep: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v),
                      title_justify="left")
        for col in ("run", "state", "attempt", "return", "env steps", "elapsed s"):
            table.add_column(col, justify="left" if col in ("run", "state") else "right")
        style = {"done": "green", "skipped": "green", "running": "cyan", "failed": "red", "pending": "dim"}
        for s in statuses:
            table.add_row(s.name, f"[{style.get(s.state, '')}]{s.state}[/]", str(s.attempt or ""),
                          "" if s.latest_return is None else f"{s.latest_return:.1f}",
                          "" if s.env_steps is None else str(s.env_steps),
                          "" if s.elapsed_s is None else f"{s.elapsed_s:.0f}")
        failed = [s for s in statuses if s.state == "failed"]
        for s in failed[-3:]:
            table.caption = (table.caption or "") + f"\n{s.name}: {s.error}"
        return table


@click.command("sweep", context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.argument("recipe", required=False, type=click.Choice(RECIPES), metavar="[RECIPE] [RECIPE FLAGS]...")
@click.option("--env", "envs", default=None, metavar="ENV[,ENV...]",
              help="The tasks, comma-separated; A+B is one multi-task run (recede train tdmpc2 --env A,B).")
@click.option("--seeds", default=None, metavar="0,1,2", help="The seeds: ints and ranges (0-4), comma-separated.")
@click.option("--set", "set_", multiple=True, metavar="NAME=V1[,V2...]",
              help="A setting and its values, repeatable; several values are a grid axis, and the sweep runs every "
                   "combination. NAME is any --set name of recede train RECIPE, or one of its options "
                   "(--set horizon=10,20 runs --horizon 10 and --horizon 20).")
@click.option("--file", "file_", type=click.Path(exists=True, dir_okay=False), default=None,
              help="A sweep file (TOML) instead of RECIPE, --env, --seeds, --set and the recipe's flags.")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="The sweep directory (default sweeps/RECIPE-TIME): OUT/ENV/SETTINGS/seed-N/ are run directories.")
@click.option("--resume", is_flag=True,
              help="Continue the sweep in --out: skip finished runs, resume interrupted ones from their checkpoints, "
                   "relaunch failed ones. RECIPE and the grid may be left out (they are in OUT/sweep.json).")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Runs at once on this machine (default: its cores). Ignored with --address.")
@click.option("--retries", type=click.IntRange(min=0), default=None,
              help="Relaunches of a failed run (default 1); from its checkpoint where it has one.")
@click.option("--executor", type=click.Choice(["auto", "ray", "local"]), default=None,
              help="auto (the default): Ray where it is installed, else a local pool of processes.")
@click.option("--address", default=None, metavar="auto|ray://HOST:PORT",
              help="Run on an existing Ray cluster instead of starting Ray here (the sweep directory must be on a "
                   "filesystem every node writes to).")
@click.option("--cpus-per-run", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Ray CPUs of each run (default 1).")
@click.option("--gpus-per-run", type=click.FloatRange(min=0), default=None,
              help="Ray GPUs of each run (default 0; pass --device cuda too).")
@click.pass_context
def sweep(ctx: click.Context, recipe: str | None, envs: str | None, seeds: str | None, set_: tuple[str, ...],
          file_: str | None, out: str | None, resume: bool, workers: int | None, retries: int | None,
          executor: str | None, address: str | None, cpus_per_run: float | None, gpus_per_run: float | None) -> None:
    """Run RECIPE (pets, tdmpc2, planet, muzero) on every --env x --set combination x --seeds, each run exactly
    `recede train RECIPE --env ENV --seed N [SETTINGS] --threads 1 [FLAGS] --out OUT/ENV/SETTINGS/seed-N` as a
    process of its own (a --threads among the FLAGS wins).

    Any other flag is a flag of `recede train RECIPE` for every run (--preset debug, --episodes 2, ...) and means
    what it means there. Each run's output goes to OUT/ENV/SETTINGS/seed-N.log and its record to
    OUT/ENV/SETTINGS/seed-N/sweep_result.json. Ends with one JSON line: every run's directory, state and final
    figures. Exits 1 if a run failed (after its retries), 130/143 if interrupted (finished runs are kept; continue
    with --resume).

    \b
    recede sweep pets --env cartpole-balance --seeds 0-2 --set lr=1e-3,3e-4 --preset debug --out sweeps/lr
    recede sweep --file sweep.toml
    recede sweep --resume --out sweeps/lr
    recede report sweeps/lr
    """
    from recede.sweep import Sweep, spec_from_mapping, split_values

    flags = list(ctx.args)
    how: dict[str, Any] = {}
    if file_ is not None:
        given = [n for n, v in (("RECIPE", recipe), ("--env", envs), ("--seeds", seeds), ("--set", set_),
                                ("recipe flags", flags)) if v]
        if given:
            raise click.UsageError(f"--file {file_} holds the sweep: give {', '.join(given)} there, not on the "
                                   f"command line")
        data = _read_file(file_)
        name = data.get("recipe")
        if name not in RECIPES:
            raise click.UsageError(f"--file {file_}: recipe must be one of {', '.join(RECIPES)}, got {name!r}")
        options, switches, valid = recipe_options(name)
        try:
            spec, how = spec_from_mapping(data, options=options, switches=sorted(switches))
        except ValueError as e:
            raise click.UsageError(f"--file {file_}: {e}") from None
        _validate(spec, valid)
    elif recipe is None:
        if not resume:
            raise click.UsageError("give RECIPE (pets, tdmpc2, planet, muzero) or --file SWEEP.toml")
        if flags or envs or seeds or set_:
            raise click.UsageError("give RECIPE before the recipe's flags (recede sweep RECIPE --env ... FLAGS)")
        spec = None
    else:
        from recede.sweep import SweepSpec

        if envs is None or seeds is None:
            raise click.UsageError(f"recede sweep {recipe} needs --env ENV[,ENV...] and --seeds 0,1,2")
        options, switches, valid = recipe_options(recipe)
        settings: dict[str, list[str]] = {}
        for pair in set_:
            name, sep, values = pair.partition("=")
            name = name.strip()
            if not sep or not name or not values:
                raise click.UsageError(f"--set expects NAME=V1[,V2,...], got {pair!r}")
            if name in settings:
                raise click.UsageError(f"--set {name} is given twice; list its values in one: --set {name}=V1,V2")
            settings[name] = split_values(values)
        try:
            spec = SweepSpec(recipe, tuple(e.strip() for e in envs.split(",") if e.strip()), _parse_seeds(seeds),
                             settings, tuple(flags), tuple(options.items()), tuple(sorted(switches)))
        except ValueError as e:
            raise click.UsageError(str(e)) from None
        _validate(spec, valid)
    out = out or how.get("out")
    if out is None:
        if resume:
            raise click.UsageError("--resume needs --out SWEEP_DIR (the sweep to continue)")
        out = str(Path("sweeps") / f"{spec.recipe}-{time.strftime('%Y%m%d-%H%M%S')}")
    kw = dict(workers=workers or how.get("workers"), retries=retries if retries is not None else how.get("retries", 1),
              executor=executor or how.get("executor", "auto"), address=address or how.get("address"),
              cpus_per_run=cpus_per_run or how.get("cpus_per_run", 1.0),
              gpus_per_run=gpus_per_run if gpus_per_run is not None else how.get("gpus_per_run", 0.0))
    if kw["executor"] == "local" and kw["address"] is not None:
        raise click.UsageError("--address is a Ray cluster's; drop it or use --executor ray")
    try:
        job = Sweep.open(out, **kw) if spec is None else Sweep(spec, out, **kw)
    except (FileNotFoundError, ValueError) as e:
        raise click.UsageError(str(e)) from None
    result = _run(job, resume=resume)
    emit_json(result.to_dict())
    if result.failed:
        ctx.exit(1)


def _run(job: Any, *, resume: bool) -> Any:
    """Run the sweep under the live view; SIGINT and SIGTERM stop every run and keep every finished record."""
    main = threading.current_thread() is threading.main_thread()
    old = None
    received: list[int] = []
    if main:
        def on_term(signum: int, frame: Any) -> None:
            received.append(signum)
            raise _Terminated(signum)

        old = signal.signal(signal.SIGTERM, on_term)
    try:
        with _View([r.name for r in job.runs]) as view:
            return job.run(resume=resume, on_update=view)
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        raise click.UsageError(str(e)) from None
    except ImportError as e:
        raise click.ClickException(str(e)) from None
    except (KeyboardInterrupt, _Terminated) as e:
        signum = received[-1] if received else getattr(e, "signum", signal.SIGINT)  # (Ray re-raises its own)
        click.echo(f"sweep interrupted: finished runs keep their records; continue with "
                   f"recede sweep --resume --out {job.path}", err=True)
        raise SystemExit(128 + int(signum)) from None
    finally:
        if main and old is not None:
            signal.signal(signal.SIGTERM, old)
