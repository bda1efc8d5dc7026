"""Where the runs of a sweep execute: Ray (a local instance or a cluster) or a local pool. Both run the same
:func:`~recede.sweep._run.run_one` on the same task dicts and hand back the same records; the sweep above them
(scheduling, retries, resume, progress) is one code path."""

from __future__ import annotations

import concurrent.futures as cf
import logging
import signal
import threading
from typing import Any

from recede.sweep._run import StopSignal, run_one

__all__ = ["LocalExecutor", "RayExecutor", "make_executor", "ray_available"]


def ray_available() -> bool:
    """Whether ``import ray`` works here."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _error_record(task: dict[str, Any], error: BaseException) -> dict[str, Any]:
    return {"run": task["name"], "attempt": task.get("attempt", 1), "state": "failed", "exit_code": None,
            "error": f"the executor lost the run: {type(error).__name__}: {str(error).strip()[:500]}", "log_tail": []}


class LocalExecutor:
    """Runs at most ``workers`` runs at once on this machine.

    A pool of threads, each of which launches one run as its own process (``recede train`` started afresh by
    ``subprocess``, as a spawned process would be: nothing of the sweep's memory is shared) and waits on it. The
    threads only wait, so the pool costs no CPU; the runs are isolated as in any process pool, and a crash of
    one is a failed record, never a broken pool.
    """

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._stop = StopSignal()
        self._pool = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="recede-sweep")
        self.startup_s = 0.0

    def submit(self, task: dict[str, Any]) -> Any:
        future = self._pool.submit(run_one, task, self._stop)
        future.task = task  # for the record of a run that failed outside its child
        return future

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, dict[str, Any]]]:
        done, _ = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return [(h, self._result(h)) for h in done]

    @staticmethod
    def _result(h: Any) -> dict[str, Any]:
        try:
            return h.result()
        except Exception as e:  # run_one failed outside its child (a full disk, say): the run failed
            return _error_record(getattr(h, "task", {"name": "?"}), e)

    def stop(self) -> None:
        """Terminate the running children (their runs count as not run) and drop the queued ones."""
        self._stop.set()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class RayExecutor:
    """Runs each run as a Ray task (``num_cpus=cpus_per_run``, ``num_gpus=gpus_per_run``) that launches it.

    ``address=None`` starts a local Ray instance with ``workers x cpus_per_run`` CPUs (so ``workers`` runs at once)
    and shuts it down at :meth:`close`; ``"auto"`` or ``"ray://HOST:PORT"`` connects to a running cluster, whose
    resources decide how many run at once. An instance the caller had started already is used and left running.
    """

    name = "ray"

    def __init__(self, *, workers: int, address: str | None = None, cpus_per_run: float = 1.0,
                 gpus_per_run: float = 0.0) -> None:
        import time

        import ray

        t0 = time.perf_counter()
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            common = dict(logging_level=logging.WARNING, log_to_driver=False)
            # ray.init installs its own SIGTERM handler (it aborts the driver): keep the caller's, which stops
            # the sweep's runs and keeps their records
            main = threading.current_thread() is threading.main_thread()
            handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)} if main else {}
            try:
                if address is None:
                    ray.init(num_cpus=max(workers * cpus_per_run, cpus_per_run), include_dashboard=False, **common)
                else:
                    ray.init(address=address, **common)
            finally:
                for s, h in handlers.items():
                    if h is not None:
                        signal.signal(s, h)
        from ray import cloudpickle

        from recede.sweep import _run

        cloudpickle.register_pickle_by_value(_run)  # a worker runs run_one without importing recede (torch)
        self._remote = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)(_run.run_one)
        self._tasks: dict[Any, dict[str, Any]] = {}
        self.startup_s = time.perf_counter() - t0

    def submit(self, task: dict[str, Any]) -> Any:
        ref = self._remote.remote(task)
        self._tasks[ref] = task
        return ref

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, dict[str, Any]]]:
        ray = self._ray
        ready, rest = ray.wait(handles, num_returns=1, timeout=timeout)
        if ready and rest:
            more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
            ready += more
        out = []
        for ref in ready:
            task = self._tasks.pop(ref)
            try:
                out.append((ref, ray.get(ref)))
            except Exception as e:  # the worker died (out of memory, a lost node): the run failed
                out.append((ref, _error_record(task, e)))
        return out

    def stop(self) -> None:
        """Cancel every task (a running one's worker is killed, and its child with it)."""
        for ref in list(self._tasks):
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # a task that finished meanwhile cannot be cancelled
                pass
        self._tasks.clear()

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()


def make_executor(kind: str, *, workers: int, address: str | None = None, cpus_per_run: float = 1.0,
                  gpus_per_run: float = 0.0) -> LocalExecutor | RayExecutor:
    """``kind``: ``"ray"``, ``"local"`` or ``"auto"`` (Ray where it is installed, else the local pool)."""
    if kind not in ("auto", "ray", "local"):
        raise ValueError(f"executor must be auto, ray or local, got {kind!r}")
    if kind == "auto":
        kind = "ray" if ray_available() else "local"
    if kind == "ray":
        if not ray_available():
            raise ImportError('the Ray executor needs ray: pip install "recede[ray]" (or use executor="local")')
        return RayExecutor(workers=workers, address=address, cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run)
    if address is not None:
        raise ValueError(f"address={address!r} is a Ray cluster's; the local executor runs on this machine only")
    return LocalExecutor(workers)
