"""Why recede's recipes default to one torch thread: training throughput at 1 and 2 threads, quiet and with
one other busy process on this 2-core machine.

    python benchmarks/threads_under_load.py [--seconds 30] [--recipe muzero|tdmpc2|pets]

Each cell is one training run of the recipe's default preset for a fixed wall time (the recipes' own
``max_minutes`` stop for MuZero; a deadline between episodes otherwise), reporting env steps and updates done.
The "loaded" cells run while a second process spins on the CPU (pure Python, one core's worth of work), as a
user's other job would. Writes ``results/threads_under_load.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _spin(stop: mp.Event) -> None:
    x = 0
    while not stop.is_set():
        for i in range(100_000):
            x += i * i


def _train(recipe: str, seconds: float, threads: int) -> dict:
    import torch

    torch.set_num_threads(threads)
    start = time.perf_counter()
    # every run stays in memory (no run directory)
    if recipe == "muzero":
        from recede.algos import MuZero, muzero_preset

        agent = MuZero(config=muzero_preset("tictactoe", "default", env_steps=10**9, max_minutes=seconds / 60,
                                            report_every=10**9, eval_games=1))
        agent.train()
        return {"env_steps": agent.env_steps, "updates": agent.updates, "wall_s": time.perf_counter() - start}
    if recipe == "tdmpc2":
        from recede.algos import TDMPC2, tdmpc2_preset

        agent = TDMPC2(config=tdmpc2_preset("dmc:cartpole-balance", "small", seed_steps=200,
                                            final_eval_episodes=0), run_dir=None)
    else:
        from recede.algos import PETS, pets_preset

        agent = PETS(config=pets_preset("cartpole-balance", "default"))
    done = 0
    while time.perf_counter() - start < seconds:
        done += 1
        if recipe == "tdmpc2":
            agent.learn(agent.env_steps + agent.episode_limit * agent.action_repeat)
        else:
            agent.learn(done + 1)
    updates = getattr(agent, "updates", None)
    return {"env_steps": agent.env_steps, "updates": updates, "wall_s": time.perf_counter() - start}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--recipe", choices=["muzero", "tdmpc2", "pets"], default="muzero")
    a = ap.parse_args()
    cells = []
    for loaded in (False, True):
        for threads in (1, 2):
            stop = mp.Event()
            spinner = mp.Process(target=_spin, args=(stop,), daemon=True) if loaded else None
            if spinner is not None:
                spinner.start()
                time.sleep(1.0)
            try:
                res = _train(a.recipe, a.seconds, threads)
            finally:
                if spinner is not None:
                    stop.set()
                    spinner.join(5)
            cell = {"loaded": loaded, "threads": threads, **res}
            cells.append(cell)
            print(json.dumps(cell), flush=True)
    out = {"recipe": a.recipe, "seconds": a.seconds, "cells": cells, "provenance": provenance()}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"threads_under_load_{a.recipe}.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [f"# Training throughput at 1 and 2 torch threads, quiet and loaded ({a.recipe}, {a.seconds:.0f} s)", "",
             "| machine | threads | env steps | updates | wall s |", "|---|---:|---:|---:|---:|"]
    for c in cells:
        lines.append(f"| {'one other busy process' if c['loaded'] else 'quiet'} | {c['threads']} | {c['env_steps']} | "
                     f"{c['updates']} | {c['wall_s']:.1f} |")
    (RESULTS / f"threads_under_load_{a.recipe}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
