"""What a sweep costs beyond its runs (issue 17 §4): 4 debug-size runs on 2 workers against one run alone.

    python benchmarks/sweep_overhead.py                         # Ray and the local pool -> results/sweep_overhead.json
    python benchmarks/sweep_overhead.py --executors local       # the local pool only (no Ray installed)
    python benchmarks/sweep_overhead.py --quick --results /tmp  # smoke: 2 short runs, nothing to read into
    python benchmarks/sweep_overhead.py --ray-processes 20      # where Ray's share goes: its processes' CPU seconds

One run is ``recede train pets --env cartpole-balance --preset debug --episodes N --threads 1 --no-tensorboard``,
the very command a sweep launches for each of its runs, timed as a child process from launch to exit (torch's
import included). Then ``recede.sweep.Sweep`` runs 4 of them (seeds 0-3) on 2 workers, once per executor, timed
from the call to its return (Ray's start-up and shut-down included). Reported per executor:

- ``ratio``: sweep wall / one run's wall. 4 runs on 2 cores at best take 2 runs' time: the target is <= 2.2.
- ``overhead_s``: sweep wall - 2 x one run's wall (the ideal), the target <= 10 s; ``overhead_vs_children_s``: sweep
  wall - the children's own walls summed / workers (what the sweep adds beyond the runs as they actually ran, with
  the machine as busy as it was); ``startup_s``: the executor's start-up (Ray's ``init``) on its own.

The ratio is only meaningful when one run is much longer than Ray's start-up (a few seconds): ``--episodes`` sets
it (default 50: about 20 s a run on one quiet core); one run alone is timed twice and the faster kept. Time it on
a quiet machine: on a busy one every figure grows.

``--ray-processes S`` says where Ray's share goes (Linux: it reads ``/proc``): it starts Ray as a sweep does
(``recede.sweep``'s Ray executor, 2 workers), runs one no-op task per worker, and reports the CPU seconds each of the
processes Ray started has used by then (its start-up), what they use in ``S`` idle seconds after, and the wall
time of the executor's ``init`` and ``close``. CPU seconds, unlike walls, hardly depend on how busy the machine is.
On 2 cores every CPU second Ray's processes spend while the runs go is about half a second of the sweep's wall.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

from recede._io import atomic_write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
ENV = "cartpole-balance"


def flags(episodes: int) -> list[str]:
    return ["--preset", "debug", "--episodes", str(episodes), "--no-tensorboard"]


def one_run(episodes: int, out: Path) -> dict:
    """One run alone, exactly as a sweep launches it: launch-to-exit wall and the run's own (training) wall."""
    cmd = [sys.executable, "-m", "recede", "train", "pets", "--env", ENV, "--seed", "0", "--threads", "1",
           *flags(episodes), "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"the run alone failed ({proc.returncode}): {proc.stderr[-2000:]}")
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"wall_s": round(wall, 2), "train_wall_s": record["wall_s"], "eval_return": record["eval_return"]}


def sweep(executor: str, runs: int, workers: int, episodes: int, out: Path) -> dict:
    from recede.sweep import Sweep, SweepSpec

    spec = SweepSpec("pets", [ENV], list(range(runs)), flags=flags(episodes))
    t0 = time.perf_counter()
    result = Sweep(spec, out, executor=executor, workers=workers, retries=0).run()
    wall = time.perf_counter() - t0
    if result.failed:
        raise SystemExit(f"{executor}: {result.failed} run(s) failed: {[r.error for r in result.runs]}")
    records = [json.loads((Path(r.run_dir) / "sweep_result.json").read_text()) for r in result.runs]
    children = [r["wall_s"] for r in records]
    return {"wall_s": round(wall, 2), "startup_s": round(result.startup_s, 2), "child_walls_s": children,
            "returns": [r.eval_return for r in result.runs],
            "overhead_vs_children_s": round(wall - sum(children) / workers, 2)}


def _descendants_cpu() -> dict[int, tuple[float, str]]:
    """``{pid: (CPU seconds used, name)}`` of every process below this one (Linux ``/proc``)."""
    import os

    tick = os.sysconf("SC_CLK_TCK")
    rows: dict[int, tuple[int, float, str]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            argv = Path(f"/proc/{d}/cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        f = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, ..., utime stime (fields 14, 15)
        name = next((w.rsplit("/", 1)[-1] for w in argv if w.startswith("ray::") or w.endswith(".py")),
                    argv[0].rsplit("/", 1)[-1])
        rows[int(d)] = (int(f[1]), (int(f[11]) + int(f[12])) / tick, name)
    out: dict[int, tuple[float, str]] = {}
    frontier = {os.getpid()}
    while frontier:
        frontier = {pid for pid, r in rows.items() if r[0] in frontier and pid not in out}
        out.update({pid: (rows[pid][1], rows[pid][2]) for pid in frontier})
    return out


def ray_processes(idle_s: float, workers: int = 2) -> dict:
    """Ray's own processes under a sweep's executor: CPU seconds of start-up and of ``idle_s`` idle seconds,
    and the executor's start-up and close walls (and this driver's CPU seconds to import Ray and start it)."""
    c0 = time.process_time()
    import ray

    from recede.sweep._executors import RayExecutor

    ex = RayExecutor(workers=workers)
    driver_cpu = time.process_time() - c0
    try:
        noop = ray.remote(num_cpus=1)(lambda: None)
        ray.get([noop.remote() for _ in range(workers)])
        start = _descendants_cpu()
        time.sleep(idle_s)
        idle = _descendants_cpu()
    finally:
        t0 = time.perf_counter()
        ex.close()
        close_s = time.perf_counter() - t0
    procs = sorted(({"name": name, "startup_cpu_s": round(start.get(pid, (0.0,))[0], 2),
                     "idle_cpu_s": round(cpu - start.get(pid, (0.0,))[0], 2)} for pid, (cpu, name) in idle.items()),
                   key=lambda r: -r["startup_cpu_s"])
    startup, idle_total = sum(r["startup_cpu_s"] for r in procs), sum(r["idle_cpu_s"] for r in procs)
    return {"workers": workers, "init_s": round(ex.startup_s, 2), "close_s": round(close_s, 2),
            "driver_startup_cpu_s": round(driver_cpu, 2),
            "startup_cpu_s": round(startup, 2), "idle_s": idle_s, "idle_cpu_s": round(idle_total, 2),
            "idle_cores": round(idle_total / idle_s, 4), "processes": procs}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--executors", default="ray,local", help="comma-separated: ray, local")
    p.add_argument("--runs", type=int, default=4)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--episodes", type=int, default=50, help="episodes per run (sets one run's length)")
    p.add_argument("--quick", action="store_true", help="smoke mode: 2 runs of 2 episodes")
    p.add_argument("--results", type=Path, default=RESULTS, help="where sweep_overhead[_quick].json goes")
    p.add_argument("--ray-processes", type=float, default=None, metavar="S",
                   help="only measure Ray's own processes: CPU seconds of start-up and of S idle seconds "
                        "-> sweep_overhead_ray_processes.json")
    a = p.parse_args(argv)
    if a.ray_processes is not None:
        if a.ray_processes <= 0:
            p.error(f"--ray-processes: idle seconds must be > 0, got {a.ray_processes}")
        res = ray_processes(a.ray_processes, a.workers)
        for r in res["processes"]:
            print(f"{r['name']:<28} start-up {r['startup_cpu_s']:5.2f} CPU s   idle {r['idle_cpu_s']:5.2f} CPU s")
        print(f"Ray: init {res['init_s']} s, close {res['close_s']} s; its processes used {res['startup_cpu_s']} CPU s "
              f"to start (this driver {res['driver_startup_cpu_s']} more) and {res['idle_cores']} cores idle",
              flush=True)
        res = {"command": "python benchmarks/sweep_overhead.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               **res, "provenance": provenance("ray")}
        a.results.mkdir(parents=True, exist_ok=True)
        atomic_write_json(a.results / "sweep_overhead_ray_processes.json", res)
        return res
    if a.quick:
        a.runs, a.episodes = 2, 2
    executors = [e.strip() for e in a.executors.split(",") if e.strip()]
    for e in executors:
        if e not in ("ray", "local"):
            p.error(f"--executors: {e!r} is not ray or local")
    with tempfile.TemporaryDirectory(prefix="sweep_overhead_") as tmp:
        # the faster of two: the first launch also pays for a cold file cache (10.1 s against 8.2-8.6 s for the
        # sweep's own children when it was timed once), which would flatter every ratio
        alone = min((one_run(a.episodes, Path(tmp) / f"alone{i}") for i in range(1 if a.quick else 2)),
                    key=lambda r: r["wall_s"])
        print(f"one run alone: {alone['wall_s']} s (training {alone['train_wall_s']} s)", flush=True)
        ideal = math.ceil(a.runs / a.workers) * alone["wall_s"]
        out = {"command": "python benchmarks/sweep_overhead.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "quick": a.quick, "runs": a.runs, "workers": a.workers, "episodes": a.episodes,
               "run": f"recede train pets --env {ENV} " + " ".join(flags(a.episodes)), "alone": alone,
               "ideal_s": round(ideal, 2), "targets": {"ratio": 2.2, "overhead_s": 10.0}, "executors": {}}
        for e in executors:
            res = sweep(e, a.runs, a.workers, a.episodes, Path(tmp) / e)
            res["ratio"] = round(res["wall_s"] / alone["wall_s"], 3)
            res["overhead_s"] = round(res["wall_s"] - ideal, 2)
            res["meets_targets"] = bool(res["ratio"] <= 2.2 and res["overhead_s"] <= 10.0)
            out["executors"][e] = res
            print(f"{e}: {a.runs} runs on {a.workers} workers in {res['wall_s']} s = {res['ratio']}x one run; "
                  f"overhead {res['overhead_s']} s over the ideal {ideal:.1f} s ({res['overhead_vs_children_s']} s "
                  f"beyond the children's own walls; executor start-up {res['startup_s']} s)", flush=True)
    out["provenance"] = provenance("ray")
    a.results.mkdir(parents=True, exist_ok=True)
    path = a.results / f"sweep_overhead{'_quick' if a.quick else ''}.json"
    atomic_write_json(path, out)
    print(f"-> {path}")
    return out


if __name__ == "__main__":
    main()
