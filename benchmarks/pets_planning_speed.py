"""PETS planning speed: ms per planning step of recede's PETS agent against mbrl-lib's, side by side.

    python benchmarks/pets_planning_speed.py                  # full run: 25 calls, 1 and 2 torch threads
    python benchmarks/pets_planning_speed.py --quick          # smoke run: 3 calls (numbers are not measurements)
    python benchmarks/pets_planning_speed.py --threads 2 --budgets recede-default
    python benchmarks/pets_planning_speed.py --family both    # CEM *and* iCEM at every budget

Run it in the benchmark venv built by ``benchmarks/setup_peers.sh`` (recede and mbrl-lib 0.2.0 in one
interpreter), on a quiet machine: ``/work/bench-venv/bin/python benchmarks/pets_planning_speed.py``.

What is timed: one ``act(obs)`` of each library's PETS agent on the continuous CartPole balance task
(state 4, action 1 in [-1, 1]; reward 1 while alive, terminated at |x| > 2.4 or |theta| > 12 deg), i.e.
the whole planner budget of one control step, NumPy observation in, NumPy action out, warm start kept
between calls (each library shifts its own last plan).

- recede: ``recede.algos.PETS`` (``EnsembleModel``, TS-inf, known reward and termination of
  ``cartpole-balance``; the ``MPC`` / ``Objective`` with particles / CEM or iCEM it builds), ``agent.act``.
- mbrl-lib: ``GaussianMLP`` (``propagation_method="fixed_model"``, i.e. TS-inf; ``--propagation ts1`` gives
  ``"random_model"`` on mbrl and ``"ts1"`` on recede) in a
  ``OneDTransitionRewardModel`` (delta targets, input normaliser in double precision, as
  ``algorithm/pets.yaml``), a ``ModelEnv`` with ``mbrl.env.termination_fns.cartpole`` /
  ``reward_fns.cartpole``, and ``create_trajectory_optim_agent_for_model`` with a ``CEMOptimizer`` or
  ``ICEMOptimizer``; ``agent.act``.

Both ensembles are untrained (planning cost does not depend on training) and identical: the same
members, hidden layers, width and SiLU, and mbrl's layers get a copy of recede's initial weights (the
script checks that both networks give the same outputs). Normalisers are the identity on both sides.

Budgets (``--budgets``; every budget is a planner budget *and* the ensemble architecture):

- ``recede-default``: read from ``recede.algos.pets_preset("cartpole-balance")`` (iCEM).
- ``mbrl-pets-cartpole``: mbrl-lib's PETS cartpole config (``algorithm/pets.yaml`` +
  ``overrides/pets_cartpole.yaml`` + ``dynamics_model/gaussian_mlp_ensemble.yaml``): CEM, horizon 15,
  population 350, 5 iterations, elite ratio 0.1 (35 elites), alpha 0.1, 20 particles, 4 hidden layers of 200,
  SiLU; the config's ensemble has 7 members, here 5 (as recede's) with no elite subset.
- ``mbrl-pets-cartpole-500`` (opt-in): the same with population 500 and 50 elites (the population of
  mbrl's ``pets_cartpole_paper_version.yaml``, kept at horizon 15).

Optimizer settings shared by both sides: iCEM colored-noise exponent 2, population decay 1.25, kept-elite
fraction 0.3, momentum (alpha) 0.1, initial std a quarter of the action range, and the mean of the final
elite Gaussian is returned (mbrl's ``return_mean_elites=True``; recede CEM ``return_best=False``; recede's
iCEM always returns the best sequence evaluated). mbrl's iCEM ``population_size_module`` is left unset, so
that its populations are recede's (rows stay a multiple of the 5 members since particles are 5 or 20).
Each entry's candidates and model rows per call are counted once (outside the timed calls) and written
out, so that the budgets can be seen to match.

Timing: for each torch thread count (``--threads``, default 1 and 2), every entry gets ``--warmup``
(default 3) warm-up calls, then each round calls every entry once in a freshly shuffled order (one
process), ``--calls`` (default 25) rounds. Reported: median ms with quartiles, and per pair
(same budget, same optimizer family) mbrl / recede as the median of per-round paired ratios and as the
ratio of medians (> 1: recede is faster).

Writes ``benchmarks/results/pets_planning_speed.{json,md}`` (``pets_planning_speed_quick.*`` with
``--quick``; ``--out STEM`` elsewhere, an absolute stem is used as given).
"""

from __future__ import annotations

import argparse
import gc
import importlib.metadata as md
import json
import os
import random
import statistics
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))

ENV = "cartpole-balance"

# name -> how the budget is defined; recede's PETSConfig overrides on top of the "default" preset.
BUDGETS: dict[str, dict[str, Any]] = {
    "recede-default": dict(
        family="icem", overrides={},
        source="recede.algos.pets_preset('cartpole-balance') (the 'default' preset)"),
    "mbrl-pets-cartpole": dict(
        family="cem",
        overrides=dict(planner="cem", horizon=15, samples=350, iterations=5, planner_elites=35, particles=20,
                       hidden=200, layers=4, members=5, elites=5),
        source="mbrl-lib 0.2.0 mbrl/examples/conf: algorithm/pets.yaml (num_particles 20, CEMOptimizer, "
               "return_mean_elites true) + overrides/pets_cartpole.yaml (planning_horizon 15, cem_population_size "
               "350, cem_num_iters 5, cem_elite_ratio 0.1, cem_alpha 0.1) + dynamics_model/"
               "gaussian_mlp_ensemble.yaml (num_layers 4, hid_size 200, SiLU; ensemble_size 7 there, 5 here)"),
    "mbrl-pets-cartpole-500": dict(
        family="cem",
        overrides=dict(planner="cem", horizon=15, samples=500, iterations=5, planner_elites=50, particles=20,
                       hidden=200, layers=4, members=5, elites=5),
        source="mbrl-pets-cartpole with population 500 / 50 elites (mbrl's pets_cartpole_paper_version.yaml "
               "population; that file plans 30 steps ahead, here 15)"),
}
DEFAULT_BUDGETS = ("recede-default", "mbrl-pets-cartpole")

# optimizer settings both libraries get (recede's defaults; mbrl's cartpole configs agree where they set them)
SHARED = dict(alpha=0.1, noise_beta=2.0, population_decay=1.25, keep_elites=0.3)

# recede EnsembleModel propagation -> mbrl GaussianMLP propagation_method
PROPAGATION = {"ts_inf": "fixed_model", "ts1": "random_model", "expectation": "expectation"}


# ------------------------------------------------------------------------------------------ helpers
def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"torch": torch.__version__}
    for dist in ("recede", "mbrl", "numpy", "gymnasium", "hydra-core", "omegaconf"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    return out


def _machine() -> dict[str, Any]:
    try:
        from planner_speed import machine_info

        return machine_info()
    except Exception as e:  # noqa: BLE001 - the report still gets written
        import platform

        return {"platform": platform.platform(), "os_cpu_count": os.cpu_count(), "machine_info_error": repr(e)}


def _config(budget: str, family: str, propagation: str = "ts_inf"):
    from recede.algos import pets_preset

    over = dict(BUDGETS[budget]["overrides"])
    over["planner"] = family
    over["propagation"] = propagation
    return pets_preset(ENV, **over)


def _start_obs(seed: int) -> np.ndarray:
    from recede.envs import make

    env = make(ENV)
    obs, _ = env.reset(seed=seed)
    env.close()
    return np.asarray(obs, dtype=np.float32)


# ------------------------------------------------------------------------------------------ entries
class Entry:
    """One library's PETS agent at one budget: ``act(obs[4]) -> action[1]`` (NumPy), ``audit(obs)``."""

    lib = "?"

    def __init__(self, budget: str, family: str):
        self.budget, self.family = budget, family
        self.key = f"{budget}:{family}:{self.lib}"
        self.description: dict[str, Any] = {}

    def act(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    def audit(self, obs: np.ndarray) -> dict[str, int]:  # pragma: no cover - overridden
        raise NotImplementedError


class RecedeEntry(Entry):
    """``recede.algos.PETS`` with the budget's config; its planner is rebuilt with the shared settings."""

    lib = "recede"

    def __init__(self, budget: str, family: str, seed: int, propagation: str = "ts_inf"):
        super().__init__(budget, family)
        from recede.algos import PETS
        from recede.control import MPC
        from recede.planners import make_planner

        c = _config(budget, family, propagation).replace(seed=seed)
        agent = PETS(ENV, config=c, tensorboard=False)
        common = dict(horizon=c.horizon, samples=c.samples, iterations=c.iterations, elites=c.planner_elites,
                      action_low=agent.action_low, action_high=agent.action_high, seed=c.seed)
        if family == "cem":
            extra = dict(momentum=SHARED["alpha"], return_best=False)
        else:
            extra = dict(momentum=SHARED["alpha"], noise_beta=SHARED["noise_beta"],
                         population_decay=SHARED["population_decay"], keep_elites=SHARED["keep_elites"])
        # the same construction as PETS.__init__, with the shared optimizer settings made explicit
        agent.planner = make_planner(c.planner, **common, **extra)
        agent.mpc = MPC(agent.model, agent.planner, discount=c.discount, particles=c.particles,
                        uncertainty_penalty=c.uncertainty_penalty)
        agent.reset()
        self.agent, self.config = agent, c
        m = agent.model
        self.description = {
            "agent": "recede.algos.PETS(...).act (MPC -> Objective(particles) -> "
                     f"{type(agent.planner).__name__})",
            "model": f"EnsembleModel members={m.members} elites={m.num_elites} hidden={m.hidden} layers={m.layers} "
                     f"SiLU propagation={m.propagation!r}, known reward/termination of {ENV!r}",
            "planner": {"class": type(agent.planner).__name__, **{k: v for k, v in {**common, **extra}.items()
                                                                  if k not in ("action_low", "action_high")}},
            "particles": c.particles, "discount": c.discount,
            "pets_config": c.to_dict(),
        }
        if family == "icem":
            self.description["planner"]["populations"] = list(agent.planner.populations)
            self.description["planner"]["kept_elites"] = agent.planner.kept

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.agent.act(obs)

    def audit(self, obs: np.ndarray) -> dict[str, int]:
        """One (untimed) call, counting candidate sequences and model rows (network evaluations)."""
        obj, model = self.agent.mpc.objective, self.agent.model
        counts = {"candidates": 0, "model_rows": 0, "model_calls": 0}
        returns, step = obj.returns, model.step

        def counting_returns(state, actions):
            counts["candidates"] += actions.shape[0] * actions.shape[1]
            return returns(state, actions)

        def counting_step(state, action):
            counts["model_rows"] += int(np.prod(torch.broadcast_shapes(state.shape[:-1], action.shape[:-1])))
            counts["model_calls"] += 1
            return step(state, action)

        obj.returns = counting_returns
        object.__setattr__(model, "step", counting_step)
        try:
            self.act(obs)
        finally:
            del obj.returns
            object.__delattr__(model, "step")
        return counts


class MbrlEntry(Entry):
    """mbrl-lib's PETS agent (as ``mbrl.algorithms.pets`` builds it) with the same ensemble and budget."""

    lib = "mbrl"

    def __init__(self, budget: str, family: str, seed: int, twin: RecedeEntry):
        super().__init__(budget, family)
        import mbrl.env.reward_fns as reward_fns
        import mbrl.env.termination_fns as termination_fns
        import mbrl.models as models
        import mbrl.planning as planning
        import omegaconf

        c = twin.config
        torch.manual_seed(seed)
        try:
            import mbrl.env.cartpole_continuous as cartpole_env

            env = cartpole_env.CartPoleEnv()
            env_name = "mbrl.env.cartpole_continuous.CartPoleEnv"
        except Exception as e:  # noqa: BLE001 - its spaces are all ModelEnv reads
            from recede.envs import make

            env = make(ENV)
            env_name = f"recede {ENV!r} (mbrl's CartPoleEnv failed: {type(e).__name__}: {e})"
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        net = models.GaussianMLP(in_size=obs_dim + act_dim, out_size=obs_dim, device="cpu", num_layers=c.layers,
                                 ensemble_size=c.members, hid_size=c.hidden, deterministic=False,
                                 propagation_method=PROPAGATION[c.propagation], learn_logvar_bounds=False,
                                 activation_fn_cfg={"_target_": "torch.nn.SiLU"})
        self.max_abs_diff = _copy_weights(twin.agent.model, net)
        dyn = models.OneDTransitionRewardModel(net, target_is_delta=True, normalize=True,
                                               normalize_double_precision=True, learned_rewards=False)
        gen = torch.Generator(device="cpu").manual_seed(seed)
        self.model_env = models.ModelEnv(env, dyn, termination_fns.cartpole, reward_fns.cartpole, generator=gen)
        n, k = c.samples, c.planner_elites
        ratio = (k - 0.5) / n  # ceil(n * ratio) == k exactly (k / n can round up to k + 1)
        low = [float(x) for x in env.action_space.low]
        high = [float(x) for x in env.action_space.high]
        if family == "cem":
            opt = dict(_target_="mbrl.planning.CEMOptimizer", num_iterations=c.iterations, elite_ratio=ratio,
                       population_size=n, alpha=SHARED["alpha"], lower_bound="???", upper_bound="???",
                       return_mean_elites=True, device="cpu", clipped_normal=False)
        else:
            opt = dict(_target_="mbrl.planning.ICEMOptimizer", num_iterations=c.iterations, elite_ratio=ratio,
                       population_size=n, population_decay_factor=SHARED["population_decay"],
                       colored_noise_exponent=SHARED["noise_beta"], keep_elite_frac=SHARED["keep_elites"],
                       alpha=SHARED["alpha"], lower_bound="???", upper_bound="???", return_mean_elites=True,
                       population_size_module=None, device="cpu")
        # _recursive_ False: hydra >= 1.1 would instantiate optimizer_cfg itself (mbrl 0.2.0 was written for
        # hydra 1.0, which did not recurse); TrajectoryOptimizer instantiates it once the bounds are filled in
        agent_cfg = omegaconf.OmegaConf.create(dict(
            _target_="mbrl.planning.TrajectoryOptimizerAgent", _recursive_=False, action_lb=low, action_ub=high,
            planning_horizon=c.horizon, optimizer_cfg=opt, replan_freq=1, verbose=False))
        self.agent = planning.create_trajectory_optim_agent_for_model(self.model_env, agent_cfg,
                                                                      num_particles=c.particles)
        self.agent.reset()
        inner = self.agent.optimizer.optimizer
        if int(inner.elite_num) != k:
            raise RuntimeError(f"mbrl elite_num {inner.elite_num} != {k}")
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.description = {
            "agent": "mbrl.planning.create_trajectory_optim_agent_for_model(ModelEnv, ...).act",
            "env_for_spaces": env_name,
            "model": f"GaussianMLP ensemble_size={c.members} num_layers={c.layers} hid_size={c.hidden} SiLU "
                     f"propagation_method={PROPAGATION[c.propagation]!r} ({c.propagation}) in "
                     "OneDTransitionRewardModel(target_is_delta, "
                     "normalize, normalize_double_precision, learned_rewards=False); ModelEnv with "
                     "termination_fns.cartpole / reward_fns.cartpole",
            "optimizer_cfg": {k2: v for k2, v in opt.items() if k2 not in ("lower_bound", "upper_bound")},
            "elite_num": int(inner.elite_num),
            "num_particles": c.particles, "planning_horizon": c.horizon,
            "weights": f"copied from recede's EnsembleModel; max |output difference| {self.max_abs_diff:.2e}",
        }
        if family == "icem":
            self.description["keep_elite_size"] = int(inner.keep_elite_size)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.agent.act(obs), dtype=np.float32)

    def audit(self, obs: np.ndarray) -> dict[str, int]:
        counts = {"candidates": 0, "model_rows": 0, "model_calls": 0}
        eval_fn, step = self.agent.trajectory_eval_fn, self.model_env.step

        def counting_eval(initial_state, action_sequences):
            counts["candidates"] += action_sequences.shape[0]
            return eval_fn(initial_state, action_sequences)

        def counting_step(actions, model_state, sample=False):
            counts["model_rows"] += int(actions.shape[0])
            counts["model_calls"] += 1
            return step(actions, model_state, sample=sample)

        self.agent.set_trajectory_eval_fn(counting_eval)
        self.model_env.step = counting_step
        try:
            self.act(obs)
        finally:
            self.agent.set_trajectory_eval_fn(eval_fn)
            del self.model_env.step
        return counts


@torch.no_grad()
def _copy_weights(src, net) -> float:
    """Copy recede EnsembleModel weights into an mbrl GaussianMLP; return the max |difference| of their
    raw (mean, logvar) outputs on random inputs (0 up to float rounding: the same networks)."""
    layers = [seq[0] for seq in net.hidden_layers] + [net.mean_and_logvar]
    if len(layers) != len(src.weights):
        raise RuntimeError(f"layer count differs: mbrl {len(layers)}, recede {len(src.weights)}")
    for lin, w, b in zip(layers, src.weights, src.biases, strict=True):
        if lin.weight.shape != w.shape or lin.bias.shape != b.shape:
            raise RuntimeError(f"shape mismatch: mbrl {tuple(lin.weight.shape)}, recede {tuple(w.shape)}")
        lin.weight.copy_(w)
        lin.bias.copy_(b)
    net.min_logvar.copy_(src.min_logvar.reshape(net.min_logvar.shape))
    net.max_logvar.copy_(src.max_logvar.reshape(net.max_logvar.shape))
    x = torch.randn(64, src.in_dim, generator=torch.Generator().manual_seed(123))
    m1, lv1 = src._net(x.expand(src.members, -1, -1).contiguous(), None)
    m2, lv2 = net.forward(x, use_propagation=False)
    return float(max((m1 - m2).abs().max(), (lv1 - lv2).abs().max()))


# ------------------------------------------------------------------------------------------ timing
def _quantiles(ts: list[float]) -> dict[str, float]:
    q = np.quantile(ts, [0.25, 0.5, 0.75])
    return {"median_ms": float(q[1]), "q25_ms": float(q[0]), "q75_ms": float(q[2])}


def run_threads(entries: list[Entry], obs: np.ndarray, *, threads: int, calls: int, warmup: int, seed: int,
                audits: dict[str, dict], log) -> dict[str, Any]:
    torch.set_num_threads(threads)
    out: dict[str, Any] = {"threads": threads, "entries": {}, "pairs": {}, "errors": {}}
    live: list[Entry] = []
    for e in entries:
        try:
            t0 = time.perf_counter()
            first = None
            for i in range(warmup):
                t1 = time.perf_counter()
                e.act(obs)
                if i == 0:
                    first = (time.perf_counter() - t1) * 1e3
            if e.key not in audits:
                audits[e.key] = e.audit(obs)
            live.append(e)
            log(f"  [t{threads}] {e.key}: {warmup} warm-up calls in {time.perf_counter() - t0:.1f} s "
                f"(first {first if first is not None else float('nan'):.0f} ms); audit {audits[e.key]}")
        except Exception as ex:  # noqa: BLE001 - a failing entry is reported, not fatal
            out["errors"][e.key] = f"{type(ex).__name__}: {ex}"
            log(f"  [t{threads}] {e.key}: FAILED {out['errors'][e.key]}")
            traceback.print_exc()
    times: dict[str, list[float]] = {e.key: [] for e in live}
    bad: dict[str, int] = {e.key: 0 for e in live}
    shapes: dict[str, list[int]] = {}
    rng = random.Random(seed * 1000 + threads)
    order = list(live)
    for _ in range(calls):
        rng.shuffle(order)
        for e in order:
            gc.collect()
            gc.disable()
            try:
                t0 = time.perf_counter()
                a = e.act(obs)
                dt = time.perf_counter() - t0
            finally:
                gc.enable()
            times[e.key].append(dt * 1e3)
            a = np.asarray(a)
            shapes[e.key] = list(a.shape)
            if a.shape != (1,) or not np.all(np.isfinite(a)) or not np.all((a >= -1.0) & (a <= 1.0)):
                bad[e.key] += 1
    for e in live:
        out["entries"][e.key] = {**_quantiles(times[e.key]), "calls": len(times[e.key]),
                                 "bad_action_calls": bad[e.key], "action_shape": shapes.get(e.key),
                                 "times_ms": [round(t, 3) for t in times[e.key]]}
    by_pair: dict[tuple[str, str], dict[str, str]] = {}
    for e in live:
        by_pair.setdefault((e.budget, e.family), {})[e.lib] = e.key
    for (budget, family), keys in by_pair.items():
        if "recede" not in keys or "mbrl" not in keys:
            continue
        r, m = times[keys["recede"]], times[keys["mbrl"]]
        out["pairs"][f"{budget}:{family}"] = {
            "budget": budget, "family": family,
            "recede_median_ms": statistics.median(r), "mbrl_median_ms": statistics.median(m),
            "mbrl_over_recede_paired_median": statistics.median(b / a for a, b in zip(r, m, strict=True)),
            "mbrl_over_recede_of_medians": statistics.median(m) / statistics.median(r),
        }
    return out


# ------------------------------------------------------------------------------------------ report
def markdown(res: dict[str, Any]) -> str:
    s, m = res["settings"], res["machine"]
    L = ["# PETS planning speed: recede vs mbrl-lib (CartPole balance)", ""]
    L.append(f"Machine: {m.get('lscpu Model name', m.get('platform', '?'))}, "
             f"{m.get('nproc', m.get('os_cpu_count'))} cores visible, load average at start "
             f"{tuple(round(x, 2) for x in m.get('loadavg_at_start', ()))}, at end "
             f"{tuple(round(x, 2) for x in m.get('loadavg_at_end', ()))}. Versions: "
             + ", ".join(f"{k} {v}" for k, v in res["versions"].items() if v) + ".")
    L.append(f"Settings: {s['calls']} timed calls per entry after {s['warmup']} warm-up calls, per torch thread "
             "count; all entries interleaved call by call in a freshly shuffled order each round, one process"
             + (" (QUICK smoke run: the numbers are not measurements)" if s["quick"] else "") + ".")
    L.append("A call is one `agent.act(obs)` (NumPy in, NumPy action out, warm start kept), i.e. one control "
             "step's whole planning budget. Untrained ensembles, identical on both sides (same weights).")
    L.append("")
    L.append("| threads | budget | optimizer | recede ms (IQR) | mbrl ms (IQR) | mbrl / recede (paired median) | "
             "mbrl / recede (of medians) | bad actions r/m |")
    L.append("|---:|---|---|---:|---:|---:|---:|---|")
    for block in res["timing"]:
        t = block["threads"]
        for key, p in block["pairs"].items():
            er = block["entries"][f"{key}:recede"]
            em = block["entries"][f"{key}:mbrl"]
            L.append(f"| {t} | {p['budget']} | {p['family']} | {er['median_ms']:.1f} "
                     f"({er['q25_ms']:.1f}–{er['q75_ms']:.1f}) | {em['median_ms']:.1f} "
                     f"({em['q25_ms']:.1f}–{em['q75_ms']:.1f}) | {p['mbrl_over_recede_paired_median']:.2f}× | "
                     f"{p['mbrl_over_recede_of_medians']:.2f}× | {er['bad_action_calls']}/{er['calls']}, "
                     f"{em['bad_action_calls']}/{em['calls']} |")
        for key, err in block["errors"].items():
            L.append(f"| {t} | {key} | | failed: {err} | | | | |")
    L.append("")
    L.append("Ratios > 1 mean recede plans faster. 'Bad actions': calls whose action was not a finite "
             "shape-[1] value in [-1, 1].")
    end_load = m.get("loadavg_at_end") or (0.0,)
    if end_load[0] > 1.5:
        L.append("")
        L.append(f"**Warning**: 1-minute load average {end_load[0]:.2f} at the end: other processes were running, "
                 "and with 2 threads on a 2-core machine a busy core slows OpenMP down by several times; "
                 "rerun on a quiet machine before quoting these numbers.")
    L.append("")
    if res.get("budget_check"):
        L.append("Same budget? Counted in one warm, untimed call per entry:")
        L.append("")
        L.append("| budget:optimizer | candidates/call recede | mbrl | model rows/call recede | mbrl | "
                 "model steps/call recede | mbrl |")
        L.append("|---|---:|---:|---:|---:|---:|---:|")
        for key, bc in res["budget_check"].items():
            r, mb = bc["recede"], bc["mbrl"]
            L.append(f"| {key} | {r['candidates']} | {mb['candidates']} | {r['model_rows']} | {mb['model_rows']} | "
                     f"{r['model_calls']} | {mb['model_calls']} |")
        L.append("")
    L.append("## Budgets and how each side is configured")
    L.append("")
    for name, b in res["budgets"].items():
        L.append(f"### {name}")
        L.append("")
        L.append(f"Source: {b['source']}.")
        c = b["recede_config"]
        L.append(f"Planner budget: horizon {c['horizon']}, {c['samples']} samples, {c['iterations']} iterations, "
                 f"{c['planner_elites']} elites, {c['particles']} particles ({c['propagation']}); "
                 f"ensemble {c['members']} members x {c['layers']} hidden layers of {c['hidden']}, SiLU; undiscounted.")
        L.append("")
        for fam, sides in b["entries"].items():
            L.append(f"- {fam}:")
            for lib, d in sides.items():
                a = res["audit"].get(f"{name}:{fam}:{lib}", {})
                shown = {k: v for k, v in d.items() if k != "pets_config"}
                L.append(f"  - **{lib}**: {json.dumps(shown, default=str)}")
                if a:
                    L.append(f"    - counted per call (warm): {a.get('candidates')} candidate sequences, "
                             f"{a.get('model_rows')} model rows in {a.get('model_calls')} model steps")
        L.append("")
    L.append("## Notes")
    L.append("")
    L.extend(f"- {n}" for n in res["notes"])
    L.append("")
    return "\n".join(L)


NOTES = [
    "mbrl-lib's PETS cartpole config (0.2.0 and the GitHub main branch) sets population 350 with elite ratio "
    "0.1 (35 elites), not 500 / 50; 500 is the population of pets_cartpole_paper_version.yaml (horizon 30). "
    "The mbrl-pets-cartpole-500 budget (--budgets) runs 500 / 50 at horizon 15.",
    "The config's ensemble has 7 members (5 elites); here both ensembles have 5 members and use all 5.",
    "mbrl's gaussian_mlp_ensemble.yaml propagates with random_model (TS1); the comparison uses TS-inf "
    "(fixed_model) on both sides unless --propagation says otherwise. Its input normaliser works in double "
    "precision (normalize_double_precision true in mbrl 0.2.0's algorithm/pets.yaml), as here.",
    "TS-inf: recede assigns particle p to member p mod 5 for the whole rollout; mbrl assigns rows to members "
    "by a random balanced permutation drawn once per objective evaluation (its 'fixed_model'). Same cost.",
    "Reward on the terminating step: recede's cartpole-balance counts it (1), mbrl's reward_fns.cartpole does "
    "not (0); nothing after a termination counts on either side. Irrelevant to cost.",
    "mbrl samples CEM populations from a truncated normal (its default, clipped_normal false), whose "
    "rejection loop syncs with .item(); recede samples N(mean, std) and clips. That is part of each "
    "library's cost.",
    "iCEM: recede keeps round(0.3 * elites) elites, mbrl ceil(0.3 * elites), and mbrl adds no kept elites in "
    "its last iteration; the counted candidates per call show the (small) difference.",
    "mbrl's optimizer config 'population_size_module' (= ensemble size in its iCEM config) is unset here so "
    "that both sides evaluate the same populations; rows are a multiple of 5 anyway.",
]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="smoke run: 3 timed calls, 1 warm-up call")
    p.add_argument("--calls", type=int, default=None, help="timed calls per entry (default 25, quick 3)")
    p.add_argument("--warmup", type=int, default=None, help="warm-up calls per entry (default 3, quick 1)")
    p.add_argument("--threads", default="1,2", help="comma-separated torch thread counts (default 1,2)")
    p.add_argument("--budgets", default=",".join(DEFAULT_BUDGETS),
                   help=f"comma-separated subset of {', '.join(BUDGETS)} (default {','.join(DEFAULT_BUDGETS)})")
    p.add_argument("--family", choices=("native", "cem", "icem", "both"), default="native",
                   help="optimizer family per budget: the budget's own (native: iCEM for recede-default, CEM "
                        "for the mbrl budgets), one for all, or both")
    p.add_argument("--propagation", choices=tuple(PROPAGATION), default="ts_inf",
                   help="particle propagation on both sides (default ts_inf; mbrl: fixed_model / random_model / "
                        "expectation)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="output stem (under benchmarks/results/ unless absolute)")
    a = p.parse_args(argv)
    calls = a.calls or (3 if a.quick else 25)
    warmup = a.warmup if a.warmup is not None else (1 if a.quick else 3)
    threads = [int(t) for t in a.threads.split(",") if t]
    budgets = [b for b in a.budgets.split(",") if b]
    unknown = [b for b in budgets if b not in BUDGETS]
    if unknown:
        p.error(f"unknown budgets {unknown}; valid: {', '.join(BUDGETS)}")
    stem = a.out or ("pets_planning_speed_quick" if a.quick else "pets_planning_speed")
    base = Path(stem) if os.path.isabs(stem) else RESULTS / stem

    def log(msg: str) -> None:
        print(msg, flush=True)

    if calls < 20 and not a.quick:
        log(f"note: {calls} timed calls; the reported medians are meant to use at least 20")
    torch.set_num_threads(threads[0])
    obs = _start_obs(a.seed)
    res: dict[str, Any] = {
        "machine": _machine(), "versions": _versions(), "provenance": provenance("mbrl"),
        "settings": {"calls": calls, "warmup": warmup, "threads": threads, "quick": a.quick, "seed": a.seed,
                     "budgets": budgets, "family": a.family, "propagation": a.propagation, "env": ENV,
                     "start_obs": obs.tolist()},
        "budgets": {}, "audit": {}, "timing": [], "notes": NOTES, "build_errors": {},
    }
    entries: list[Entry] = []
    for b in budgets:
        fams = {"native": [BUDGETS[b]["family"]], "cem": ["cem"], "icem": ["icem"], "both": ["cem", "icem"]}[a.family]
        info = {"source": BUDGETS[b]["source"], "recede_config": _config(b, fams[0], a.propagation).to_dict(),
                "entries": {}}
        for fam in fams:
            info["entries"][fam] = {}
            try:
                r = RecedeEntry(b, fam, a.seed, a.propagation)
                entries.append(r)
                info["entries"][fam]["recede"] = r.description
            except Exception as ex:  # noqa: BLE001
                res["build_errors"][f"{b}:{fam}:recede"] = f"{type(ex).__name__}: {ex}"
                log(f"build {b}:{fam}:recede FAILED: {ex}")
                traceback.print_exc()
                continue
            try:
                mb = MbrlEntry(b, fam, a.seed, r)
                entries.append(mb)
                info["entries"][fam]["mbrl"] = mb.description
                log(f"built {b}:{fam} (weights copied, max |output diff| {mb.max_abs_diff:.1e})")
            except Exception as ex:  # noqa: BLE001
                res["build_errors"][f"{b}:{fam}:mbrl"] = f"{type(ex).__name__}: {ex}"
                log(f"build {b}:{fam}:mbrl FAILED: {ex}")
                traceback.print_exc()
        res["budgets"][b] = info
    for t in threads:
        log(f"torch threads {t}: {len(entries)} entries, {warmup} warm-up + {calls} timed calls each")
        block = run_threads(entries, obs, threads=t, calls=calls, warmup=warmup, seed=a.seed, audits=res["audit"],
                            log=log)
        res["timing"].append(block)
        for key, e in block["entries"].items():
            log(f"    {key:34s} {e['median_ms']:10.2f} ms  (IQR {e['q25_ms']:.2f}-{e['q75_ms']:.2f}; "
                f"bad actions {e['bad_action_calls']}/{e['calls']})")
        for key, pr in block["pairs"].items():
            log(f"    pair {key:29s} mbrl/recede {pr['mbrl_over_recede_paired_median']:.2f}x (paired), "
                f"{pr['mbrl_over_recede_of_medians']:.2f}x (of medians)")
    res["budget_check"] = {}
    for e in entries:
        if e.lib == "recede" and f"{e.budget}:{e.family}:mbrl" in res["audit"] and e.key in res["audit"]:
            r, mb = res["audit"][e.key], res["audit"][f"{e.budget}:{e.family}:mbrl"]
            res["budget_check"][f"{e.budget}:{e.family}"] = {
                "recede": r, "mbrl": mb, "candidates_rel_diff": (mb["candidates"] - r["candidates"]) / r["candidates"]}
            log(f"budget check {e.budget}:{e.family}: candidates/call recede {r['candidates']} mbrl "
                f"{mb['candidates']}; model rows/call recede {r['model_rows']} mbrl {mb['model_rows']}; "
                f"model steps recede {r['model_calls']} mbrl {mb['model_calls']}")
    try:
        res["machine"]["loadavg_at_end"] = os.getloadavg()
    except OSError:
        pass
    base.parent.mkdir(parents=True, exist_ok=True)
    Path(f"{base}.json").write_text(json.dumps(res, indent=1, default=str) + "\n")
    Path(f"{base}.md").write_text(markdown(res))
    log(f"wrote {base}.json and {base}.md")
    ok = not res["build_errors"] and all(not blk["errors"] for blk in res["timing"]) and all(
        e["bad_action_calls"] == 0 for blk in res["timing"] for e in blk["entries"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
