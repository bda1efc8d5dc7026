"""What one TD-MPC2 agent step costs on this CPU: the MPPI plan of one action and one update, eager vs compiled.

    python benchmarks/tdmpc2_step_speed.py [--env dmc:reacher-easy] [--rounds 12] [--calls 4] [--threads 1]

A training step of ``recede train tdmpc2`` is one planned action (MPPI 512 samples × 6 iterations, H 3, 24 prior
samples, γ^H·Q) and one update (batch 256 × H 3); this times both for the ``small`` preset, as
``TDMPC2Config(compile=False)`` (the default) and ``compile=True`` (``torch.compile`` of the planning rollout and
of the losses). One process holds both agents with the same weights and the same replay (seed episodes,
then a few updates so that the heads are not all zero); each round times ``--calls`` calls of every
entry in a freshly shuffled order, so that the machine's drift hits both alike, and the headline is the median of
the per-round paired ratios. The first calls of the compiled agent are timed apart (the one-off compile).
``--threads 1`` is how the benchmark runs train (one process a core). Writes ``results/tdmpc2_step_speed.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="dmc:reacher-easy")
    p.add_argument("--rounds", type=int, default=12)
    p.add_argument("--calls", type=int, default=4, help="timed calls of each entry per round")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--warmup-updates", type=int, default=20)
    p.add_argument("--out", default=str(RESULTS / "tdmpc2_step_speed"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    from recede.algos import TDMPC2

    eager = TDMPC2(args.env, preset="small", tensorboard=False)
    # seed episodes only (a replay to sample from): stopping short of seed_steps skips the pretraining updates
    eager.learn((eager.seed_steps - eager.episode_limit) * eager.action_repeat)
    for _ in range(args.warmup_updates):
        eager.update()
    compiled = TDMPC2(args.env, preset="small", tensorboard=False, compile=True)
    compiled.buffer = eager.buffer
    compiled.model.load_state_dict(eager.model.state_dict())
    obs, _ = eager.make_env().reset(seed=0)

    first_ms = {}
    for kind, call in (("act", lambda: compiled.act(obs)), ("update", compiled.update)):
        t = time.perf_counter()
        call()
        first_ms[kind] = 1000 * (time.perf_counter() - t)
    entries = {f"{kind} ({name})": (lambda a=agent, k=kind: a.act(obs) if k == "act" else a.update())
               for kind in ("act", "update") for name, agent in (("eager", eager), ("compiled", compiled))}
    for call in entries.values():  # warm-up (the compiled agent's shapes are all seen by now)
        call()
    times = {k: [] for k in entries}
    rng = random.Random(0)
    for _ in range(args.rounds):
        order = list(entries)
        rng.shuffle(order)
        for k in order:
            for _ in range(args.calls):
                t = time.perf_counter()
                entries[k]()
                times[k].append(1000 * (time.perf_counter() - t))

    rows = {k: {"median_ms": float(np.median(v)), "q25_ms": float(np.quantile(v, 0.25)),
                "q75_ms": float(np.quantile(v, 0.75))} for k, v in times.items()}
    ratios = {}
    for kind in ("act", "update"):
        e, c = np.array(times[f"{kind} (eager)"]), np.array(times[f"{kind} (compiled)"])
        per_round = [np.median(e[i:i + args.calls]) / np.median(c[i:i + args.calls])
                     for i in range(0, len(e), args.calls)]
        ratios[kind] = {"paired_median": float(np.median(per_round)), "min": float(np.min(per_round)),
                        "max": float(np.max(per_round))}
    step_e = rows["act (eager)"]["median_ms"] + rows["update (eager)"]["median_ms"]
    step_c = rows["act (compiled)"]["median_ms"] + rows["update (compiled)"]["median_ms"]
    out = {"env": args.env, "preset": "small", "threads": args.threads, "rounds": args.rounds, "calls": args.calls,
           "rows": rows, "eager_over_compiled": ratios, "first_call_ms_compiled": first_ms,
           "agent_step_ms": {"eager": step_e, "compiled": step_c}, "load_avg_end": list(os.getloadavg()),
           "provenance": provenance()}
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(path.with_suffix(".json"))
    lines = [f"# TD-MPC2 agent step on this CPU ({args.env}, small preset, {args.threads} thread(s))", "",
             f"{args.rounds} rounds × {args.calls} calls per entry, shuffled each round; one process, the same "
             f"weights and replay; load average at the end {[round(x, 2) for x in out['load_avg_end']]}; "
             f"{out['provenance']['machine']['cpu']}.", "",
             "| entry | median ms (IQR) |", "|---|---:|"]
    lines += [f"| {k} | {r['median_ms']:.1f} ({r['q25_ms']:.1f}–{r['q75_ms']:.1f}) |" for k, r in rows.items()]
    lines += ["", "| | eager ÷ compiled (median of per-round ratios, min–max) |", "|---|---:|"]
    lines += [f"| {k} | {r['paired_median']:.2f}× ({r['min']:.2f}–{r['max']:.2f}) |" for k, r in ratios.items()]
    lines += ["", f"An agent step (act + update): eager {step_e:.0f} ms, compiled {step_c:.0f} ms. The compiled "
              f"agent's first act took {first_ms['act']:.0f} ms and its first update {first_ms['update']:.0f} ms "
              "(the compile)."]
    md = path.with_suffix(".md.tmp")
    md.write_text("\n".join(lines) + "\n")
    md.replace(path.with_suffix(".md"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
