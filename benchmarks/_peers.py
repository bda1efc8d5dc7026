"""Workloads and one small adapter per planning library, for ``planner_speed.py``.

Every adapter is built by ``make(workload, ...)`` and is an object with

* ``step(states[B, S]) -> actions[B, A]``: one planning step (the whole iteration budget) for B problems;
* ``reset()``: forget the warm start (start of a closed-loop episode).

All libraries see the same dynamics, the same reward and the same budget (samples, horizon,
iterations, elites, temperature, noise scale, bounds). The objective every planner maximises is
``sum_{t<H} r(s_t, a_t, s_{t+1})`` (undiscounted), plus ``V(s_H)`` where recede is given a terminal value.

Peer-specific choices (what each library can and cannot express) are written next to each adapter and
collected in ``NOTES`` so that the results file carries them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import nn

Tensor = torch.Tensor


# ----------------------------------------------------------------------------------------- workloads
@dataclass(frozen=True)
class Workload:
    """One planning problem family, batched: ``step(s[..., S], a[..., A]) -> s'``, ``reward(s, a, s') -> [...]``."""

    name: str
    state_dim: int
    action_dim: int
    step: Callable[[Tensor, Tensor], Tensor]
    reward: Callable[[Tensor, Tensor, Tensor], Tensor]
    low: tuple[float, ...]
    high: tuple[float, ...]
    samples: int
    horizon: int
    cem_iterations: int
    mppi_iterations: int
    elites: int
    temperature: float
    noise_std: float  # MPPI noise / CEM initial std, in action units (a quarter of the action range)
    start: Tensor  # [B, S] start states for the speed runs
    description: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def batch(self) -> int:
        return int(self.start.shape[0])

    def rollout_return(self, s0: Tensor, actions: Tensor) -> Tensor:
        """Reference objective: s0 [..., S] broadcast against actions [..., N, H, A] -> returns [..., N]."""
        s = s0.unsqueeze(-2).expand(*actions.shape[:-2], self.state_dim)
        ret = torch.zeros(actions.shape[:-2], dtype=actions.dtype)
        for t in range(actions.shape[-2]):
            a = actions[..., t, :]
            s2 = self.step(s, a)
            ret = ret + self.reward(s, a, s2)
            s = s2
        return ret


def _mlp_workload(seed: int = 0) -> Workload:
    S, A, W = 17, 6, 200
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Linear(S + A, W), nn.SiLU(),
        nn.Linear(W, W), nn.SiLU(),
        nn.Linear(W, W), nn.SiLU(),
        nn.Linear(W, W), nn.SiLU(),
        nn.Linear(W, S),
    )
    for p in net.parameters():
        p.requires_grad_(False)
    net.eval()

    def step(s: Tensor, a: Tensor) -> Tensor:
        return s + net(torch.cat([s, a], dim=-1))

    def reward(s: Tensor, a: Tensor, s2: Tensor) -> Tensor:
        return -(s2 * s2).sum(-1) - 0.1 * (a * a).sum(-1)

    start = torch.randn(1, S, generator=g)
    return Workload(
        name="A", state_dim=S, action_dim=A, step=step, reward=reward,
        low=(-1.0,) * A, high=(1.0,) * A, samples=500, horizon=30, cem_iterations=5, mppi_iterations=5,
        elites=50, temperature=1.0, noise_std=0.5, start=start,
        description="random MLP dynamics 17+6 -> 4x200 SiLU -> delta 17; r = -|s'|^2 - 0.1|a|^2; "
        "500 samples, H 30, 5 iterations (CEM 50 elites, MPPI temperature 1), a in [-1, 1]",
        extra={"net": net},
    )


# Pendulum-v1 exactly as gymnasium writes it (g=10, m=1, l=1, dt=0.05).
PENDULUM = dict(g=10.0, m=1.0, l=1.0, dt=0.05, max_speed=8.0, max_torque=2.0)


def angle_normalize(x: Tensor) -> Tensor:
    return ((x + math.pi) % (2 * math.pi)) - math.pi


def pendulum_step(s: Tensor, a: Tensor) -> Tensor:
    """s [..., 2] = (theta, thetadot), a [..., 1] -> s' [..., 2]; gymnasium's Pendulum-v1 ``step``."""
    g, m, l, dt = PENDULUM["g"], PENDULUM["m"], PENDULUM["l"], PENDULUM["dt"]
    th, thdot = s[..., 0], s[..., 1]
    u = a[..., 0].clamp(-PENDULUM["max_torque"], PENDULUM["max_torque"])
    newthdot = thdot + (3 * g / (2 * l) * torch.sin(th) + 3.0 / (m * l**2) * u) * dt
    newthdot = newthdot.clamp(-PENDULUM["max_speed"], PENDULUM["max_speed"])
    newth = th + newthdot * dt
    return torch.stack([newth, newthdot], dim=-1)


def pendulum_reward(s: Tensor, a: Tensor, s2: Tensor) -> Tensor:
    """gymnasium's reward: a function of the state *before* the step and the (clipped) torque."""
    u = a[..., 0].clamp(-PENDULUM["max_torque"], PENDULUM["max_torque"])
    th, thdot = s[..., 0], s[..., 1]
    return -(angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2)


def _pendulum_workload(batch: int, seed: int = 0) -> Workload:
    g = torch.Generator().manual_seed(seed)
    if batch == 1:
        start = torch.tensor([[math.pi, 0.0]])
    else:
        th = (torch.rand(batch, generator=g) * 2 - 1) * math.pi
        thdot = (torch.rand(batch, generator=g) * 2 - 1)
        start = torch.stack([th, thdot], -1)
        start[0] = torch.tensor([math.pi, 0.0])
    return Workload(
        name="B" if batch == 1 else f"B{batch}", state_dim=2, action_dim=1,
        step=pendulum_step, reward=pendulum_reward, low=(-2.0,), high=(2.0,),
        samples=1000, horizon=20, cem_iterations=5, mppi_iterations=1, elites=100, temperature=1.0,
        noise_std=1.0, start=start,
        description=f"exact Pendulum-v1 dynamics, {batch} problem(s); 1000 samples, H 20; "
        "MPPI 1 iteration (temperature 1, noise std 1), CEM 5 iterations 100 elites; u in [-2, 2]",
    )


def workloads() -> dict[str, Workload]:
    return {"A": _mlp_workload(), "B": _pendulum_workload(1), "B64": _pendulum_workload(64)}


# ------------------------------------------------------------------------------------------ adapters
class Adapter:
    """``step(states[B, S]) -> actions[B, A]`` plus ``reset()``; subclasses fill ``_step``."""

    lib = "?"
    algo = "?"
    batched = True  # False: the library plans one problem at a time and the adapter loops over B

    def __init__(self, wl: Workload):
        self.wl = wl

    def reset(self) -> None:  # pragma: no cover - overridden
        pass

    @torch.inference_mode()
    def step(self, states: Tensor) -> Tensor:
        return self._step(states)

    def _step(self, states: Tensor) -> Tensor:  # pragma: no cover - overridden
        raise NotImplementedError


# ---- recede --------------------------------------------------------------------------------------
class RecedeAdapter(Adapter):
    lib = "recede"

    def __init__(self, wl: Workload, algo: str = "MPPI", *, batch: int | None = None, seed: int = 0,
                 compile: bool = True, horizon: int | None = None, terminal_value=None, warm_start: bool = True,
                 samples: int | None = None, **planner_kw):
        super().__init__(wl)
        import recede

        self.algo = algo + ("" if compile else "(eager)")
        self.batch = batch or wl.batch
        H = horizon or wl.horizon
        model = recede.FunctionModel(step=wl.step, reward=wl.reward)
        # recede's Objective takes terminal_value=False for "none" (True would use model.value)
        self.objective = recede.Objective(model, horizon=H, discount=1.0, compile=compile,
                                          terminal_value=terminal_value if terminal_value is not None else False)
        self.warm_start = warm_start
        common = dict(horizon=H, samples=samples or wl.samples, action_low=list(wl.low), action_high=list(wl.high),
                      seed=seed)
        if algo == "MPPI":
            self.planner = recede.MPPI(iterations=wl.mppi_iterations, temperature=wl.temperature,
                                       noise_std=wl.noise_std, **common, **planner_kw)
        elif algo == "CEM":
            self.planner = recede.CEM(iterations=wl.cem_iterations, elites=wl.elites, **common, **planner_kw)
        elif algo == "ICEM":
            self.planner = recede.ICEM(iterations=wl.cem_iterations, elites=wl.elites, **common, **planner_kw)
        else:
            raise ValueError(f"recede algo must be MPPI, CEM or ICEM, got {algo!r}")
        self.reset()

    def reset(self) -> None:
        self.state = self.planner.init(batch_size=self.batch)

    def _step(self, states: Tensor) -> Tensor:
        f = self.objective.bind(states)
        result = self.planner.plan(f, self.state)
        self.state = self.planner.shift(result.state) if self.warm_start else self.planner.init(self.batch)
        return result.action


# ---- pytorch-mppi --------------------------------------------------------------------------------
class PytorchMPPIAdapter(Adapter):
    """pytorch_mppi.MPPI (B = 1) or pytorch_mppi.MPPI_Batched (B > 1).

    * One ``command()`` is one MPPI iteration: k iterations = one shifting call + k-1 non-shifting calls.
    * Its running cost sees only the state *after* the step, so the state is augmented with the step's
      reward (nx = S + 1) to give it exactly the same objective as the other libraries.
    * ``MPPI_Batched`` shares one noise draw across the B problems (its design), and cannot iterate
      beyond one call per problem any differently.
    * Its cost includes the standard MPPI control-cost term lambda * U^T Sigma^-1 eps (no setting removes it).
    """

    lib = "pytorch-mppi"
    algo = "MPPI"

    def __init__(self, wl: Workload, *, batch: int | None = None, seed: int = 0, iterations: int | None = None):
        super().__init__(wl)
        import pytorch_mppi

        self.batch = batch or wl.batch
        self.iterations = iterations or wl.mppi_iterations
        self.seed = seed
        S, A = wl.state_dim, wl.action_dim

        def dynamics(xs: Tensor, u: Tensor) -> Tensor:
            s = xs[..., :S]
            s2 = wl.step(s, u)
            return torch.cat([s2, wl.reward(s, u, s2).unsqueeze(-1)], dim=-1)

        def running_cost(xs: Tensor, u: Tensor) -> Tensor:
            return -xs[..., S]

        kw = dict(dynamics=dynamics, running_cost=running_cost, nx=S + 1,
                  noise_sigma=torch.eye(A) * wl.noise_std**2, num_samples=wl.samples, horizon=wl.horizon,
                  lambda_=wl.temperature, u_min=torch.tensor(wl.low), u_max=torch.tensor(wl.high))
        torch.manual_seed(seed)
        if self.batch == 1:
            self.ctrl = pytorch_mppi.MPPI(**kw)
        else:
            self.ctrl = pytorch_mppi.MPPI_Batched(num_envs=self.batch, **kw)

    def reset(self) -> None:
        torch.manual_seed(self.seed)
        self.ctrl.reset()

    def _step(self, states: Tensor) -> Tensor:
        xs = torch.cat([states, torch.zeros(states.shape[0], 1)], dim=-1)
        if self.batch == 1:
            x = xs[0]
            a = self.ctrl.command(x, shift_nominal_trajectory=True)
            for _ in range(self.iterations - 1):
                a = self.ctrl.command(x, shift_nominal_trajectory=False)
            return a.reshape(1, -1)
        a = self.ctrl.command(xs, shift_nominal_trajectory=True)
        for _ in range(self.iterations - 1):
            a = self.ctrl.command(xs, shift_nominal_trajectory=False)
        return a.reshape(self.batch, -1)


# ---- torchrl -------------------------------------------------------------------------------------
def _torchrl_env(wl: Workload):
    from tensordict import TensorDict
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.envs import EnvBase

    class FunctionEnv(EnvBase):
        """A stateless, batch-unlocked torchrl env around the workload's step and reward."""

        def __new__(cls, *args, **kwargs):
            return super().__new__(cls, *args, _batch_locked=False, **kwargs)

        def __init__(self):
            super().__init__(device="cpu", batch_size=torch.Size([]))
            self.observation_spec = Composite(observation=Unbounded((wl.state_dim,)))
            self.action_spec = Bounded(low=torch.tensor(wl.low), high=torch.tensor(wl.high),
                                       shape=(wl.action_dim,))
            self.reward_spec = Unbounded((1,))

        def _reset(self, td):
            shape = td.shape if td is not None else self.batch_size
            return TensorDict({"observation": torch.zeros(*shape, wl.state_dim),
                               "done": torch.zeros(*shape, 1, dtype=torch.bool),
                               "terminated": torch.zeros(*shape, 1, dtype=torch.bool)}, shape)

        def _step(self, td):
            s, a = td["observation"], td["action"]
            s2 = wl.step(s, a)
            r = wl.reward(s, a, s2)
            done = torch.zeros(*td.shape, 1, dtype=torch.bool)
            return TensorDict({"observation": s2, "reward": r.unsqueeze(-1), "done": done,
                               "terminated": done.clone()}, td.shape)

        def _set_seed(self, seed):
            torch.manual_seed(seed)

    return FunctionEnv()


class _ReturnToGo(nn.Module):
    """An 'advantage module' for torchrl's MPPIPlanner: the undiscounted return-to-go of each imagined
    step, so that advantage[..., 0] is the candidate's return (what MPPI weights by). With
    ``baseline=True`` the best candidate's return is subtracted (same weights in exact arithmetic; it
    is the max-subtraction torchrl's MPPI omits, done from the outside)."""

    def __init__(self, baseline: bool):
        super().__init__()
        self.baseline = baseline

    def forward(self, td):
        r = td.get(("next", "reward"))  # [*B, N, H, 1]
        rtg = r.flip(-2).cumsum(-2).flip(-2)
        if self.baseline:
            rtg = rtg - rtg[..., :1, :].amax(dim=-3, keepdim=True)
        td.set("advantage", rtg)
        return td


class TorchRLAdapter(Adapter):
    """torchrl.modules.planners.CEMPlanner / MPPIPlanner.

    * Neither warm-starts: every call starts from mean 0, std 1 (std in action units, no setting).
    * Candidates are clipped to the bounds by the action spec's ``project``.
    * MPPIPlanner weights the top_k candidates by exp(temperature * advantage) (temperature is an
      inverse temperature) without subtracting the maximum; here top_k = all samples and the advantage
      is the return-to-go (``_ReturnToGo``), so it is MPPI that also refits its std. ``MPPI`` is that
      as torchrl computes it (NaN once every return is below about -100); ``MPPI(+baseline)`` subtracts
      the best return in the advantage module, a user-side fix.
    """

    lib = "torchrl"

    def __init__(self, wl: Workload, algo: str = "CEM", *, batch: int | None = None, seed: int = 0,
                 baseline: bool = False):
        super().__init__(wl)
        from tensordict import TensorDict
        from torchrl.modules.planners import CEMPlanner, MPPIPlanner

        self._TD = TensorDict
        self.batch = batch or wl.batch
        self.seed = seed
        self.env = _torchrl_env(wl)
        if algo == "CEM":
            self.algo = "CEM"
            self.planner = CEMPlanner(self.env, planning_horizon=wl.horizon, optim_steps=wl.cem_iterations,
                                      num_candidates=wl.samples, top_k=wl.elites)
        elif algo == "MPPI":
            self.algo = "MPPI(+baseline)" if baseline else "MPPI"
            self.planner = MPPIPlanner(self.env, _ReturnToGo(baseline), temperature=1.0 / wl.temperature,
                                       planning_horizon=wl.horizon, optim_steps=wl.mppi_iterations,
                                       num_candidates=wl.samples, top_k=wl.samples)
        else:
            raise ValueError(algo)
        torch.manual_seed(seed)

    def reset(self) -> None:
        torch.manual_seed(self.seed)

    def _step(self, states: Tensor) -> Tensor:
        B = states.shape[0]
        done = torch.zeros(B, 1, dtype=torch.bool)
        td = self._TD({"observation": states, "done": done, "terminated": done.clone()}, [B])
        return self.planner(td)["action"]


# ---- mbrl-lib ------------------------------------------------------------------------------------
class MbrlAdapter(Adapter):
    """mbrl.planning.TrajectoryOptimizer around CEMOptimizer or MPPIOptimizer (mbrl-lib 0.2.0).

    * One problem at a time: B > 1 loops over B independent TrajectoryOptimizers.
    * The objective is a plain function of the population [N, H, A] (the workload's own rollout), as
      mbrl's ``TrajectoryOptimizer.optimize(trajectory_eval_fn)`` takes it.
    * CEM: alpha (momentum) 0.1 as in mbrl's configs, returns the best sample seen (its default,
      ``return_mean_elites=False``); default sampling is a truncated normal whose variance narrows near
      the bounds; ``clipped_normal=True`` samples N(mean, std) and clips.
    * MPPI: gamma (its inverse temperature) = 1/temperature, beta = 1 (no temporal noise filtering);
      its ``sigma`` has no effect (the scaled noise is overwritten by unit truncated-normal noise), and it
      keeps its own shifted mean as warm start. NaN returns become -1e-10 (i.e. near the best) in both.
    """

    lib = "mbrl"
    batched = False

    def __init__(self, wl: Workload, algo: str = "CEM", *, batch: int | None = None, seed: int = 0,
                 clipped_normal: bool = False):
        super().__init__(wl)
        import numpy as np
        import omegaconf
        from mbrl.planning import TrajectoryOptimizer

        self.batch = batch or wl.batch
        self.seed = seed
        if algo == "CEM":
            self.algo = "CEM(clipped_normal)" if clipped_normal else "CEM"
            cfg = dict(_target_="mbrl.planning.CEMOptimizer", num_iterations=wl.cem_iterations,
                       elite_ratio=wl.elites / wl.samples, population_size=wl.samples, alpha=0.1,
                       device="cpu", lower_bound="???", upper_bound="???", return_mean_elites=False,
                       clipped_normal=clipped_normal)
        elif algo == "MPPI":
            self.algo = "MPPI"
            cfg = dict(_target_="mbrl.planning.MPPIOptimizer", num_iterations=wl.mppi_iterations,
                       population_size=wl.samples, gamma=1.0 / wl.temperature, sigma=wl.noise_std, beta=1.0,
                       lower_bound="???", upper_bound="???", device="cpu")
        else:
            raise ValueError(algo)
        self.opts = [
            TrajectoryOptimizer(omegaconf.OmegaConf.create(cfg), np.array(wl.low, dtype=np.float32),
                                np.array(wl.high, dtype=np.float32), planning_horizon=wl.horizon,
                                replan_freq=1, keep_last_solution=True)
            for _ in range(self.batch)
        ]
        torch.manual_seed(seed)

    def reset(self) -> None:
        torch.manual_seed(self.seed)
        for opt in self.opts:
            opt.reset()
            inner = opt.optimizer
            if hasattr(inner, "mean") and not hasattr(inner, "elite_num"):  # MPPI keeps its own mean
                inner.mean.zero_()

    def _step(self, states: Tensor) -> Tensor:
        wl = self.wl
        out = []
        for b, opt in enumerate(self.opts):
            s0 = states[b]
            seq = opt.optimize(lambda acts, s0=s0: wl.rollout_return(s0, acts))
            out.append(torch.as_tensor(seq[0]))
        return torch.stack(out).float()


# ------------------------------------------------------------------------------------------ registry
# name -> (factory(workload, batch=..., seed=...) -> Adapter). Keys are "lib:algo".
def registry() -> dict[str, Callable[..., Adapter]]:
    return {
        "recede:MPPI": lambda wl, **kw: RecedeAdapter(wl, "MPPI", **kw),
        "recede:CEM": lambda wl, **kw: RecedeAdapter(wl, "CEM", **kw),
        "recede:ICEM": lambda wl, **kw: RecedeAdapter(wl, "ICEM", **kw),
        "recede:MPPI(eager)": lambda wl, **kw: RecedeAdapter(wl, "MPPI", compile=False, **kw),
        "recede:CEM(eager)": lambda wl, **kw: RecedeAdapter(wl, "CEM", compile=False, **kw),
        "pytorch-mppi:MPPI": lambda wl, **kw: PytorchMPPIAdapter(wl, **kw),
        "torchrl:CEM": lambda wl, **kw: TorchRLAdapter(wl, "CEM", **kw),
        "torchrl:MPPI": lambda wl, **kw: TorchRLAdapter(wl, "MPPI", **kw),
        "torchrl:MPPI(+baseline)": lambda wl, **kw: TorchRLAdapter(wl, "MPPI", baseline=True, **kw),
        "mbrl:CEM": lambda wl, **kw: MbrlAdapter(wl, "CEM", **kw),
        "mbrl:CEM(clipped_normal)": lambda wl, **kw: MbrlAdapter(wl, "CEM", clipped_normal=True, **kw),
        "mbrl:MPPI": lambda wl, **kw: MbrlAdapter(wl, "MPPI", **kw),
    }


NOTES = {
    "pytorch-mppi": PytorchMPPIAdapter.__doc__,
    "torchrl": TorchRLAdapter.__doc__,
    "mbrl": MbrlAdapter.__doc__,
}
