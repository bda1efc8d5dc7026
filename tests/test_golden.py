"""Golden files: a planner's results on a fixed seed and a fixed problem, so a refactor shows every change
of behaviour. Two planning steps each (the second from the shifted warm start).

Regenerate after an intended change with ``RECEDE_REGEN_GOLDEN=1 python -m pytest tests/test_golden.py``
and review the diff of ``tests/golden/*.json``.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from conftest import check_golden

from recede import CEM, ICEM, MPPI, Objective
from recede.models.oracles import PendulumModel

TOL = 1e-5

BOUNDS = dict(horizon=6, action_low=-2.0, action_high=2.0, seed=0)
PLANNERS = {
    "cem": lambda: CEM(samples=32, iterations=3, elites=4, momentum=0.1, **BOUNDS),
    "mppi": lambda: MPPI(samples=32, iterations=2, temperature=0.5, **BOUNDS),
    "icem": lambda: ICEM(samples=32, iterations=3, elites=4, **BOUNDS),
}


def _plain(x):
    if isinstance(x, torch.Tensor):
        return {"shape": list(x.shape), "values": x.detach().double().reshape(-1).tolist()}
    if dataclasses.is_dataclass(x):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    return x


def _record(name: str) -> dict:
    planner = PLANNERS[name]()
    starts = torch.tensor([[3.0, 0.0], [-0.7, 1.5]])
    f = Objective(PendulumModel(), horizon=6, discount=0.99).bind(starts)
    state, steps = planner.init(2), []
    for _ in range(2):
        result = planner.plan(f, state)
        steps.append(_plain(result))
        state = planner.shift(result.state)
    return {"planner": name, "problem": "Pendulum-v1 oracle, starts [[3, 0], [-0.7, 1.5]], H=6, discount 0.99",
            "steps": steps}


def _compare(got, want, where: str) -> None:
    if isinstance(want, dict) and set(want) == {"shape", "values"}:
        assert got["shape"] == want["shape"], f"{where}: shape {got['shape']} != golden {want['shape']}"
        torch.testing.assert_close(torch.tensor(got["values"], dtype=torch.float64),
                                   torch.tensor(want["values"], dtype=torch.float64), rtol=TOL, atol=TOL,
                                   msg=lambda m: f"{where}: {m}")
    elif isinstance(want, dict):
        assert set(got) == set(want), f"{where}: fields {sorted(got)} != golden {sorted(want)}"
        for k in want:
            _compare(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), f"{where}: {len(got)} items != golden {len(want)}"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _compare(g, w, f"{where}[{i}]")
    else:
        assert got == want, f"{where}: {got!r} != golden {want!r}"


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_golden_plan_result(name: str) -> None:
    check_golden(f"{name}_pendulum.json", _record(name), lambda got, saved: _compare(got, saved, name),
                 "test_golden.py")
