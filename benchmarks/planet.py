"""PlaNet from pixels on dm_control cartpole (issue 15 §4): learning curves, speed and the trust horizon.

    python benchmarks/planet.py --task swingup --seeds 0 1 2   # small preset, 50k env steps (~1 h a seed, 2 cores)
    python benchmarks/planet.py --report        # table + PNG against the published pixel curves
    python benchmarks/planet.py --speed         # ms per planning step and per update (small; --preset / --size)
    python benchmarks/planet.py --trust RUN_DIR # predicted vs real reward, k = 1..50 steps open-loop
    python benchmarks/planet.py --horizons RUN_DIR --checkpoints at30000,latest   # the same weights planned H ahead
    python benchmarks/planet.py --budgets RUN_DIR --plan-budgets 400x5x40,1000x10x100   # ... with a larger search
    python benchmarks/planet.py --offline RUN_DIR --variant fn1 --set free_nats=1   # a model setting, offline

The seeds train as a ``recede sweep`` (``recede.sweep``): each is ``recede train planet --env dmc:cartpole-TASK
--preset small --seed N --steps 50000 --eval-every 10000 --eval-episodes 5 --set keep_every=10000`` in a run
directory of its own, under ``benchmarks/results/runs/planet_TASK_sweep_sSEEDS/`` (``--out`` to choose; an
existing sweep there is resumed, ``--workers 2`` trains two seeds at once). The run evaluates itself noise-free
every 10k env steps (5 episodes, reset seeds 2 000 000 + i) and keeps its checkpoint there
(``checkpoints/at10000/``, ...: the early models ``claims/claim1_replanning.py`` compares with the final one),
then ends with the final evaluation (10 episodes, seeds 1 000 000 + i). Each seed's
``benchmarks/results/planet_<task>_s<N>.json`` holds the learning curve (those evaluations), the final return, wall
time, plan ms, update ms, the config, the run directory, the commands and provenance.
The reference curves are ``/work/shared/reference-results/dmc_vision/METHOD_cartpole_TASK.csv``
(danijar/dreamerv3's score files, 64 x 64 frames; PlaNet's own table is in that folder's README).
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import re
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402
from _sweep import add_sweep_options, check_done, sweep_name, train_sweep  # noqa: E402

from recede._io import atomic_write_json, read_json  # noqa: E402

RESULTS = DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"
DOCS_FIGURE = Path(__file__).resolve().parents[1] / "docs" / "assets" / "planet_curves.png"
REFERENCE = Path("/work/shared/reference-results/dmc_vision")
REFERENCE_METHODS = ("dreamerv3", "drqv2", "curl", "sac")
TARGETS = {"swingup": 300.0, "balance": 600.0}  # issue 15 §4, at 50k env steps


def train_seeds(task: str, seeds: list[int], steps: int, preset: str, eval_every: int, eval_episodes: int, *,
                threads: int = 1, out: Path | None = None, workers: int = 1, executor: str = "local",
                env: str | None = None, variant: str | None = None, extra: list[str] = ()) -> list[dict]:
    """Train every seed through ``recede sweep``'s library, each run ``recede train planet --env dmc:cartpole-TASK
    --preset PRESET --seed N --steps STEPS --eval-every E --eval-episodes K --set keep_every=E`` in a run
    directory of its own; then write each seed's result file from its run directory. ``out``: the sweep directory
    (default ``RESULTS/runs/planet_TASK_sweep_sSEEDS``; an existing sweep there is resumed). ``env`` replaces
    ``dmc:cartpole-TASK`` (smoke tests). ``variant``: a setting other than the preset's, its flags ``extra``
    (``--size medium``, ``--action-repeat 4``, ``--set updates_per_episode=100``) added to every run; its files are
    named ``planet_TASK_VARIANT_sN.json``."""
    env = env or f"dmc:cartpole-{task}"
    flags = ["--preset", preset, "--steps", str(steps), "--eval-every", str(eval_every),
             "--eval-episodes", str(eval_episodes), "--set", f"keep_every={eval_every}", *extra]
    name = task if variant is None else f"{task}_{variant}"
    where = out if out is not None else RESULTS / "runs" / sweep_name(f"planet_{name}", seeds)
    result = train_sweep("planet", env, seeds, flags, where, threads=threads, workers=workers, executor=executor)
    records = []
    for seed, r in zip(seeds, result.runs, strict=True):
        if r.state == "done":
            res = seed_result(task, seed, Path(r.run_dir), r.result or {}, preset=preset, variant=variant)
            atomic_write_json(result_path(task, seed, variant), res)
            records.append(res)
    check_done(result)
    return records


def result_path(task: str, seed: int, variant: str | None = None) -> Path:
    return RESULTS / (f"planet_{task}_s{seed}.json" if variant is None else f"planet_{task}_{variant}_s{seed}.json")


def seed_result(task: str, seed: int, run_dir: Path, closing: dict, *, preset: str,
                variant: str | None = None) -> dict:
    """One seed's result file from its run directory: the learning curve (every evaluation row of its
    ``metrics.csv``: the periodic ones, then the final one), the final return and the medians of plan and update
    ms over its MPC episodes; ``closing``: ``recede train``'s closing JSON (its wall time; ``{}``: unknown)."""
    config = read_json(run_dir / "config.json")["config"]
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    evals = [r for r in rows if r.get("kind") == "eval"]
    finals = [r for r in evals if r.get("final") == "True"]
    final = (finals or evals)[-1]  # a run stopped before its end: its last periodic evaluation (``finished`` false)
    curve = [{"env_steps": int(r["env_steps"]), "eval_return": float(r["ret"])} for r in evals]
    mpc = [r for r in rows if r.get("kind") == "mpc"]
    record = read_json(run_dir / "sweep_result.json") if (run_dir / "sweep_result.json").is_file() else {}
    return {"task": task, "seed": seed, "steps": int(config["steps"]), "preset": preset, "variant": variant,
            "size": config["size"], "config": config,
            "curve": curve, "final_eval_return": float(final["ret"]), "finished": bool(finals),
            "final_eval_episodes": int(config["final_eval_episodes"]),
            "wall_s": round(float(closing["wall_s"]), 1) if "wall_s" in closing else None,
            "plan_ms": _median(mpc, "plan_ms"),
            "update_ms": _median(mpc, "update_ms"), "run_dir": str(run_dir), "command": " ".join(sys.argv),
            "train_command": shlex.join(record.get("command", [])), "provenance": provenance()}


def _median(rows: list[dict], key: str) -> float | None:
    vals = [float(r[key]) for r in rows if r.get(key) not in (None, "") and np.isfinite(float(r[key]))]
    return round(float(np.median(vals)), 1) if vals else None


def speed(preset: str, env: str, repeats: int, size: str | None = None) -> dict:
    """Min over ``repeats`` of one planning step (float32 and bfloat16) and of one update, after the seed episodes;
    ``size``: the RSSM instead of the preset's (``results/planet_speed_PRESET_SIZE.json``)."""
    from recede.algos import PlaNet, planet_preset

    out: dict = {"preset": preset, "env": env, "size": size or planet_preset(env, preset).size}
    sized = {"size": size} if size else {}
    for precision in ("float32", "bfloat16"):
        agent = PlaNet(config=planet_preset(env, preset, precision=precision, final_eval_episodes=0, **sized))
        agent.learn(agent.config.seed_episodes * agent.episode_limit * agent.action_repeat)  # seed episodes only
        frames = [e for e in agent.buffer.episodes[0].obs[:repeats + 1]]
        agent.reset(0)
        agent.act(frames[0])  # the first call builds the belief
        times = []
        for f in frames[1:]:
            t0 = time.perf_counter()
            agent.act(f)
            times.append(time.perf_counter() - t0)
        out[f"plan_ms_{precision}"] = round(1000 * min(times), 1)
        if precision == "float32":
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                agent.update()
                times.append(time.perf_counter() - t0)
            out["update_ms"] = round(1000 * min(times), 1)
    out.update(rollout_step(out["size"], batch=1000, repeats=max(repeats, 20)))
    out.update(command=" ".join(sys.argv), provenance=provenance())
    atomic_write_json(RESULTS / f"planet_speed_{preset}{f'_{size}' if size else ''}.json", out)
    return out


def rollout_step(size: str, batch: int, repeats: int) -> dict:
    """Median ms of one imagined step (prior + reward) of an RSSM of ``size`` at ``batch`` rows, beside the floor:
    the same layers called directly in plain torch (no protocol, no checks, no state structure)."""
    import torch.nn.functional as F

    from recede.models._rssm import RSSM, RSSM_SIZES, RSSMConfig, RSSMState

    out: dict = {"rollout_batch": batch}
    for dtype in (torch.float32, torch.bfloat16):
        m = RSSM(RSSMConfig(action_dim=1, **RSSM_SIZES[size])).to(dtype).eval()
        c, g = m.config, torch.Generator().manual_seed(0)
        s = RSSMState(*(torch.randn(batch, d, dtype=dtype) for d in (c.deter_dim, c.stoch_dim, c.stoch_dim,
                                                                     c.stoch_dim)))
        a = torch.randn(batch, 1, dtype=dtype)

        def recede_step(s=s, a=a, m=m, g=g):
            nxt = m.step(s, a, generator=g)
            return m.reward(s, a, nxt)

        def plain_step(s=s, a=a, m=m, g=g):
            h = m._gru(F.elu(m._in_z(s.z) + m._in_a(a)), s.h)
            mean, raw = m._prior_out(F.elu(m._prior_hidden(h))).chunk(2, -1)
            z = mean + (F.softplus(raw) + 0.1) * torch.randn(mean.shape, generator=g, dtype=mean.dtype)
            return m._reward(torch.cat([h, z], -1)).squeeze(-1)

        name = str(dtype).removeprefix("torch.")
        with torch.no_grad():
            for label, fn in (("rssm_step_ms", recede_step), ("plain_torch_step_ms", plain_step)):
                fn(), fn()
                times = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    fn()
                    times.append(time.perf_counter() - t0)
                out[f"{label}_{name}"] = round(1000 * float(np.median(times)), 2)
    return out


def _episodes(agent, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` noise-free episodes of ``agent``: frames ``[n, T+1, 3, S, S]``, actions ``[n, T, A]``, rewards
    ``[n, T]`` (cut to the shortest episode)."""
    env = agent.make_env()
    obs_all, act_all, rew_all = [], [], []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        agent.reset(seed + i)
        obs_l, act_l, rew_l, done = [obs], [], [], False
        while not done and len(act_l) < agent.episode_limit:
            a = agent.act(obs)
            obs, r, term, trunc, _ = env.step(a)
            obs_l.append(obs), act_l.append(a), rew_l.append(r)
            done = term or trunc
        obs_all.append(np.stack(obs_l)), act_all.append(np.stack(act_l)), rew_all.append(np.array(rew_l))
    t = min(len(a) for a in act_all)
    return (np.stack([o[:t + 1] for o in obs_all]), np.stack([a[:t] for a in act_all]),
            np.stack([r[:t] for r in rew_all]))


def trust(run_dir: str, episodes: int, horizon: int) -> dict:
    """The trust horizon of a saved agent on ``episodes`` held-out episodes of its own (noise-free) policy."""
    from recede.algos import load_agent
    from recede.algos.planet import trust_horizon

    agent = load_agent(run_dir)
    obs, act, rew = _episodes(agent, episodes, seed=3_000_000)
    constant = float(np.mean([e.reward.mean() for e in agent.buffer])) if len(agent.buffer) else None
    res = trust_horizon(agent.model, obs, act, rew, horizon=horizon, constant=constant)
    res.update(run_dir=run_dir, episodes=episodes, command=" ".join(sys.argv), provenance=provenance())
    name = run_label(run_dir)
    atomic_write_json(RESULTS / f"planet_trust_{name}.json", res)
    _plot_trust(res, RESULTS / f"planet_trust_{name}.png")
    return res


def _preset_reward_scale(preset: str) -> float:
    from recede.algos import planet_preset

    return planet_preset("dmc:cartpole-swingup", preset).reward_scale


def run_label(run_dir: str | Path) -> str:
    """The name of a run in result files: its folder's, or for a sweep's seed (``SWEEP/ENV/VARIANT/seed-N``)
    ``SWEEP_sN`` (``planet_swingup_rs10_sweep_s0-1_s0``), so that the seeds of two sweeps do not share a name."""
    run_dir = Path(run_dir)
    m = re.fullmatch(r"seed-(\d+)", run_dir.name)
    if m is None or len(run_dir.parents) < 3:
        return run_dir.name
    return f"{run_dir.parents[2].name}_s{m.group(1)}"


HORIZONS_SEED = 4_000_000  # reset seeds of --horizons' episodes (+ i): none of training's evaluations used them


def horizons(run_dir: Path, plan_horizons: list[int], checkpoints: list[str], episodes: int) -> dict:
    """The planner's side of the trust horizon: each of ``run_dir``'s ``checkpoints`` evaluated noise-free with CEM
    planning ``plan_horizons`` steps ahead (``load_agent(..., planning={"horizon": H})``: the same weights, no
    retraining), ``episodes`` episodes each on the same fresh resets (seeds ``HORIZONS_SEED + i``)."""
    saved = read_json(run_dir / "config.json")["config"]
    out: dict = {"run_dir": str(run_dir), "trained_horizon": saved["horizon"], "episodes": episodes,
                 "eval_seed": HORIZONS_SEED, "plan_horizons": plan_horizons, "checkpoints": {}}
    for ck in checkpoints:
        out["checkpoints"][ck] = {str(h): _planned_with(run_dir, ck, {"horizon": h}, episodes, f"{ck} H {h:>2}")
                                  for h in plan_horizons}
    out.update(command=" ".join(sys.argv), provenance=provenance())
    atomic_write_json(RESULTS / f"planet_horizons_{run_label(run_dir)}.json", out)
    _plot_horizons(out, RESULTS / f"planet_horizons_{run_label(run_dir)}.png")
    return out


def _planned_with(run_dir: Path, checkpoint: str, planning: dict, episodes: int, label: str) -> dict:
    """``run_dir``'s ``checkpoint`` evaluated noise-free with its search ``planning`` settings changed, on the
    fresh resets ``HORIZONS_SEED + i``: mean, std, returns and ms per action."""
    from recede.algos import load_agent

    agent = load_agent(run_dir, checkpoint=None if checkpoint == "latest" else checkpoint, planning=planning)
    t0 = time.perf_counter()
    res = agent.evaluate(episodes, seed=HORIZONS_SEED)
    wall = time.perf_counter() - t0
    row = {"mean": round(float(np.mean(res.returns)), 2), "std": round(float(np.std(res.returns)), 2),
           "returns": [round(float(r), 2) for r in res.returns],
           "ms_per_action": round(1000 * wall / max(sum(res.lengths), 1), 1)}
    print(f"{label}: {row['mean']:7.1f} ± {row['std']:5.1f} ({row['ms_per_action']} ms per action)", flush=True)
    return row


def parse_budgets(text: str) -> list[tuple[int, int, int]]:
    """``"400x5x40,1000x10x100"`` -> ``[(samples, iterations, elites), ...]``; ``ValueError`` names what is
    expected."""
    out = []
    for part in (t.strip() for t in text.split(",")):
        if not part:
            continue
        try:
            n, i, e = (int(x) for x in part.split("x"))
        except ValueError:
            raise ValueError(f"SAMPLESxITERATIONSxELITES (e.g. 400x5x40), got {part!r}") from None
        if min(n, i, e) < 1 or e > n:
            raise ValueError(f"samples, iterations, elites >= 1 and elites <= samples, got {part!r}")
        out.append((n, i, e))
    if not out:
        raise ValueError(f"at least one SAMPLESxITERATIONSxELITES, got {text!r}")
    return out


def budgets(run_dir: Path, plan_budgets: list[tuple[int, int, int]], checkpoints: list[str], episodes: int) -> dict:
    """The planner's budget on the same weights: each of ``run_dir``'s ``checkpoints`` evaluated noise-free with
    CEM searching ``samples x iterations`` candidates (``elites`` refit), the horizon as trained; the episodes and
    resets of :func:`horizons`. Says whether a larger search (PlaNet's 1 000 x 10) lifts a model's return."""
    saved = read_json(run_dir / "config.json")["config"]
    trained = (saved["samples"], saved["iterations"], saved["elites"])
    out: dict = {"run_dir": str(run_dir), "trained_budget": list(trained), "horizon": saved["horizon"],
                 "episodes": episodes, "eval_seed": HORIZONS_SEED, "plan_budgets": [list(b) for b in plan_budgets],
                 "checkpoints": {}}
    for ck in checkpoints:
        out["checkpoints"][ck] = {
            "x".join(map(str, b)): _planned_with(run_dir, ck, dict(samples=b[0], iterations=b[1], elites=b[2]),
                                                 episodes, f"{ck} CEM {'x'.join(map(str, b))}")
            for b in plan_budgets}
    out.update(command=" ".join(sys.argv), provenance=provenance())
    atomic_write_json(RESULTS / f"planet_budgets_{run_label(run_dir)}.json", out)
    return out


def _plot_horizons(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    for ck, rows in res["checkpoints"].items():
        hs = [int(h) for h in rows]
        ax.errorbar(hs, [rows[str(h)]["mean"] for h in hs], yerr=[rows[str(h)]["std"] for h in hs], marker="o",
                    capsize=3, label=ck)
    ax.axvline(res["trained_horizon"], color="grey", lw=0.8, ls="--", label="trained with")
    ax.set(xlabel="CEM planning horizon H (agent steps)", ylabel=f"return ({res['episodes']} episodes, ± std)")
    ax.legend(fontsize=7)
    ax.set_title(f"{Path(res['run_dir']).name}: the same weights planned H steps ahead", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def offline(run_dir: Path, variant: str, settings: list[str], updates: int, held_out: int, horizon: int) -> dict:
    """A fresh RSSM of ``run_dir``'s config with ``settings`` changed, trained ``updates`` times on the run's replay
    less its last ``held_out`` episodes, then its trust horizon on those: one data set, the model's settings alone
    varied (``--set free_nats=1``), at a fraction of a run's cost."""
    from recede.algos import PlaNet
    from recede.algos.planet import trust_horizon
    from recede.algos.planet._config import PlaNetConfig
    from recede.data import ReplayBuffer

    config = read_json(run_dir / "config.json")["config"]
    changes = dict(kv.split("=", 1) for kv in settings)
    for k, v in changes.items():
        if k not in config:
            raise SystemExit(f"--set {k}: not a PlaNet setting; valid: {', '.join(sorted(config))}")
        try:
            changes[k] = json.loads(v)
        except json.JSONDecodeError:
            changes[k] = v
    agent = PlaNet(config=PlaNetConfig.from_dict({**config, **changes, "final_eval_episodes": 0}))
    stored = list(ReplayBuffer(run_dir / "replay", obs_dtype=np.uint8))
    if len(stored) <= held_out:
        raise SystemExit(f"--offline {run_dir}: {len(stored)} stored episodes, {held_out} to hold out")
    for ep in stored[:-held_out]:
        agent.buffer.add(ep)
    test = stored[-held_out:]
    t = min(len(e) for e in test)
    obs, act, rew = (np.stack([e.obs[:t + 1] for e in test]), np.stack([e.action[:t] for e in test]),
                     np.stack([e.reward[:t] for e in test]))
    t0, losses = time.perf_counter(), []
    for u in range(updates):
        losses.append(agent.update())
        if (u + 1) % max(updates // 10, 1) == 0:
            last = {k: round(float(np.mean([x[k] for x in losses[-50:]])), 3) for k in losses[-1]}
            print(f"{variant}: {u + 1} updates, {time.perf_counter() - t0:.0f} s, {last}", flush=True)
    constant = float(np.mean([e.reward.mean() for e in stored[:-held_out]]))
    res = trust_horizon(agent.model, obs, act, rew, horizon=horizon, constant=constant)
    res.update(run_dir=str(run_dir), variant=variant, changes=changes, updates=updates,
               train_episodes=len(stored) - held_out, held_out=held_out,
               final_losses={k: float(np.mean([x[k] for x in losses[-100:]])) for k in losses[-1]},
               train_s_shared_machine=round(time.perf_counter() - t0, 1), command=" ".join(sys.argv),
               provenance=provenance())
    atomic_write_json(RESULTS / f"planet_offline_{run_label(run_dir)}_{variant}.json", res)
    _plot_offline(run_label(run_dir))
    return res


def _plot_offline(run: str) -> None:
    """Every offline variant of ``run``: the correlation of predicted and real reward by steps open-loop."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    for path in sorted(RESULTS.glob(f"planet_offline_{run}_*.json")):
        r = read_json(path)
        label = f"{r['variant']} ({r['updates']} updates)"
        ax[0].plot(r["k"], r["corr"], label=label)
        ax[1].plot(r["k"], np.array(r["mse"]) / np.array(r["mse_constant"]), label=label)
    ax[0].set(xlabel="steps open-loop k", ylabel="correlation, predicted vs real reward", ylim=(-0.1, 1.0))
    ax[1].axhline(1.0, color="grey", lw=0.8)
    ax[1].set(xlabel="steps open-loop k", ylabel="reward MSE ÷ a constant's", yscale="log")
    ax[0].legend(fontsize=7)
    fig.suptitle(f"RSSMs trained offline on the replay of {run}, held-out episodes", fontsize=9)
    fig.tight_layout()
    fig.savefig(RESULTS / f"planet_offline_{run}.png", dpi=110)
    plt.close(fig)


def _plot_trust(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(res["k"], res["mse"], label="RSSM prior")
    ax[0].plot(res["k"], res["mse_constant"], "--", label="constant (mean reward)")
    ax[0].set(xlabel="steps open-loop k", ylabel="reward MSE", title="predicted vs real reward")
    ax[0].legend()
    ax[1].plot(res["k"], res["corr"])
    ax[1].set(xlabel="steps open-loop k", ylabel="correlation", ylim=(-0.1, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _reference(method: str, task: str) -> tuple[np.ndarray, np.ndarray] | None:
    path = REFERENCE / f"{method}_cartpole_{task}.csv"
    if not path.is_file():
        return None
    data = np.genfromtxt(path, delimiter=",", names=True)
    steps = np.unique(data["step"])
    return steps, np.array([data["reward"][data["step"] == s].mean() for s in steps])


def task_results(task: str) -> dict[str | None, list[dict]]:
    """Every result file of ``task``, by variant (``None``: the preset as it is), seeds in order."""
    out: dict[str | None, list[dict]] = {}
    for path in sorted(glob.glob(str(RESULTS / f"planet_{task}_*s*.json"))):
        r = json.loads(Path(path).read_text())
        if r.get("task") == task and Path(path) == result_path(task, r["seed"], r.get("variant")):
            out.setdefault(r.get("variant"), []).append(r)
    return dict(sorted(out.items(), key=lambda kv: (kv[0] is not None, kv[0] or "")))


def report() -> None:
    """Markdown table (mean ± std over seeds at the last step, beside the references at 50k) and a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    print("| task | setting | seeds | env steps | PlaNet (recede) | target | " + " | ".join(
        f"{m} @50k" for m in REFERENCE_METHODS) + " | wall s / seed | plan ms | update ms |")
    print("|---" * (10 + len(REFERENCE_METHODS) - 1) + "|")
    colours = iter(plt.rcParams["axes.prop_cycle"].by_key()["color"][4:] * 3)
    for ax, task in zip(axes, ("swingup", "balance"), strict=True):
        by_variant = task_results(task)
        every = [r for runs in by_variant.values() for r in runs]
        for m in REFERENCE_METHODS:
            ref = _reference(m, task)
            if ref is not None:
                keep = ref[0] <= max([r["steps"] for r in every] + [100_000])
                ax.plot(ref[0][keep], ref[1][keep], "--", lw=1, label=m)
        refs = []
        for m in REFERENCE_METHODS:
            ref = _reference(m, task)
            refs.append("—" if ref is None else f"{np.interp(50_000, *ref):.0f}")
        for variant, runs in by_variant.items():
            colour = "k" if variant is None else next(colours)
            for r in runs:
                ax.plot([c["env_steps"] for c in r["curve"]], [c["eval_return"] for c in r["curve"]], "-",
                        color=colour, lw=1.5, label=f"recede PlaNet {variant or r['preset']} s{r['seed']}")
            finals = np.array([r["final_eval_return"] for r in runs])
            walls = [r["wall_s"] for r in runs if r.get("wall_s") is not None]
            steps = sorted({r["curve"][-1]["env_steps"] for r in runs})
            name = (variant or runs[0]["preset"]) + ("" if all(r.get("finished", True) for r in runs)
                                                     else " (unfinished: its last periodic evaluation)")
            then = runs[0]["config"].get("reward_scale", 1.0)
            if variant is None and then != _preset_reward_scale(runs[0]["preset"]):
                name += f" (reward × {then:g}: the preset before its default became PlaNet's × 10)"
            print(f"| {task} | {name} | {len(runs)} | {'–'.join(map(str, steps))} | "
                  f"{finals.mean():.0f} ± {finals.std():.0f} | {TARGETS[task]:.0f} | " + " | ".join(refs) +
                  f" | {np.mean(walls) if walls else float('nan'):.0f} | {runs[0]['plan_ms']} | "
                  f"{runs[0]['update_ms']} |")
        ax.axhline(TARGETS[task], color="grey", lw=0.8)
        ax.set(title=f"cartpole-{task} from pixels", xlabel="env steps", ylabel="eval return")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "planet_curves.png", dpi=110)
    plt.close(fig)
    if RESULTS == DEFAULT_RESULTS:  # the documentation site's copy (it only sees files under docs/)
        shutil.copyfile(RESULTS / "planet_curves.png", DOCS_FIGURE)
    print(f"\nfigure: {RESULTS / 'planet_curves.png'}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=("swingup", "balance"), default="swingup")
    add_sweep_options(p, out="results/runs/planet_TASK_sweep_sSEEDS")
    p.add_argument("--steps", type=int, default=50_000, help="env steps")
    p.add_argument("--preset", choices=("small", "paper", "debug"), default="small")
    p.add_argument("--eval-every", type=int, default=10_000, help="env steps between evaluations (and checkpoints "
                   "kept)")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--env", default=None, help=argparse.SUPPRESS)  # smoke tests: pendulum-pixels
    p.add_argument("--variant", default=None, help="name of a setting other than the preset's (with --size / "
                   "--action-repeat / --set); its result files are planet_TASK_VARIANT_sN.json")
    p.add_argument("--size", default=None, help="the RSSM size (recede train planet --size), e.g. medium")
    p.add_argument("--action-repeat", type=int, default=None, help="env steps per action (recede train planet "
                   "--action-repeat; default: PlaNet's for the task, 8 for cartpole)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="NAME=VALUE",
                   help="any setting of the recipe (recede train planet --set), repeatable")
    p.add_argument("--from-run", type=Path, default=None, metavar="RUN_DIR",
                   help="write the result file of a run trained by hand (recede train planet --out RUN_DIR) for "
                        "--task, --seeds (one) and --variant, instead of training")
    p.add_argument("--closing", type=Path, default=None, help="with --from-run: the file holding recede train's "
                   "closing JSON line (its wall time)")
    p.add_argument("--offline", type=Path, default=None, metavar="RUN_DIR",
                   help="train a fresh RSSM (its settings changed by --set, named by --variant) on RUN_DIR's replay "
                        "and measure its trust horizon on the replay's last --held-out episodes")
    p.add_argument("--updates", type=int, default=2000, help="with --offline: model updates")
    p.add_argument("--held-out", type=int, default=5, help="with --offline: the replay's last episodes held out")
    p.add_argument("--report", action="store_true")
    p.add_argument("--speed", action="store_true")
    p.add_argument("--speed-env", default="dmc:cartpole-swingup")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--horizons", type=Path, default=None, metavar="RUN_DIR",
                   help="evaluate RUN_DIR's --checkpoints with CEM planning each of --plan-horizons steps ahead (no "
                        "retraining) -> planet_horizons_RUN.{json,png}")
    p.add_argument("--plan-horizons", default="2,4,6,8,12", help="with --horizons: comma-separated horizons")
    p.add_argument("--checkpoints", default="latest", help="with --horizons or --budgets: comma-separated checkpoint "
                   "names (latest, at30000, ...)")
    p.add_argument("--horizon-episodes", type=int, default=5, help="with --horizons or --budgets: episodes per point")
    p.add_argument("--budgets", type=Path, default=None, metavar="RUN_DIR",
                   help="evaluate RUN_DIR's --checkpoints with CEM searching each of --plan-budgets (no retraining, "
                        "the horizon as trained, --horizon-episodes each) -> planet_budgets_RUN.json")
    p.add_argument("--plan-budgets", default="400x5x40,1000x10x100",
                   help="with --budgets: comma-separated SAMPLESxITERATIONSxELITES")
    p.add_argument("--trust", metavar="RUN_DIR")
    p.add_argument("--trust-episodes", type=int, default=5)
    p.add_argument("--horizon", type=int, default=50)
    p.add_argument("--results", default=None, help="Write results here instead of benchmarks/results (smoke tests).")
    a = p.parse_args()
    if a.results is not None:
        global RESULTS
        RESULTS = Path(a.results)
    torch.set_num_threads(a.threads)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if a.report:
        return report()
    if a.speed:
        res = speed(a.preset, a.speed_env, a.repeats, a.size)
    elif a.horizons:
        try:
            hs = [int(h) for h in a.plan_horizons.split(",") if h.strip()]
        except ValueError:
            p.error(f"--plan-horizons: comma-separated ints, got {a.plan_horizons!r}")
        if not hs or min(hs) < 1:
            p.error(f"--plan-horizons: horizons >= 1, got {a.plan_horizons!r}")
        res = horizons(a.horizons, hs, [c.strip() for c in a.checkpoints.split(",") if c.strip()],
                       a.horizon_episodes)
        res = {k: v for k, v in res.items() if k != "checkpoints"} | {"checkpoints": {
            ck: {h: r["mean"] for h, r in rows.items()} for ck, rows in res["checkpoints"].items()}}
    elif a.budgets:
        try:
            bs = parse_budgets(a.plan_budgets)
        except ValueError as e:
            p.error(f"--plan-budgets: {e}")
        res = budgets(a.budgets, bs, [c.strip() for c in a.checkpoints.split(",") if c.strip()], a.horizon_episodes)
        res = {k: v for k, v in res.items() if k != "checkpoints"} | {"checkpoints": {
            ck: {b: r["mean"] for b, r in rows.items()} for ck, rows in res["checkpoints"].items()}}
    elif a.trust:
        res = trust(a.trust, a.trust_episodes, a.horizon)
    elif a.offline:
        res = offline(a.offline, a.variant or "as-trained", a.settings, a.updates, a.held_out, a.horizon)
        res = {k: v for k, v in res.items() if k not in ("mse", "mse_constant", "real_std")}
    elif a.from_run:
        closing = {}
        if a.closing is not None:
            lines = [ln for ln in a.closing.read_text().splitlines() if ln.startswith("{")]
            closing = json.loads(lines[-1]) if lines else {}
        res = seed_result(a.task, a.seeds[0], a.from_run, closing, preset=a.preset, variant=a.variant)
        atomic_write_json(result_path(a.task, a.seeds[0], a.variant), res)
    else:
        extra = (["--size", a.size] if a.size else []) + [f for kv in a.settings for f in ("--set", kv)]
        if a.action_repeat is not None and a.action_repeat < 1:
            p.error(f"--action-repeat: env steps per action, an int >= 1; got {a.action_repeat}")
        extra += ["--action-repeat", str(a.action_repeat)] if a.action_repeat is not None else []
        if extra and a.variant is None:
            p.error("--size / --action-repeat / --set: name the setting with --variant, so that its results do not "
                    "replace the preset's")
        records = train_seeds(a.task, a.seeds, a.steps, a.preset, a.eval_every, a.eval_episodes, threads=a.threads,
                              out=a.out, workers=a.workers, executor=a.executor, env=a.env, variant=a.variant,
                              extra=extra)
        print(json.dumps([{k: v for k, v in r.items() if k not in ("provenance", "config")} for r in records]))
        return
    print(json.dumps({k: v for k, v in res.items() if k not in ("provenance", "config")}))


if __name__ == "__main__":
    main()
