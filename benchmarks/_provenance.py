"""What every result file records about how it was made: the git commit, the library versions, the machine.

``provenance()`` is called by each benchmark script when it writes its JSON, so a reader can tell which code,
which libraries and which machine (and how busy it was) produced a figure.
"""

from __future__ import annotations

import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["provenance"]

_ROOT = Path(__file__).resolve().parents[1]
_BASE = ("recede", "torch", "numpy", "gymnasium", "dm_control", "mujoco", "numba")


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=_ROOT, capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance(*packages: str) -> dict[str, Any]:
    """``{"commit", "dirty", "versions", "machine"}`` for a result file; ``packages`` adds peers' versions."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in (*_BASE, *packages):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    status = _git("status", "--porcelain", "--untracked-files=no")
    machine = {"cpu": _cpu_model(), "cores": os.cpu_count(), "platform": platform.platform()}
    try:
        machine["loadavg"] = list(os.getloadavg())
        import torch

        machine["torch_threads"] = torch.get_num_threads()
    except (OSError, ImportError):
        pass
    return {"commit": _git("rev-parse", "HEAD"), "dirty": bool(status) if status is not None else None,
            "versions": versions, "machine": machine}
