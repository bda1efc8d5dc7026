"""Golden file of the one-task TD-MPC2 agent: parameter names and shapes, model outputs, training losses and
planned actions of a seeded debug-size agent on ``cartpole-balance``, so that the multi-task code shows it leaves
the one-task case unchanged (and that checkpoints of one-task runs still load: the same parameters).

Regenerate after an intended change with ``RECEDE_REGEN_GOLDEN=1 python -m pytest tests/test_tdmpc2_golden.py``
and review the diff of ``tests/golden/tdmpc2_single_task*.json``. ``RECEDE_GOLDEN_EXACT=1`` compares the numbers
bit for bit (same machine and torch build as the file was written with).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import check_golden

from recede.algos import TDMPC2, tdmpc2_preset

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# cartpole-balance: one action dim, episodic (a termination head); dmc:reacher-easy: two action dims, action
# repeat 2, no termination head
ENVS = {"cartpole-balance": "tdmpc2_single_task.json", "dmc:reacher-easy": "tdmpc2_single_task_reacher.json"}
EXACT = os.environ.get("RECEDE_GOLDEN_EXACT") == "1"


def _values(x: torch.Tensor) -> dict:
    return {"shape": list(x.shape), "values": x.detach().double().reshape(-1).tolist()}


def _outputs(model) -> dict:
    """The model's heads on fixed inputs."""
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(3, model.config.obs_dim, generator=g)
    action = torch.rand(3, model.config.action_dim, generator=g) * 2 - 1
    z = model.encode(obs)
    mu, sample, log_prob = model.pi(z, torch.Generator().manual_seed(4))
    out = {"z": z, "next_z": model.step(z, action), "reward": model.reward(z, action, None), "value": model.value(z),
           "q": model.q_values(z, action), "target_q": model.q_values(z, action, target=True),
           "pi_mean": mu, "pi_sample": sample, "pi_log_prob": log_prob}
    if model.config.episodic:
        out["termination_logits"] = model.termination_logits(z)
    return {k: _values(v) for k, v in out.items()}


LOSS_KEYS = ("consistency_loss", "reward_loss", "value_loss", "termination_loss", "pi_loss", "pi_entropy", "q_scale",
             "loss", "grad_norm")


def _record(env_name: str) -> dict:
    torch.manual_seed(0)
    steps = 80 if env_name.startswith("dmc:") else 40  # 40 agent steps (dmc: action repeat 2)
    cfg = tdmpc2_preset(env_name, "debug", steps=steps, seed_steps=40, max_episode_steps=20)
    agent = TDMPC2(env_name, config=cfg)
    params = {k: list(v.shape) for k, v in agent.model.state_dict().items()}
    with torch.no_grad():
        initial = _outputs(agent.model)
    rows = agent.learn()  # 40 random steps, then 40 updates at once
    last = [r for r in rows if r["kind"] != "eval"][-1]
    row = {k: last[k] for k in LOSS_KEYS if k in last and k != "q_scale"}
    final_eval = [r["ret"] for r in rows if r["kind"] == "eval"]
    updates = [{k: u[k] for k in LOSS_KEYS if k in u} for u in (agent.update() for _ in range(3))]
    with torch.no_grad():
        trained = _outputs(agent.model)
    env = agent.make_env()
    obs, _ = env.reset(seed=5)
    agent.reset(0)
    plans, elites = [], []
    agent.mpc.planner.callback = lambda i, info: elites.append(info["returns"].detach().clone())
    for _ in range(3):
        elites.clear()
        result = agent.mpc.plan(np.asarray(obs, dtype=np.float32))
        last = elites[-1]  # the elites' returns in the search's last iteration
        spread = float((last.max() - last.min()) / last.abs().mean().clamp_min(1e-12))
        explored = agent.act(obs, explore=True)
        plans.append({"actions": _values(result.actions), "predicted_return": _values(result.predicted_return),
                      "std": _values(result.plan.state.std), "explored": explored.astype(float).tolist(),
                      "elite_spread": spread})
        obs, *_ = env.step(explored)
    agent.mpc.planner.callback = None
    return {"problem": f"TDMPC2 debug preset on {env_name}, seed 0, 40 agent steps, seed_steps=40, "
                       "max_episode_steps=20",
            "parameters": params, "initial": initial, "first_row_losses": row, "updates": updates,
            "final_eval": final_eval, "trained": trained, "plans": plans,
            "evaluate": list(agent.evaluate(1, seed=7).returns)}


def _compare(got, want, where: str) -> None:
    if isinstance(want, dict) and set(want) == {"shape", "values"}:
        assert got["shape"] == want["shape"], f"{where}: shape {got['shape']} != golden {want['shape']}"
        _compare(got["values"], want["values"], where)
    elif isinstance(want, dict):
        assert set(got) == set(want), f"{where}: keys {sorted(got)} != golden {sorted(want)}"
        for k in want:
            _compare(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list) and want and isinstance(want[0], float):
        g, w = torch.tensor(got, dtype=torch.float64), torch.tensor(want, dtype=torch.float64)
        if EXACT:
            assert torch.equal(g, w), f"{where}: not bit-identical: {got} != {want}"
        else:
            torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-6, msg=lambda m: f"{where}: {m}")
    elif isinstance(want, list):
        assert len(got) == len(want), f"{where}: {len(got)} items != golden {len(want)}"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _compare(g, w, f"{where}[{i}]")
    elif isinstance(want, float):
        _compare([float(got)], [want], where)
    else:
        assert got == want, f"{where}: {got!r} != golden {want!r}"


FLAT = 1e-5  # a plan whose predicted return is this small searched a flat objective (a reward head still at ~0)
TIED = 1e-2  # ... and so did one whose elites' returns span less than this fraction of their size


def _well_posed(record: dict, golden: dict) -> tuple[dict, dict]:
    """``record`` and ``golden`` without the actions of plans that searched a flat objective, nor of the plans
    after one (they start from its warm start, in the state its action reached), nor the evaluation that acts by
    such plans.

    After 80 random env steps reacher-easy's sparse reward has never been seen, so its reward and Q heads predict
    ~1e-7 everywhere (``FLAT``); after 40 updates cartpole-balance's heads predict nearly the same return for every
    sequence, its 8 elites within 0.03-0.06 % of each other (``TIED``, measured on ``record``'s machine), and MPPI's
    weights are all but uniform. Either way the elites are picked by rounding: those plans' actions differ between
    CPUs with the same code (reacher's between two machines of this project, balance's third plan between two AMD
    EPYC machines of one torch build), and so does the return of an evaluation made of them. Their shapes and
    predicted returns are still compared, and so is everything else (parameters, model outputs, losses, the final
    evaluation of the training run)."""
    spreads = [plan.pop("elite_spread") for plan in record.get("plans", [])]
    for plan in golden.get("plans", []):  # a file regenerated with the spreads holds them too: this machine's decide
        plan.pop("elite_spread", None)
    flat = [i for i, plan in enumerate(golden.get("plans", []))
            if max(abs(v) for v in plan["predicted_return"]["values"]) < FLAT or spreads[i] < TIED]
    flat = list(range(flat[0], len(spreads))) if flat else []

    def strip(rec: dict) -> dict:
        plans = [{k: ({"shape": v["shape"], "values": []} if i in flat and k in ("actions", "std") else v)
                  for k, v in plan.items() if not (i in flat and k == "explored")}
                 for i, plan in enumerate(rec.get("plans", []))]
        out = {**rec, "plans": plans}
        if flat:  # an evaluation's return is made of such plans' actions
            out.pop("evaluate", None)
        return out

    return strip(record), strip(golden)


@pytest.mark.parametrize("env_name", sorted(ENVS))
def test_one_task_tdmpc2_matches_its_golden_file(env_name):
    if env_name.startswith("dmc:"):
        pytest.importorskip("dm_control")
    check_golden(ENVS[env_name], _record(env_name), lambda got, saved: _compare(*_well_posed(got, saved), env_name),
                 Path(__file__).name)
