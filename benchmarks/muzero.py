"""MuZero on tic-tac-toe (vs the perfect minimax player), Connect Four (vs a depth-4 alpha-beta player) and
CartPole-v1; writes results/muzero.{json,md}.

Targets (issue 4): tic-tac-toe loses 0 of 100 games against perfect minimax as first and as second
player after <= 30 minutes of training on 2 cores; CartPole-v1 mean return >= 475 over 10 evaluation
episodes within 30k environment steps. Wall time, env steps and seeds are recorded beside each figure.

    python benchmarks/muzero.py --env tictactoe --seeds 0
    python benchmarks/muzero.py --env CartPole-v1 --seeds 0 1 2
    python benchmarks/muzero.py --env connect4 --seeds 0   # no target: issue 4's "if time allows"

Each run trains for its preset's env-step budget (so its result does not depend on how busy the machine is);
``--minutes`` adds a wall-time safety stop, and a run it cuts short is marked ``stopped_by``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

from recede.algos import MuZero, muzero_preset
from recede.algos.muzero import evaluate_returns, play_vs_expert

RESULTS = Path(__file__).parent / "results"
PUBLISHED = {"tictactoe": "LightZero MuZero vs its bot: ~0.8-0.9 win+draw rate at ~25k env steps",
             "CartPole-v1": "LightZero / EfficientZero: ~500 within ~20-40k env steps",
             "connect4": "no published figure against this opponent (depth-4 alpha-beta, recede's own)"}
BOARDS = ("tictactoe", "connect4")


def run_one(env: str, seed: int, minutes: float | None, out: Path | None, threads: int, env_steps: int | None) -> dict:
    torch.set_num_threads(threads)
    overrides: dict = {} if minutes is None else {"max_minutes": minutes}
    if env_steps is not None:
        overrides["env_steps"] = env_steps
    config = muzero_preset(env, "default", seed=seed, **overrides)
    run_dir = None if out is None else out / f"muzero-{env}-s{seed}"
    agent = MuZero(config=config, run_dir=run_dir, tensorboard=False)
    start = time.perf_counter()

    def cb(e: dict) -> None:
        if e["event"] == "report":
            print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in e.items()}), flush=True)

    summary = agent.train(callback=cb)
    wall = time.perf_counter() - start
    rec = {"env": env, "seed": seed, "env_steps": agent.env_steps, "updates": agent.updates, "games": agent.games,
           "train_wall_s": round(wall, 1), "threads": threads, "config": config.to_dict(),
           "stopped_by": summary.get("stopped_by"),
           "run_dir": None if run_dir is None else str(run_dir)}
    if env in BOARDS:
        first = play_vs_expert(agent, 100, agent_first=True, seed=1000 + seed)
        second = play_vs_expert(agent, 100, agent_first=False, seed=2000 + seed)
        met = first["losses"] == 0 and second["losses"] == 0 and wall <= 1800
        rec.update(first=first, second=second, target_met=bool(met) if env == "tictactoe" else None)
    else:
        rets = evaluate_returns(agent, 10, seed=10_000 + seed)
        rec.update(eval_returns=rets, eval_mean=float(np.mean(rets)),
                   target_met=bool(np.mean(rets) >= 475 and agent.env_steps <= 30_000))
    return rec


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
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--minutes", type=float, default=None, help="a wall-time safety stop per run (default: none)")
    p.add_argument("--env-steps", type=int, default=None, help="override the preset's env-step budget")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="keep run directories here")
    a = p.parse_args(argv)
    records = [run_one(a.env, s, a.minutes, a.out, a.threads, a.env_steps) for s in a.seeds]
    write(records)
    print(json.dumps([{k: v for k, v in r.items() if k != "config"} for r in records]))


if __name__ == "__main__":
    sys.exit(main())
