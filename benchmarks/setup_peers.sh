#!/usr/bin/env bash
# Build the side-by-side benchmark environment: recede + pytorch-mppi + torchrl + mbrl-lib in ONE venv.
#
#   bash benchmarks/setup_peers.sh [VENV_DIR]        (default: ../bench-venv, i.e. beside the repo)
#
# Rules this script follows (see shared/PEERS.md):
#  * torch goes in first (CPU build, torch==2.13.0); nothing after it may replace it, so every peer that
#    would pull torch (or a CUDA build of it) is installed with --no-deps plus its needed deps by hand.
#  * mbrl-lib 0.2.0 pins gymnasium==0.26.3 and hydra-core==1.0.3 (crashes on Python 3.11). Its planning
#    module only needs numpy, torch, omegaconf and hydra (for hydra.utils.instantiate), so mbrl goes in
#    with --no-deps and hydra-core 1.3.2 / omegaconf 2.3.0; gymnasium stays at recede's >=1.0.
#  * recede itself is installed editable with --no-deps (its deps are listed here explicitly).
#  * afterwards `pip check` still lists mbrl's unmet pins (gymnasium 0.26.3, hydra-core 1.0.3, omegaconf<2.1,
#    jupyter, pytest, sk-video, imageio); none of them is imported by mbrl.planning, which is all we use.
#  * rerunnable: an existing VENV_DIR is reused and every step is idempotent.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${1:-$REPO/../bench-venv}"
PY="${PYTHON:-python3}"

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
PIP="$VENV/bin/pip"
"$PIP" install --upgrade pip wheel
"$PIP" install torch==2.13.0
# recede's own runtime deps
"$PIP" install numpy "gymnasium>=1.0" click rich matplotlib safetensors tensorboard numba
# pytorch-mppi (its autotune module needs cma, undeclared; arm_pytorch_utilities is its one real dep)
"$PIP" install --no-deps pytorch-mppi==0.9.1
"$PIP" install --no-deps arm-pytorch-utilities==0.5.0 pytorch-seed==0.2.0
"$PIP" install scipy cma
# torchrl + tensordict 0.15 (their deps minus torch)
"$PIP" install --no-deps torchrl==0.15.0 tensordict==0.15.7
"$PIP" install --no-deps hoptorch==0.1.4
"$PIP" install cloudpickle packaging importlib_metadata orjson "pyvers>=0.2.3,<0.3"
# mbrl-lib 0.2.0 without its pins; hydra 1.3.2 instead of 1.0.3
"$PIP" install --no-deps mbrl==0.2.0
"$PIP" install --no-deps hydra-core==1.3.2 omegaconf==2.3.0 antlr4-python3-runtime==4.9.3
"$PIP" install PyYAML termcolor tqdm
# recede (editable, no deps)
if [ -f "$REPO/pyproject.toml" ]; then
  "$PIP" install --no-deps -e "$REPO"
else
  echo "note: $REPO/pyproject.toml missing; recede not installed (rerun this script once it exists)" >&2
fi
# check: every library imports in the same interpreter and torch is still the CPU build
"$VENV/bin/python" - <<'PY'
import torch, pytorch_mppi, torchrl, tensordict, gymnasium
from torchrl.modules.planners import CEMPlanner, MPPIPlanner
from mbrl.planning import CEMOptimizer, MPPIOptimizer, TrajectoryOptimizer
import pytorch_mppi.mppi, mbrl
print("torch", torch.__version__, "cuda", torch.version.cuda)
print("mbrl", mbrl.__version__, "pytorch_mppi ok")
print("torchrl", torchrl.__version__, "tensordict", tensordict.__version__, "gymnasium", gymnasium.__version__)
assert torch.version.cuda is None, "a CUDA torch got in"
try:
    import recede; print("recede", getattr(recede, "__version__", "?"))
except ImportError as e:
    print("recede not importable yet:", e)
PY
