"""MuZero on tic-tac-toe (vs the perfect minimax player), Connect Four (vs a depth-4 alpha-beta player) and
CartPole-v1; writes results/muzero.{json,md}.

Targets (issue 4): tic-tac-toe loses 0 of 100 games against perfect minimax as first and as second
player after <= 30 minutes of training on 2 cores; CartPole-v1 mean return >= 475 over 10 evaluation
episodes within 30k environment steps. Wall time, env steps and seeds are recorded beside each figure.

    python benchmarks/muzero.py --env tictactoe --seeds 0
    python benchmarks/muzero.py --env CartPole-v1 --seeds 0 1 2
    python benchmarks/muzero.py --env connect4 --seeds 0   # no target: issue 4's "if time allows"

Each run trains for its preset's env-step budget (so its result does not depend on how busy the machine is);
``--minutes`` adds a wall-time safety stop, and a run it cuts short is marked ``stopped_by``. The seeds train as a
``recede sweep`` (``recede.sweep``): each is ``recede train muzero --env ENV --preset default --seed N`` in a run
directory of its own (``--out`` keeps them; ``--workers 2`` trains two at once), and each trained agent is then
loaded from its directory and evaluated here.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402
from _sweep import add_sweep_options, check_done, train_sweep  # noqa: E402

from recede.algos.muzero import evaluate_returns, play_vs_expert

RESULTS = Path(__file__).parent / "results"
PUBLISHED = {"tictactoe": "LightZero MuZero vs its bot: ~0.8-0.9 win+draw rate at ~25k env steps",
             "CartPole-v1": "LightZero / EfficientZero: ~500 within ~20-40k env steps",
             "connect4": "no published figure against this opponent (depth-4 alpha-beta, recede's own)"}
BOARDS = ("tictactoe", "connect4")


def train_seeds(env: str, seeds: list[int], minutes: float | None, out: Path | None, threads: int,
                env_steps: int | None, *, preset: str = "default", workers: int = 1,
                executor: str = "local") -> list[dict]:
    """Train every seed through ``recede sweep``'s library (each run is ``recede train muzero --env ENV --preset
    PRESET --seed N ...`` in a run directory of its own), then evaluate each trained agent as this benchmark always
    has: 100 games per side against the expert (seeds 1000 + seed, 2000 + seed), or 10 episodes (seed 10 000 +
    seed). ``out``: keep the sweep (its run directories) there; an existing sweep there is resumed."""
    from recede.algos import load_agent

    flags = ["--preset", preset, "--no-tensorboard"]
    if minutes is not None:
        flags += ["--minutes", f"{minutes:g}"]
    if env_steps is not None:
        flags += ["--env-steps", str(env_steps)]
    with tempfile.TemporaryDirectory(prefix="muzero_bench_") as tmp:
        where = out if out is not None else Path(tmp) / "sweep"
        result = train_sweep("muzero", env, seeds, flags, where, threads=threads, workers=workers, executor=executor)
        check_done(result)
        torch.set_num_threads(threads)
        records = []
        for seed, r in zip(seeds, result.runs, strict=True):
            agent = load_agent(r.run_dir)
            row = r.result
            rec = {"env": env, "seed": seed, "env_steps": agent.env_steps, "updates": agent.updates,
                   "games": agent.games, "train_wall_s": round(float(row["wall_s"]), 1), "threads": threads,
                   "config": agent.config.to_dict(), "stopped_by": row.get("stopped_by"),
                   "run_dir": None if out is None else r.run_dir}
            if env in BOARDS:
                first = play_vs_expert(agent, 100, agent_first=True, seed=1000 + seed)
                second = play_vs_expert(agent, 100, agent_first=False, seed=2000 + seed)
                met = first["losses"] == 0 and second["losses"] == 0 and rec["train_wall_s"] <= 1800
                rec.update(first=first, second=second, target_met=bool(met) if env == "tictactoe" else None)
            else:
                rets = evaluate_returns(agent, 10, seed=10_000 + seed)
                rec.update(eval_returns=rets, eval_mean=float(np.mean(rets)),
                           target_met=bool(np.mean(rets) >= 475 and agent.env_steps <= 30_000))
            records.append(rec)
    return records


def write(records: list[dict]) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / "muzero.json"
    old = json.loads(path.read_text()) if path.is_file() else {"runs": []}
    keep = [r for r in old.get("runs", []) if (r["env"], r["seed"]) not in {(x["env"], x["seed"]) for x in records}]
    stamp = provenance()
    runs = keep + [{"provenance": stamp, **r} for r in records]
    path.write_text(json.dumps({"machine": "2 shared CPU cores", "runs": runs}, indent=1) + "\n")
    lines = ["# MuZero (recede)", "", "| env | seed | env steps | updates | train wall (s) | result | target met | "
             "published |", "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        if r["env"] in BOARDS:
            who = "minimax" if r["env"] == "tictactoe" else "alpha-beta"
            res = (f"vs {who}, agent first: {r['first']['wins']}W/{r['first']['draws']}D/{r['first']['losses']}L; "
                   f"second: {r['second']['wins']}W/{r['second']['draws']}D/{r['second']['losses']}L")
        else:
            res = f"mean return {r['eval_mean']:.1f} over 10 episodes"
        lines.append(f"| {r['env']} | {r['seed']} | {r['env_steps']} | {r['updates']} | {r['train_wall_s']} | {res} | "
                     f"{'–' if r['target_met'] is None else ('yes' if r['target_met'] else 'no')} | "
                     f"{PUBLISHED[r['env']]} |")
    lines += ["", "Targets: tic-tac-toe 0/100 losses vs perfect minimax as first and second player within 30 min "
              "on 2 cores; CartPole-v1 mean >= 475 over 10 episodes within 30k env steps."]
    (RESULTS / "muzero.md").write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", choices=["tictactoe", "connect4", "CartPole-v1"], default="tictactoe")
    add_sweep_options(p, out="a temporary one, removed at the end; OUT keeps the runs OUT/ENV/default/seed-N")
    p.add_argument("--minutes", type=float, default=None, help="a wall-time safety stop per run (default: none)")
    p.add_argument("--env-steps", type=int, default=None, help="override the preset's env-step budget")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--preset", default="default", help=argparse.SUPPRESS)  # smoke tests: debug
    p.add_argument("--results", type=Path, default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.results is not None:
        global RESULTS
        RESULTS = a.results
    records = train_seeds(a.env, a.seeds, a.minutes, a.out, a.threads, a.env_steps, preset=a.preset,
                          workers=a.workers, executor=a.executor)
    write(records)
    print(json.dumps([{k: v for k, v in r.items() if k != "config"} for r in records]))


if __name__ == "__main__":
    sys.exit(main())
