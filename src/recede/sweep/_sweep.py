"""A sweep: its directory, its manifest, and running its runs on an executor with retries, resume and progress.

Above the executor everything is one code path: which runs to launch (skip the finished, resume the
interrupted, start the rest afresh), retrying a failed run (from its checkpoint where it has one), the live
status of every run, and the result. A run's result is what its run directory holds; the sweep adds only its
record (see :mod:`recede.sweep._run`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from recede._io import atomic_write_json, read_json
from recede.sweep._executors import make_executor
from recede.sweep._run import MANIFEST, has_checkpoint, latest_metrics, log_path, read_record, run_dir
from recede.sweep._spec import RunSpec, SweepSpec

__all__ = ["Sweep", "SweepResult", "RunOutcome", "RunStatus", "final_return"]


def final_return(result: dict[str, Any] | None) -> float | None:
    """The figure a run ends with, from ``recede train``'s closing JSON: its evaluation return; for a board game
    (MuZero against the expert) its mean score per game (+1 a win, 0 a draw, -1 a loss, both sides together)."""
    if not result:
        return None
    if result.get("eval_return") is not None:
        return float(result["eval_return"])
    if "first_wins" in result and "second_wins" in result:
        games = sum(int(result.get(f"{side}_{k}", 0)) for side in ("first", "second")
                    for k in ("wins", "draws", "losses"))
        won = int(result["first_wins"]) + int(result["second_wins"])
        lost = int(result.get("first_losses", 0)) + int(result.get("second_losses", 0))
        return (won - lost) / games if games else None
    value = result.get("final_return")
    return None if value is None else float(value)


@dataclass(frozen=True)
class RunStatus:
    """A run's live status (what the progress view shows).

    Attributes:
        name: ``ENV/SETTINGS/seed-N``.
        state: ``pending``, ``running``, ``done``, ``failed`` or ``skipped`` (finished in an earlier invocation).
        attempt: the attempt under way or last made (0: not launched).
        latest_return: the last row of the run's ``metrics.csv`` (its evaluation return where it has one), or the
            final return once done.
        env_steps: env steps of that row.
        elapsed_s: seconds since the attempt started, or the run's wall time once finished.
        error: a failed run's error.
    """

    name: str
    state: str
    attempt: int
    latest_return: float | None
    env_steps: int | None
    elapsed_s: float | None
    error: str | None = None


@dataclass(frozen=True)
class RunOutcome:
    """How a run of the sweep ended.

    Attributes:
        name: ``ENV/SETTINGS/seed-N``.
        run_dir: its run directory.
        state: ``done`` or ``failed`` (``interrupted`` when the sweep was stopped before it finished).
        eval_return: :func:`final_return` of its closing JSON (``None`` if it failed).
        env_steps: env steps it trained for.
        wall_s: its own wall time (``recede train``'s), or the child's when it failed.
        attempts: launches this invocation made (0: skipped, finished before).
        error: a failed run's error.
        result: the closing JSON of ``recede train`` (``None`` if it failed).
    """

    name: str
    run_dir: str
    state: str
    eval_return: float | None
    env_steps: int | None
    wall_s: float | None
    attempts: int
    error: str | None = None
    result: dict[str, Any] | None = None

    @classmethod
    def from_record(cls, name: str, path: Path, record: dict[str, Any] | None, attempts: int) -> RunOutcome:
        if record is None or record.get("state") not in ("done", "failed"):
            return cls(name, str(path), "interrupted", None, None, None, attempts)
        result = record.get("result") if record["state"] == "done" else None
        wall = (result or {}).get("wall_s", record.get("wall_s"))
        steps = (result or {}).get("env_steps")
        return cls(name, str(path), record["state"], final_return(result), None if steps is None else int(steps),
                   None if wall is None else float(wall), attempts, record.get("error"), result)

    def to_dict(self) -> dict[str, Any]:
        out = {"run": self.name, "run_dir": self.run_dir, "state": self.state, "eval_return": self.eval_return,
               "env_steps": self.env_steps, "wall_s": self.wall_s, "attempts": self.attempts}
        if self.error is not None:
            out["error"] = self.error
        return out


@dataclass(frozen=True)
class SweepResult:
    """What :meth:`Sweep.run` did.

    Attributes:
        sweep_dir: the sweep directory.
        runs: every run's :class:`RunOutcome`, in the sweep's order.
        wall_s: the sweep's wall time, executor start-up included.
        executor: ``ray`` or ``local`` (``None`` when every run had finished before).
        startup_s: seconds the executor took to start (Ray's start-up or connection).
    """

    sweep_dir: str
    runs: tuple[RunOutcome, ...]
    wall_s: float
    executor: str | None
    startup_s: float

    @property
    def failed(self) -> int:
        return sum(r.state == "failed" for r in self.runs)

    def to_dict(self) -> dict[str, Any]:
        return {"command": "sweep", "sweep": self.sweep_dir, "runs": [r.to_dict() for r in self.runs],
                "done": sum(r.state == "done" for r in self.runs), "failed": self.failed,
                "skipped": sum(r.attempts == 0 and r.state == "done" for r in self.runs),
                "wall_s": round(self.wall_s, 2), "executor": self.executor,
                "executor_start_s": round(self.startup_s, 2)}


class Sweep:
    """The runs of ``spec`` under directory ``out``, each an ordinary run directory ``out/ENV/SETTINGS/seed-N``.

    Args:
        spec: the runs (:class:`SweepSpec`).
        out: the sweep directory (``sweep.json`` and the run directories).
        workers: runs at once on this machine (default: its cores); with a Ray ``address`` the cluster's resources
            decide instead.
        retries: launches of a failed run after its first (default 1); a retry resumes from the run's checkpoint
            where it has one.
        executor: ``"auto"`` (Ray where installed, else the local pool), ``"ray"`` or ``"local"``.
        address: a Ray cluster (``"auto"``, ``"ray://HOST:PORT"``); ``None`` starts Ray on this machine.
        cpus_per_run: each run's Ray CPUs (the local pool runs ``workers`` at once whatever it is).
        gpus_per_run: each run's Ray GPUs (Ray sets the one a run may use; on the local pool a run's GPU is the one
            its ``--device`` names).

    >>> sweep = Sweep(SweepSpec("pets", ["cartpole-balance"], [0, 1], flags=["--preset", "debug"]), "sweeps/x")
    >>> result = sweep.run()  # doctest: +SKIP
    """

    def __init__(self, spec: SweepSpec, out: str | os.PathLike, *, workers: int | None = None, retries: int = 1,
                 executor: str = "auto", address: str | None = None, cpus_per_run: float = 1.0,
                 gpus_per_run: float = 0.0) -> None:
        if not isinstance(spec, SweepSpec):
            raise TypeError(f"spec must be a SweepSpec, got {type(spec).__name__}")
        workers = (os.cpu_count() or 1) if workers is None else workers
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"workers must be an int >= 1, got {workers!r}")
        if not isinstance(retries, int) or isinstance(retries, bool) or retries < 0:
            raise ValueError(f"retries must be an int >= 0, got {retries!r}")
        if executor not in ("auto", "ray", "local"):
            raise ValueError(f"executor must be auto, ray or local, got {executor!r}")
        for key, v, low in (("cpus_per_run", cpus_per_run, 0.0), ("gpus_per_run", gpus_per_run, 0.0)):
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < low:
                raise ValueError(f"{key} must be a number >= {low:g}, got {v!r}")
        if cpus_per_run <= 0:
            raise ValueError(f"cpus_per_run must be > 0, got {cpus_per_run!r}")
        self.spec, self.path = spec, Path(out)
        self.workers, self.retries, self.executor, self.address = workers, retries, executor, address
        self.cpus_per_run, self.gpus_per_run = float(cpus_per_run), float(gpus_per_run)
        self.runs: list[RunSpec] = spec.runs()

    @classmethod
    def open(cls, out: str | os.PathLike, **how: Any) -> Sweep:
        """The sweep saved in directory ``out`` (its ``sweep.json``), to resume it without repeating its spec."""
        return cls(_saved_spec(Path(out)), out, **how)

    # ------------------------------------------------------------------------------------------- manifest
    def _prepare(self, resume: bool) -> None:
        manifest = self.path / MANIFEST
        if resume:
            saved = _saved_spec(self.path)
            if saved.runs() != self.runs:
                raise ValueError(f"--resume: {_difference(saved, self.spec)}; a resumed sweep keeps its runs "
                                 f"(resume without them, or start another sweep in a new --out)")
            return
        if self.path.exists() and any(self.path.iterdir()):
            raise FileExistsError(f"sweep directory {self.path} already exists and is not empty; pass --resume to "
                                  f"continue it or choose another --out")
        atomic_write_json(manifest, {"recede_sweep": 1, "spec": self.spec.to_dict(),
                                     "runs": [r.to_dict() for r in self.runs]})

    # ------------------------------------------------------------------------------------------- running
    def run(self, *, resume: bool = False, on_update: Callable[[list[RunStatus]], None] | None = None,
            refresh_s: float = 1.0) -> SweepResult:
        """Run every run not finished yet; returns when all are done or failed.

        ``resume``: continue the sweep in :attr:`path` (it must be this spec's): a run with a "done" record is
        skipped, one with a checkpoint is resumed from it (``recede train --resume``), any other is started
        afresh. Without it, :attr:`path` must be new or empty. ``on_update(statuses)`` is called about every
        ``refresh_s`` seconds and whenever a run ends. An exception (``KeyboardInterrupt`` included) terminates
        the running runs and propagates; finished runs keep their records.
        """
        t0 = time.perf_counter()
        self._prepare(resume)
        live: dict[str, dict[str, Any]] = {}
        outcomes: dict[str, RunOutcome] = {}
        todo = []
        for r in self.runs:
            record = read_record(self.path, r.name) if resume else None
            if record is not None and record.get("state") == "done":
                outcomes[r.name] = RunOutcome.from_record(r.name, run_dir(self.path, r.name), record, 0)
                live[r.name] = {"state": "skipped", "attempt": 0}
            else:
                todo.append(r)
                live[r.name] = {"state": "pending", "attempt": 0}
        executor, startup = None, 0.0
        if todo:
            ex = make_executor(self.executor, workers=self.workers, address=self.address,
                               cpus_per_run=self.cpus_per_run, gpus_per_run=self.gpus_per_run)
            executor, startup = ex.name, ex.startup_s
            try:
                self._drive(ex, todo, live, outcomes, on_update, refresh_s)
            except BaseException:
                ex.stop()
                raise
            finally:
                ex.close()
        if on_update is not None:
            on_update(self._statuses(live))
        runs = tuple(outcomes.get(r.name) or RunOutcome(r.name, str(run_dir(self.path, r.name)), "interrupted",
                                                        None, None, None, live[r.name]["attempt"])
                     for r in self.runs)
        return SweepResult(str(self.path), runs, time.perf_counter() - t0, executor, startup)

    def _task(self, r: RunSpec, attempt: int) -> dict[str, Any]:
        return {"sweep_dir": str(self.path), "name": r.name, "args": list(r.args), "attempt": attempt,
                "resume": has_checkpoint(run_dir(self.path, r.name))}

    def _drive(self, ex: Any, todo: list[RunSpec], live: dict[str, dict[str, Any]],
               outcomes: dict[str, RunOutcome], on_update: Callable | None, refresh_s: float) -> None:
        by_name = {r.name: r for r in todo}
        handles: dict[Any, str] = {}

        def submit(r: RunSpec, attempt: int) -> None:
            log = log_path(self.path, r.name)
            live[r.name] = {"state": "pending", "attempt": attempt, "log_size": log.stat().st_size
                            if log.exists() else -1, "since": None}
            handles[ex.submit(self._task(r, attempt))] = r.name

        for r in todo:
            submit(r, 1)
        last = 0.0
        while handles:
            finished = ex.wait(list(handles), timeout=refresh_s)
            for h, record in finished:
                name = handles.pop(h)
                attempt = live[name]["attempt"]
                if record.get("state") == "failed" and attempt <= self.retries:
                    submit(by_name[name], attempt + 1)
                    continue
                outcomes[name] = RunOutcome.from_record(name, run_dir(self.path, name), record, attempt)
                live[name] = {"state": outcomes[name].state, "attempt": attempt, "outcome": outcomes[name]}
            if on_update is not None and (finished or time.perf_counter() - last >= refresh_s):
                last = time.perf_counter()
                on_update(self._statuses(live))

    def _statuses(self, live: dict[str, dict[str, Any]]) -> list[RunStatus]:
        out = []
        now = time.time()
        for r in self.runs:
            s = live.get(r.name, {"state": "pending", "attempt": 0})
            state, attempt = s["state"], s["attempt"]
            if state in ("skipped", "done", "failed", "interrupted"):
                o = s.get("outcome")
                if o is None:  # skipped: finished before this invocation
                    record = read_record(self.path, r.name)
                    o = RunOutcome.from_record(r.name, run_dir(self.path, r.name), record, 0)
                    s["outcome"] = o
                out.append(RunStatus(r.name, state, attempt, o.eval_return, o.env_steps, o.wall_s, o.error))
                continue
            log = log_path(self.path, r.name)
            if state == "pending" and log.exists() and log.stat().st_size != s.get("log_size", -1):
                state = s["state"] = "running"  # run_one has written this attempt's header
                s["since"] = now
            latest = latest_metrics(run_dir(self.path, r.name)) if state == "running" else {}
            since = s.get("since")
            out.append(RunStatus(r.name, state, attempt, latest.get("return"), latest.get("env_steps"),
                                 None if since is None else now - since))
        return out

    def status(self) -> list[RunStatus]:
        """Every run's status as the directory holds it now (``done``, ``failed`` or ``pending``)."""
        live = {}
        for r in self.runs:
            record = read_record(self.path, r.name)
            state = record.get("state") if record is not None else "pending"
            live[r.name] = {"state": state if state in ("done", "failed") else "pending", "attempt": 0}
        return self._statuses(live)


def _saved_spec(path: Path) -> SweepSpec:
    manifest = path / MANIFEST
    if not manifest.is_file():
        raise FileNotFoundError(f"--resume: {path} holds no {MANIFEST}; it is not a sweep directory")
    return SweepSpec.from_dict(read_json(manifest)["spec"])


def _difference(saved: SweepSpec, given: SweepSpec) -> str:
    a, b = saved.to_dict(), given.to_dict()
    for key in ("recipe", "env", "seeds", "settings", "flags", "threads", "options", "switches"):
        if a[key] != b[key]:
            return f"{key} {b[key]!r} differs from the sweep's saved {key} {a[key]!r}"
    return "the runs differ from the sweep's saved runs"
