"""Shared problems and planner factories for the objective, planner and MPC tests."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import pytest
import torch
from hypothesis import settings

import recede
from recede.models.oracles import LinearQuadratic, PendulumModel

settings.register_profile("default", max_examples=25)
settings.register_profile("thorough", max_examples=400)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

# Under pytest-xdist (the README's `-n 2`) each worker, and each process a test starts, keeps to one intra-op thread:
# two workers of two threads each would oversubscribe two cores, which slows eager torch many-fold.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def one_torch_thread():
    """One intra-op thread for a module of tiny-model tests: faster on a shared machine, reproducible reductions."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


PLANNERS = ["rs", "cem", "icem", "mppi", "grad", "refined"]
SAMPLERS = ["rs", "cem", "icem", "mppi"]


def make_planner(
    name: str,
    *,
    horizon: int,
    action_low: float | Sequence[float] = -1.0,
    action_high: float | Sequence[float] = 1.0,
    action_dim: int | None = None,
    samples: int = 32,
    iterations: int = 3,
    seed: int | None = 0,
    **extra,
):
    """A small planner of each kind with settings spelled alike (``extra`` goes to the constructor)."""
    kw = dict(horizon=horizon, action_low=action_low, action_high=action_high, action_dim=action_dim, seed=seed)
    elites = max(2, samples // 8)
    if name == "rs":
        return recede.RandomShooting(samples=samples, iterations=iterations, **kw, **extra)
    if name == "cem":
        return recede.CEM(samples=samples, iterations=iterations, elites=elites, **kw, **extra)
    if name == "icem":
        return recede.ICEM(samples=samples, iterations=iterations, elites=elites, **kw, **extra)
    if name == "mppi":
        return recede.MPPI(samples=samples, iterations=iterations, **kw, **extra)
    if name == "grad":
        return recede.GradientPlanner(samples=max(2, samples // 8), iterations=iterations, **kw, **extra)
    if name == "refined":
        inner = recede.CEM(samples=samples, iterations=iterations, elites=elites, **kw)
        return recede.GradientRefined(inner, steps=3, **extra)
    raise KeyError(name)


def plan_once(planner, objective: Callable[[torch.Tensor], torch.Tensor], batch_size: int, **init_kw):
    """One planning step from a fresh warm start."""
    return planner.plan(objective, planner.init(batch_size, **init_kw))


@pytest.fixture
def lq() -> LinearQuadratic:
    """A double integrator with a terminal cost: its optimum is known exactly (Riccati)."""
    return LinearQuadratic.double_integrator(dt=0.1, q=1.0, r=0.1, qf=10.0)


@pytest.fixture
def lq_starts() -> torch.Tensor:
    """Three start states ``[B=3, S=2]``."""
    return torch.tensor([[1.0, 0.0], [-0.5, 1.0], [0.3, -0.8]])


@pytest.fixture
def pendulum() -> PendulumModel:
    return PendulumModel()


def pendulum_starts(b: int, seed: int = 0) -> torch.Tensor:
    """``b`` random pendulum states ``[b, 2]`` (angle anywhere, moderate speed)."""
    g = torch.Generator().manual_seed(seed)
    theta = (torch.rand(b, generator=g) * 2 - 1) * torch.pi
    speed = (torch.rand(b, generator=g) * 2 - 1) * 2.0
    return torch.stack([theta, speed], dim=-1)


GOLDEN_DIR = __import__("pathlib").Path(__file__).parent / "golden"


def check_golden(name: str, got: dict, compare: Callable[[dict, dict], None], test_file: str) -> None:
    """Compare ``got`` (a JSON-able record) with ``tests/golden/<name>`` through ``compare(got, saved)``; with
    ``RECEDE_REGEN_GOLDEN=1`` rewrite the file instead (atomically) and skip."""
    import json

    path = GOLDEN_DIR / name
    got = json.loads(json.dumps(got))
    if os.environ.get("RECEDE_REGEN_GOLDEN") == "1":
        GOLDEN_DIR.mkdir(exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(got, indent=1) + "\n")
        tmp.replace(path)
        pytest.skip(f"regenerated {path.name}")
    if not path.exists():
        pytest.fail(f"{path} is missing: run RECEDE_REGEN_GOLDEN=1 python -m pytest tests/{test_file}")
    compare(got, json.loads(path.read_text()))
