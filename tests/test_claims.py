"""The claims scripts of benchmarks/claims/ run end to end in their --quick mode (issue 16).

Each script is run as a user would (a subprocess, one seed, one torch thread) with its results redirected to a
temporary folder; the test checks that it wrote a JSON with provenance and the command, finite returns, and a PNG.
A script with an exact and a PETS part runs them one after the other (``--parts exact``, then ``--parts pets``): the
second run must keep the first one's results in the JSON and add its own.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {"claim2": "claim2_horizon_value.py", "claim3": "claim3_gradient_vs_sampling.py",
           "claim5": "claim5_sample_efficiency.py", "claim7": "claim7_smoothness.py"}
# claim 2's quick mode took 19 s on the loaded 2-core machine, the others 28-33 s each (about 6 s of CPU each):
# together past the 60 s a default run may spend, so those three run with -m slow. Their PETS parts (a quick
# ensemble trained for 2 episodes) add about 10 s of CPU each.
SLOW = {"claim3", "claim5", "claim7"}
EXACT_KEYS = {"claim3": ("budget", "many_starts", "gradient_norm_vs_horizon", "dimension_toy"), "claim5": ("tasks",),
              "claim7": ("steps", "budget", "planners", "mppi_variants", "traces_first_seed")}  # scripts with parts


def _numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _numbers(v)
    elif isinstance(x, float):
        yield x


def _run(claim: str, tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, RECEDE_CLAIMS_RESULTS=str(tmp_path), PYTHONPATH=str(ROOT / "src"), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "claims" / SCRIPTS[claim]), "--quick",
                           "--seeds", "0", *extra], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.mark.parametrize("claim", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c
                                   for c in sorted(SCRIPTS)])
def test_quick_mode_writes_results(claim, tmp_path):
    if claim in EXACT_KEYS:
        _run(claim, tmp_path, "--parts", "exact")
        exact = json.loads((tmp_path / f"{claim}_quick.json").read_text())
        assert "pets" not in exact
        proc = _run(claim, tmp_path, "--parts", "pets")
    else:
        proc = _run(claim, tmp_path)
    data = json.loads((tmp_path / f"{claim}_quick.json").read_text())
    assert data["quick"] is True and data["seeds"] == [0]
    assert data["command"].startswith(f"python benchmarks/claims/{SCRIPTS[claim]}")
    assert data["provenance"]["versions"]["torch"]
    assert data["todo"], "what is not measured yet is listed as TODO"
    if claim in EXACT_KEYS:
        assert all(data[k] == exact[k] for k in EXACT_KEYS[claim]), "the PETS run kept the exact part's results"
        pets = data["pets"]
        assert pets["run"]["command"].endswith("--parts pets") and pets["run"]["seeds"] == [0]
        assert pets["models"][0]["episodes"] == 2 and len(pets["models"][0]["training_returns"]) == 2
        assert not any("PETS" in t and "--parts pets" in t for t in data["todo"])
    values = list(_numbers({k: v for k, v in data.items() if k != "provenance"}))
    assert values and all(math.isfinite(v) for v in values if not math.isnan(v))
    assert (tmp_path / f"{claim}_quick.png").stat().st_size > 10_000
    assert "regenerate with" in proc.stdout
