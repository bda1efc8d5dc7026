#!/usr/bin/env bash
# Build the environment for benchmarks/mcts_speed.py: recede + mctx (JAX, CPU) + LightZero in ONE venv,
# so that the libraries run interleaved in one process.
#
#   bash benchmarks/setup_mcts_peers.sh [VENV_DIR]        (default: ../bench-mcts-venv, beside the repo)
#
# Rules (see shared/PEERS.md):
#  * torch goes in first (CPU build, torch==2.13.0); nothing after it may replace it.
#  * A plain `pip install lightzero` replaces torch with an older CUDA build (DI-engine pins
#    setuptools<=66.1.1), so LightZero and DI-engine go in with --no-deps, and their dependencies are
#    the lines of shared/lightzero_pins.txt, each with --no-deps (torch, CUDA and setuptools left out).
#    LightZero holds numpy below 2 (numpy==1.26.4 is in the pins).
#  * mctx and jax/jaxlib (CPU) go in last, constrained to that numpy, so pip picks a jax that accepts it.
#  * recede itself is installed editable with --no-deps, plus numba (its MCTS walk).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${1:-$REPO/../bench-mcts-venv}"
PINS="${PINS:-$REPO/../shared/lightzero_pins.txt}"
PY="${PYTHON:-python3}"

"$PY" -m venv "$VENV"
PIP="$VENV/bin/pip"
"$PIP" install --upgrade pip wheel
"$PIP" install torch==2.13.0
# LightZero and its engine without their pins, then every pinned dependency without its own
"$PIP" install --no-deps LightZero==0.2.0 DI-engine==0.5.3
grep -v -iE '^(torch|nvidia|setuptools|triton)' "$PINS" | sed '/^\s*$/d' > "$VENV/lightzero_pins.txt"
"$PIP" install --no-deps -r "$VENV/lightzero_pins.txt"
# mctx on CPU JAX, held to LightZero's numpy
"$PIP" install "numpy==1.26.4" mctx jax jaxlib
# recede (editable, no deps) and what its search needs
"$PIP" install numba "gymnasium>=1.0" click rich safetensors
"$PIP" install --no-deps -e "$REPO"
# check: every library imports in the same interpreter and torch is still the CPU build
"$VENV/bin/python" - <<'PY'
import torch, numpy, jax, mctx
from lzero.mcts import MuZeroMCTSCtree
from lzero.mcts.ctree.ctree_muzero import mz_tree
import recede.planners.mcts as rm
print("torch", torch.__version__, "cuda", torch.version.cuda, "numpy", numpy.__version__)
print("jax", jax.__version__, "devices", jax.devices(), "mctx", getattr(mctx, "__version__", "?"))
assert torch.version.cuda is None, "a CUDA torch got in"
print("recede mcts:", rm.__all__)
PY
