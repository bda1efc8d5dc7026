"""Side-by-side planner speed (ms per planning step) of recede against its peers, plus Pendulum closed loop.

    python benchmarks/planner_speed.py                 # full run: speed (A, B, B64) + closed loop
    python benchmarks/planner_speed.py --quick         # smoke run: few calls, 1 seed, short closed loop
    python benchmarks/planner_speed.py --only recede --only torchrl --workloads B,B64
    python benchmarks/planner_speed.py --no-speed      # closed loop only

Run it in the benchmark venv built by ``benchmarks/setup_peers.sh`` (recede, pytorch-mppi, torchrl and
mbrl-lib in one interpreter), on a quiet machine. Workloads and peer adapters are in ``_peers.py``.

Timing: ``torch.set_num_threads(2)``; every entry is warmed up (recede's ``torch.compile`` included),
then each round calls every entry once, in a freshly shuffled order, so that the machine's drift
hits all libraries alike. Reported: median ms per planning step (a step is the whole iteration budget)
with its quartiles, and per-pair ratios both as a ratio of medians and as the median of the per-round
paired ratios (the drift-robust one). Claim a win only with a margin.

Closed loop: 200 steps of gymnasium's Pendulum-v1 from hanging down (theta = pi, thetadot = 0), each
planner at workload B's budget, warm-started by its own shifting where it has one; the return is the
environment's. recede is also run with a terminal value V(s_H) from value iteration
(``pendulum_value.py``) at horizon 20 and 5 (and at 5 without it, for reference).

Writes ``benchmarks/results/planner_speed.json`` and ``planner_speed.md`` (``planner_speed_quick.*`` for
``--quick`` or ``--only`` runs, so that a smoke run never overwrites the full results).
"""

from __future__ import annotations

import argparse
import gc
import importlib.metadata as md
import json
import math
import os
import platform
import random
import re
import statistics
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _peers  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

RESULTS = HERE / "results"

# entries per workload: (key, kwargs for the factory)
SPEED_ENTRIES = {
    "A": ["recede:CEM", "recede:CEM(eager)", "recede:ICEM", "recede:MPPI", "recede:MPPI(eager)",
          "pytorch-mppi:MPPI", "torchrl:CEM", "torchrl:MPPI", "torchrl:MPPI(+baseline)",
          "mbrl:CEM", "mbrl:CEM(clipped_normal)", "mbrl:MPPI"],
}
SPEED_ENTRIES["B"] = list(SPEED_ENTRIES["A"])
SPEED_ENTRIES["B64"] = list(SPEED_ENTRIES["A"])

CLOSED_LOOP_PEERS = ["pytorch-mppi:MPPI", "torchrl:CEM", "torchrl:MPPI", "torchrl:MPPI(+baseline)",
                     "mbrl:CEM", "mbrl:CEM(clipped_normal)", "mbrl:MPPI"]
# recede variants: (label, algo, horizon, use terminal value)
CLOSED_LOOP_RECEDE = [
    (f"recede:{algo}" + (f" H{h}" if h != 20 or v else "") + (" +V" if v else ""), algo, h, v, {})
    for algo in ("CEM", "ICEM", "MPPI") for (h, v) in ((20, False), (20, True), (5, False), (5, True))
] + [
    # without a warm start (torchrl's behaviour): a myopic planner then does not commit to an old plan
    ("recede:CEM (fresh start)", "CEM", 20, False, {"warm_start": False}),
    ("recede:ICEM (fresh start)", "ICEM", 20, False, {"warm_start": False}),
    ("recede:CEM H20 +V (fresh start)", "CEM", 20, True, {"warm_start": False}),
    ("recede:ICEM H20 +V (fresh start)", "ICEM", 20, True, {"warm_start": False}),
    ("recede:MPPI H20 +V (fresh start)", "MPPI", 20, True, {"warm_start": False}),
    # iCEM with a third of the samples
    ("recede:ICEM 333 samples", "ICEM", 20, False, {"samples": 333}),
    ("recede:ICEM 333 samples (fresh start)", "ICEM", 20, False, {"samples": 333, "warm_start": False}),
    ("recede:ICEM 333 samples H5 +V", "ICEM", 5, True, {"samples": 333}),
]


# ------------------------------------------------------------------------------------------ helpers
def _lib(key: str) -> str:
    return key.split(":", 1)[0]


def _algo_family(key: str) -> str:
    algo = key.split(":", 1)[1]
    return "MPPI" if algo.startswith("MPPI") else "CEM" if "CEM" in algo else algo


def _selected(key: str, only: list[str]) -> bool:
    return not only or any(o == key or o == _lib(key) for o in only)


def machine_info() -> dict:
    info = {"platform": platform.platform(), "python": platform.python_version(),
            "os_cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads()}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            k, _, v = line.partition(":")
            if k.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket", "Socket(s)",
                             "CPU max MHz", "Architecture"):
                info["lscpu " + k.strip()] = v.strip()
    except (OSError, subprocess.SubprocessError) as e:
        info["lscpu"] = f"unavailable: {e}"
    try:
        info["nproc"] = int(subprocess.run(["nproc"], capture_output=True, text=True, timeout=10).stdout)
    except (OSError, ValueError, subprocess.SubprocessError):
        pass
    try:
        info["loadavg_at_start"] = os.getloadavg()
    except OSError:
        pass
    return info


def versions() -> dict:
    out = {"torch": torch.__version__}
    for dist in ("recede", "pytorch-mppi", "torchrl", "tensordict", "mbrl", "gymnasium", "numpy",
                 "hydra-core", "omegaconf"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    return out


def _build(key: str, wl, seed: int = 0, **kw):
    return _peers.registry()[key](wl, seed=seed, **kw)


# -------------------------------------------------------------------------------------------- speed
def run_speed(wl_name: str, keys: list[str], *, calls: int, warmup: int, seed: int, log) -> dict:
    wl = _peers.workloads()[wl_name]
    states = wl.start
    adapters, errors = {}, {}
    for key in keys:
        try:
            t0 = time.perf_counter()
            ad = _build(key, wl, seed=seed)
            ad.reset()
            first = None
            for i in range(warmup):
                t1 = time.perf_counter()
                ad.step(states)
                if i == 0:
                    first = time.perf_counter() - t1
            adapters[key] = ad
            log(f"  [{wl_name}] {key}: built + {warmup} warm-up calls in {time.perf_counter() - t0:.1f} s "
                f"(first call {first * 1e3 if first is not None else float('nan'):.0f} ms)")
        except Exception as e:  # a peer that fails is reported, not fatal  # noqa: BLE001
            errors[key] = f"{type(e).__name__}: {e}"
            log(f"  [{wl_name}] {key}: FAILED {errors[key]}")
            traceback.print_exc()
    times = {k: [] for k in adapters}
    nonfinite = {k: 0 for k in adapters}
    rng = random.Random(seed)
    order = list(adapters)
    for _ in range(calls):
        rng.shuffle(order)
        for key in order:
            gc.collect()
            gc.disable()
            try:
                t0 = time.perf_counter()
                a = adapters[key].step(states)
                dt = time.perf_counter() - t0
            finally:
                gc.enable()
            times[key].append(dt * 1e3)
            if not bool(torch.isfinite(a).all()):
                nonfinite[key] += 1
    res = {}
    for key, ts in times.items():
        q = np.quantile(ts, [0.25, 0.5, 0.75])
        res[key] = {"median_ms": float(q[1]), "q25_ms": float(q[0]), "q75_ms": float(q[2]), "calls": len(ts),
                    "nonfinite_calls": nonfinite[key], "batched": adapters[key].batched, "times_ms": ts}
    ratios = {}
    for a in times:
        for b in times:
            if a == b:
                continue
            paired = statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))
            ratios[f"{a} / {b}"] = {"paired_median": paired,
                                     "of_medians": res[a]["median_ms"] / res[b]["median_ms"]}
    return {"workload": wl.description, "batch": wl.batch, "entries": res, "ratios": ratios, "errors": errors}


# -------------------------------------------------------------------------------------- closed loop
def closed_loop_episode(adapter, *, steps: int, seed: int) -> dict:
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    env.reset(seed=seed)
    env.unwrapped.state = np.array([math.pi, 0.0])
    adapter.reset()
    total, nonfinite, t0 = 0.0, 0, time.perf_counter()
    for _ in range(steps):
        s = torch.tensor(np.asarray(env.unwrapped.state), dtype=torch.float32).reshape(1, 2)
        a = adapter.step(s)
        if not bool(torch.isfinite(a).all()):
            nonfinite += 1
        _, r, _, _, _ = env.step(a.reshape(-1).double().numpy())
        total += float(r)
    env.close()
    return {"return": total, "nonfinite_actions": nonfinite, "seconds": time.perf_counter() - t0}


def run_closed_loop(only: list[str], *, seeds: int, steps: int, log) -> dict:
    wl = _peers.workloads()["B"]
    out = {"steps": steps, "seeds": seeds, "start": "theta = pi, thetadot = 0", "budget": wl.description,
           "entries": {}, "errors": {}}
    jobs = [(k, k, {}) for k in CLOSED_LOOP_PEERS if _selected(k, only)]
    V = None
    if _selected("recede:CEM", only):
        import pendulum_value

        V = pendulum_value.pendulum_value()
        out["value_iteration"] = {k: v for k, v in V.info.items() if k != "history"}
        for label, algo, h, use_v, extra in CLOSED_LOOP_RECEDE:
            # eager: a closed-loop return does not depend on compile, and a fresh compiled Objective per
            # (variant, seed) would run into torch.compile's recompile limit
            jobs.append((label, f"recede:{algo}", {"horizon": h, "terminal_value": V if use_v else None,
                                                   "compile": False, **extra}))
    for label, key, kw in jobs:
        runs = []
        try:
            for seed in range(seeds):
                ad = _build(key, wl, seed=seed, **kw)
                runs.append(closed_loop_episode(ad, steps=steps, seed=seed))
        except Exception as e:  # noqa: BLE001
            out["errors"][label] = f"{type(e).__name__}: {e}"
            log(f"  closed loop {label}: FAILED {out['errors'][label]}")
            traceback.print_exc()
            continue
        rets = [r["return"] for r in runs]
        finite = [x for x in rets if math.isfinite(x)]
        out["entries"][label] = {
            "returns": rets, "mean": statistics.fmean(rets) if len(finite) == len(rets) else float("nan"),
            "std": statistics.pstdev(rets) if len(finite) == len(rets) else float("nan"),
            "nonfinite_actions": sum(r["nonfinite_actions"] for r in runs),
            "seconds": sum(r["seconds"] for r in runs),
            "horizon": kw.get("horizon", wl.horizon), "terminal_value": kw.get("terminal_value") is not None}
        log(f"  closed loop {label}: returns {[round(x, 1) for x in rets]} "
            f"({out['entries'][label]['seconds']:.0f} s)")
    return out


# --------------------------------------------------------------------------------------------- report
def markdown(results: dict) -> str:
    L = ["# Planner speed: recede vs peers", ""]
    m = results["machine"]
    L.append(f"Machine: {m.get('lscpu Model name', '?')}, {m.get('nproc', m.get('os_cpu_count'))} cores visible, "
             f"torch threads {results['settings']['threads']}. Versions: "
             + ", ".join(f"{k} {v}" for k, v in results["versions"].items() if v) + ".")
    L.append(f"Settings: {results['settings']['calls']} timed calls per entry after "
             f"{results['settings']['warmup']} warm-up calls, libraries interleaved call by call in shuffled order"
             + (" (QUICK smoke run: numbers are not measurements)" if results["settings"]["quick"] else "") + ".")
    L.append("")
    for wl_name, sp in results.get("speed", {}).items():
        L.append(f"## Workload {wl_name}: {sp['workload']}")
        L.append("")
        recede_keys = [k for k in sp["entries"] if _lib(k) == "recede"]
        L.append("| library:planner | median ms | IQR ms | non-finite calls | batched | "
                 "× recede (same family, paired median) |")
        L.append("|---|---:|---:|---:|---|---|")
        for key, e in sorted(sp["entries"].items(), key=lambda kv: kv[1]["median_ms"]):
            fam = [r for r in recede_keys if _algo_family(r) == _algo_family(key) and r != key]
            rat = "; ".join(f"{sp['ratios'][f'{key} / {r}']['paired_median']:.2f}× {r}" for r in fam) or "—"
            L.append(f"| {key} | {e['median_ms']:.2f} | {e['q25_ms']:.2f}–{e['q75_ms']:.2f} | "
                     f"{e['nonfinite_calls']}/{e['calls']} | {'yes' if e['batched'] else 'loops over B'} | {rat} |")
        for key, err in sp.get("errors", {}).items():
            L.append(f"| {key} | failed: {err} | | | | |")
        L.append("")
    cl = results.get("closed_loop")
    if cl:
        L.append(f"## Closed loop: Pendulum-v1, {cl['steps']} steps from hanging down, {cl['seeds']} seed(s)")
        L.append("")
        L.append(f"Budget: {cl['budget']}.")
        vi = cl.get("value_iteration")
        if vi:
            L.append(f"Value iteration ({vi['grid']}, gamma {vi['gamma']}, {vi['iterations']} backups): "
                     f"optimal 200-step return from hanging down ≈ {vi['V200_hanging']:.1f} (grid estimate); "
                     f"greedy policy on V, exact dynamics: {vi.get('greedy_200_step_return', float('nan')):.1f}.")
        L.append("")
        L.append("| planner | horizon | terminal V | mean return | returns per seed | non-finite actions |")
        L.append("|---|---:|---|---:|---|---:|")
        for label, e in cl["entries"].items():
            L.append(f"| {label} | {e['horizon']} | {'yes' if e['terminal_value'] else 'no'} | {e['mean']:.1f} | "
                     + ", ".join(f"{x:.1f}" for x in e["returns"]) + f" | {e['nonfinite_actions']} |")
        for label, err in cl.get("errors", {}).items():
            L.append(f"| {label} | | | failed: {err} | | |")
        L.append("")
    L.append("## Notes on the peers")
    L.append("")
    for lib, note in results["notes"].items():
        # the adapter docstring: a title line, then "* " items that may wrap over several lines
        head, *items = re.split(r"\n\s*\* ", (note or "").strip())
        L.append(f"- **{lib}**: {' '.join(head.split())}")
        L.extend(f"  - {' '.join(item.split())}" for item in items)
    L.append("")
    return "\n".join(L)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Side-by-side planner speed and Pendulum closed loop.")
    p.add_argument("--quick", action="store_true", help="smoke run: 3 calls, 2 warm-up, 1 seed, 20-step loop")
    p.add_argument("--only", action="append", default=[],
                   help="library (recede, pytorch-mppi, torchrl, mbrl) or lib:planner key; repeatable, "
                        "comma-separated allowed")
    p.add_argument("--workloads", default="A,B,B64", help="comma-separated subset of A,B,B64")
    p.add_argument("--calls", type=int, default=None, help="timed calls per entry (default 25, quick 3)")
    p.add_argument("--warmup", type=int, default=None, help="warm-up calls per entry (default 3, quick 2)")
    p.add_argument("--seeds", type=int, default=None, help="closed-loop seeds (default 3, quick 1)")
    p.add_argument("--steps", type=int, default=None, help="closed-loop steps (default 200, quick 20)")
    p.add_argument("--no-speed", action="store_true", help="skip the speed part")
    p.add_argument("--no-closed-loop", action="store_true", help="skip the closed-loop part")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=None, help="output stem under benchmarks/results/")
    a = p.parse_args(argv)
    only = [o for x in a.only for o in x.split(",") if o]
    calls = a.calls or (3 if a.quick else 25)
    warmup = a.warmup or (2 if a.quick else 3)  # recede's ICEM compiles new shapes on its 2nd call
    seeds = a.seeds or (1 if a.quick else 3)
    steps = a.steps or (20 if a.quick else 200)
    torch.set_num_threads(a.threads)
    stem = a.out or ("planner_speed_quick" if (a.quick or only) else "planner_speed")

    def log(msg):
        print(msg, flush=True)

    try:
        import recede  # noqa: F401
        have_recede = True
    except ImportError as e:
        have_recede = False
        log(f"recede not importable ({e}); running the peers only")

    results = {"machine": machine_info(), "versions": versions(),
               "provenance": provenance("pytorch-mppi", "torchrl", "tensordict", "mbrl"),
               "settings": {"calls": calls, "warmup": warmup, "threads": a.threads, "quick": a.quick,
                            "only": only, "seeds": seeds, "steps": steps},
               "notes": dict(_peers.NOTES), "speed": {}}
    if not a.no_speed:
        for wl_name in [w for w in a.workloads.split(",") if w]:
            keys = [k for k in SPEED_ENTRIES[wl_name] if _selected(k, only) and (have_recede or _lib(k) != "recede")]
            log(f"workload {wl_name}: {len(keys)} entries, {calls} calls each")
            results["speed"][wl_name] = run_speed(wl_name, keys, calls=calls, warmup=warmup, seed=0, log=log)
            for key, e in sorted(results["speed"][wl_name]["entries"].items(), key=lambda kv: kv[1]["median_ms"]):
                log(f"    {key:28s} {e['median_ms']:9.2f} ms  (nonfinite {e['nonfinite_calls']}/{e['calls']})")
    if not a.no_closed_loop:
        cl_only = only if have_recede else (only or ["pytorch-mppi", "torchrl", "mbrl"])
        # quality, not timing: one thread keeps a busy 2-core machine from stalling OpenMP's spin-waits
        torch.set_num_threads(1)
        log(f"closed loop: {steps} steps, {seeds} seed(s), 1 thread")
        results["closed_loop"] = run_closed_loop(cl_only, seeds=seeds, steps=steps, log=log)
        results["closed_loop"]["threads"] = 1
        torch.set_num_threads(a.threads)
    results["machine"]["loadavg_at_end"] = os.getloadavg()
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(results, indent=1, default=str))
    (RESULTS / f"{stem}.md").write_text(markdown(results))
    log(f"wrote {RESULTS / (stem + '.json')} and {RESULTS / (stem + '.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
