"""The speed a user gets through the public API with its defaults: ``MPC.act`` per control step, eager and
compiled, float32 and bfloat16, against pytorch-mppi's ``command`` on the same workloads, interleaved.

    /work/bench-venv/bin/python benchmarks/default_path_speed.py [--calls 40]

Workloads (``_peers.workloads()``, as ``planner_speed.py``): B, the exact Pendulum (1 000 samples, H 20, MPPI one
iteration, noise std 1, temperature 1); A, a 4×200 MLP model (500 samples, H 30, MPPI 5 iterations, noise 0.5).
recede runs as a user writes it: ``MPC(FunctionModel(step, reward), MPPI(...), discount=1.0).act(obs)``, so the
loop's own bookkeeping is timed too. Each timed call is one control step; libraries are called in a freshly
shuffled order every round (one process), and the headline is the median of per-round paired ratios. The first
call of each entry is timed apart (``first_call_ms``: the one-off ``torch.compile`` cost for compiled entries).
Writes ``results/default_path_speed.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _peers  # noqa: E402
from _provenance import provenance  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


class _RecedeMPC:
    """``MPC.act`` through the public API, defaults except the workload's budget."""

    def __init__(self, wl: _peers.Workload, *, compile: bool, precision: str) -> None:
        import recede

        model = recede.FunctionModel(step=wl.step, reward=wl.reward)
        planner = recede.MPPI(horizon=wl.horizon, samples=wl.samples, iterations=wl.mppi_iterations,
                              noise_std=wl.noise_std, temperature=wl.temperature, action_low=list(wl.low),
                              action_high=list(wl.high), seed=0)
        self.mpc = recede.MPC(model, planner, discount=1.0, terminal_value=False, compile=compile,
                              precision=precision)

    def step(self, obs: np.ndarray) -> np.ndarray:
        return self.mpc.act(obs)


class _PytorchMPPI:
    def __init__(self, wl: _peers.Workload) -> None:
        self.adapter = _peers.PytorchMPPIAdapter(wl)

    def step(self, obs: np.ndarray) -> np.ndarray:
        return self.adapter.step(torch.as_tensor(obs).reshape(1, -1)).numpy()[0]


def _entries(wl: _peers.Workload, name: str) -> dict:
    out = {"recede MPC.act (eager, float32: the default)": lambda: _RecedeMPC(wl, compile=False, precision="float32"),
           "recede MPC.act (compiled)": lambda: _RecedeMPC(wl, compile=True, precision="float32"),
           "pytorch-mppi command": lambda: _PytorchMPPI(wl)}
    if name == "A":
        out["recede MPC.act (eager, bfloat16)"] = lambda: _RecedeMPC(wl, compile=False, precision="bfloat16")
        out["recede MPC.act (compiled, bfloat16)"] = lambda: _RecedeMPC(wl, compile=True, precision="bfloat16")
    return out


def measure(name: str, calls: int, warmup: int, seed: int) -> dict:
    wl = _peers.workloads()[name]
    obs = wl.start[0].numpy().astype(np.float32)
    made = {k: f() for k, f in _entries(wl, name).items()}
    first = {}
    for k, e in made.items():
        t0 = time.perf_counter()
        e.step(obs)
        first[k] = 1000 * (time.perf_counter() - t0)
        for _ in range(warmup):
            e.step(obs)
    times: dict[str, list[float]] = {k: [] for k in made}
    rng = random.Random(seed)
    for _ in range(calls):
        order = list(made)
        rng.shuffle(order)
        for k in order:
            t0 = time.perf_counter()
            made[k].step(obs)
            times[k].append(1000 * (time.perf_counter() - t0))
    peer = "pytorch-mppi command"
    rows = {}
    for k, ts in times.items():
        paired = [p / t for p, t in zip(times[peer], ts, strict=True)]
        rows[k] = {"median_ms": float(np.median(ts)), "q25_ms": float(np.percentile(ts, 25)),
                   "q75_ms": float(np.percentile(ts, 75)), "first_call_ms": first[k],
                   "pytorch_mppi_over_this_paired_median": float(np.median(paired)), "times_ms": ts}
    return {"workload": wl.description, "entries": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workloads", nargs="+", default=["B", "A"])
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    res = {"settings": vars(a), "provenance": provenance("pytorch-mppi"), "results": {}}
    for name in a.workloads:
        res["results"][name] = measure(name, a.calls, a.warmup, seed=0)
        print(json.dumps({name: {k: round(v["median_ms"], 2) for k, v in res["results"][name]["entries"].items()}}),
              flush=True)
    res["provenance"]["machine"]["loadavg_at_end"] = list(__import__("os").getloadavg())
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "default_path_speed.json").write_text(json.dumps(res, indent=1) + "\n")
    lines = ["# The default path's speed: `MPC.act` vs pytorch-mppi (issue 14 §5)", "",
             f"{a.calls} interleaved calls per entry after {a.warmup} warm-up calls, torch threads {a.threads}; "
             f"load average at the end {res['provenance']['machine']['loadavg_at_end']}. Ratio > 1: recede faster "
             "(median of per-call paired ratios).", ""]
    for name, r in res["results"].items():
        lines += [f"## {name}: {r['workload']}", "",
                  "| entry | median ms (IQR) | first call ms | pytorch-mppi ÷ this |", "|---|---:|---:|---:|"]
        for k, v in sorted(r["entries"].items(), key=lambda kv: kv[1]["median_ms"]):
            lines.append(f"| {k} | {v['median_ms']:.2f} ({v['q25_ms']:.2f}–{v['q75_ms']:.2f}) | "
                         f"{v['first_call_ms']:.0f} | {v['pytorch_mppi_over_this_paired_median']:.2f}× |")
        lines.append("")
    (RESULTS / "default_path_speed.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
