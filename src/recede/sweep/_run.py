"""One run of a sweep: the ``recede train`` child process it is, and the files a sweep keeps beside it.

Layout of a sweep directory::

    SWEEP/
      sweep.json                      the spec and the run list (written before any run starts)
      ENV/SETTINGS/seed-N/            an ordinary run directory, as ``recede train --out`` writes it, plus
        sweep_result.json             the run's record once its child exited: "done" with the closing JSON line
                                      of ``recede train`` as "result", or "failed" with the exit code and the
                                      end of the log
      ENV/SETTINGS/seed-N.log         the child's stdout and stderr, every attempt appended under a "# recede
                                      sweep: attempt K" header (beside the run directory: a new ``recede train``
                                      refuses a non-empty one)

Both executors call :func:`run_one`, in a thread of the sweep (the local pool) or in a Ray worker; it launches
the child in a session of its own, tied to its launcher's life on Linux (``PR_SET_PDEATHSIG``), so a killed
sweep or worker leaves no run behind writing into the directory. :func:`run_one` and what it calls use the
standard library only: Ray ships them to its workers by value, so a worker starts a run without importing recede
(or torch) itself.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from recede._io import read_json

__all__ = ["run_one", "StopSignal", "run_dir", "log_path", "read_record", "has_checkpoint", "latest_metrics",
           "launches", "MANIFEST", "RECORD", "HEADER"]

MANIFEST = "sweep.json"
RECORD = "sweep_result.json"
HEADER = "# recede sweep: attempt "
_TAIL = 20  # lines of the log kept in a failed record


def run_dir(sweep_dir: str | os.PathLike, name: str) -> Path:
    return Path(sweep_dir) / name


def log_path(sweep_dir: str | os.PathLike, name: str) -> Path:
    return Path(sweep_dir) / f"{name}.log"


def read_record(sweep_dir: str | os.PathLike, name: str) -> dict[str, Any] | None:
    """The run's ``sweep_result.json``, or ``None`` when it has none (not run yet, or killed before it ended)."""
    path = run_dir(sweep_dir, name) / RECORD
    try:
        return read_json(path)
    except FileNotFoundError:
        return None


def has_checkpoint(path: str | os.PathLike) -> bool:
    """Whether the run directory holds what ``recede train --resume`` continues from."""
    path = Path(path)
    return (path / "config.json").is_file() and (path / "checkpoints" / "latest" / "state.json").is_file()


def launches(log: str | os.PathLike) -> int:
    """How many times the sweep launched the run (headers in its log)."""
    try:
        text = Path(log).read_text(errors="replace")
    except FileNotFoundError:
        return 0
    return sum(line.startswith(HEADER) for line in text.splitlines())


def latest_metrics(path: str | os.PathLike) -> dict[str, Any]:
    """The last row of a run directory's ``metrics.csv`` as ``{"return", "env_steps"}`` (``{}`` without one):
    the evaluation return where the row has one, else the training return."""
    try:
        text = (Path(path) / "metrics.csv").read_text()
    except (FileNotFoundError, UnicodeDecodeError):
        return {}
    rows = list(csv.DictReader(io.StringIO(text)))
    if not rows:
        return {}
    row = rows[-1]

    def num(key: str) -> float | None:
        try:
            return float(row[key]) if row.get(key) not in (None, "") else None
        except ValueError:
            return None

    ret = next((v for v in (num("eval_return"), num("ret"), num("train_return")) if v is not None), None)
    steps = num("env_steps")
    return {"return": ret, "env_steps": None if steps is None else int(steps)}


# ---------------------------------------------------------------------------------------------- the child
def _src_dir() -> str | None:
    """The folder recede is imported from, when it is a source tree (not site-packages): the child imports the
    same recede even if the sweep found it through ``sys.path`` alone."""
    root = Path(__file__).resolve().parents[2]  # .../recede/sweep/_run.py -> the folder holding recede/
    return None if root.name in ("site-packages", "dist-packages") else str(root)


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    src = _src_dir()
    if src is not None:
        parts = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        if src not in parts:
            env["PYTHONPATH"] = os.pathsep.join([src, *parts])
    return env


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() gives; mkstemp's 0600 would hide the record from other users


def _write_record(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` as JSON through a temporary file and a rename (as ``recede._io`` does: a kill at any moment
    leaves the old file or the new one)."""
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(record, indent=2) + "\n")
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _pdeathsig() -> Any:
    """A ``preexec_fn`` that makes the child receive SIGTERM when the thread that launched it dies (Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.restype = ctypes.c_int
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    term = int(signal.SIGTERM)

    def preexec() -> None:  # between fork and exec: no locks, no allocation beyond the call
        prctl(1, term, 0, 0, 0)  # PR_SET_PDEATHSIG

    return preexec


class StopSignal:
    """The local pool's stop: once :meth:`set`, every child registered with it gets SIGTERM at once (not at its
    launcher's next look), and a child launched later is stopped as soon as it starts."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._procs: set[subprocess.Popen] = set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def add(self, proc: subprocess.Popen) -> bool:
        """Register a running child; ``False`` (and the child not registered) when already set."""
        with self._lock:
            if self._event.is_set():
                return False
            self._procs.add(proc)
            return True

    def discard(self, proc: subprocess.Popen) -> None:
        with self._lock:
            self._procs.discard(proc)

    def set(self) -> None:
        with self._lock:
            self._event.set()
            procs = list(self._procs)
        for proc in procs:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass


def _stop_child(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM to the child's session, SIGKILL after ``grace_s``."""
    for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def _closing_json(stdout: str) -> dict[str, Any] | None:
    """The last line of ``stdout`` that is a JSON object (``recede train``'s closing line)."""
    for line in reversed(stdout.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                value = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(value, dict):
                return value
    return None


def _tail(log: Path, start: int) -> list[str]:
    with open(log, "rb") as f:
        f.seek(start)
        text = f.read().decode("utf-8", errors="replace")
    return [line.rstrip() for line in text.splitlines() if line.strip()][-_TAIL:]


def run_one(task: dict[str, Any], stop: StopSignal | None = None) -> dict[str, Any]:
    """Run one attempt of one run of a sweep and write its record; returns the record.

    ``task``: ``{"sweep_dir", "name", "args", "attempt", "resume"}`` (``args``: the arguments after ``recede``,
    without ``--out``). A new attempt (``resume`` false) starts from an empty run directory: what a previous
    attempt left there without a checkpoint is removed. ``stop`` (the local pool's): when set, the child is
    terminated and ``{"state": "interrupted"}`` returned without a record, so the run counts as not run.
    """
    sweep_dir, name = Path(task["sweep_dir"]), task["name"]
    rd, log = run_dir(sweep_dir, name), log_path(sweep_dir, name)
    resume, attempt = bool(task.get("resume")), int(task.get("attempt", 1))
    if not resume and rd.exists():
        shutil.rmtree(rd)
    cmd = [sys.executable, "-m", "recede", *task["args"], "--out", str(rd), *(["--resume"] if resume else [])]
    shown = ["recede", *cmd[3:]]
    log.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    with open(log, "ab") as f:
        f.write(f"{HEADER}{attempt}{' (resumed from its checkpoint)' if resume else ''}, "
                f"{time.strftime('%Y-%m-%d %H:%M:%S')}: {shlex.join(shown)}\n".encode())
        start = f.tell()
    t0 = time.perf_counter()
    record: dict[str, Any] = {"run": name, "attempt": attempt, "resumed": resume, "command": shown,
                              "started": round(started, 3)}
    try:
        with open(log, "ab") as f:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=f, stdin=subprocess.DEVNULL,
                                    env=_child_env(), start_new_session=True, preexec_fn=_pdeathsig())
    except OSError as e:
        record.update(state="failed", exit_code=None, error=f"could not start the run: {e}", log_tail=[])
        return _finish(rd, record, t0)
    out = b""
    try:
        if stop is not None and not stop.add(proc):
            _stop_child(proc)
            return {"run": name, "state": "interrupted", "attempt": attempt}
        while True:
            try:
                out, _ = proc.communicate(timeout=0.5)
                break
            except subprocess.TimeoutExpired:
                if stop is not None and stop.is_set():
                    _stop_child(proc)
                    return {"run": name, "state": "interrupted", "attempt": attempt}
    except BaseException:
        _stop_child(proc)
        raise
    finally:
        if stop is not None:
            stop.discard(proc)
    text = out.decode("utf-8", errors="replace")
    with open(log, "ab") as f:
        f.write(out)
    result = _closing_json(text)
    code = proc.returncode
    if stop is not None and stop.is_set() and code != 0:
        return {"run": name, "state": "interrupted", "attempt": attempt}
    if code == 0 and result is not None:
        record.update(state="done", exit_code=0, result=result)
    else:
        tail = _tail(log, start)
        if code == 0:
            error = "the run exited 0 without its closing JSON line"
        elif code < 0:
            error = f"killed by signal {-code} ({signal.Signals(-code).name})"
        else:
            error = next((line for line in reversed(tail) if line.startswith("Error")), None) or \
                (tail[-1] if tail else f"exit code {code}")
        record.update(state="failed", exit_code=code, error=error, log_tail=tail)
    return _finish(rd, record, t0)


def _finish(rd: Path, record: dict[str, Any], t0: float) -> dict[str, Any]:
    record.update(wall_s=round(time.perf_counter() - t0, 2), finished=round(time.time(), 3))
    _write_record(rd / RECORD, record)
    return record
