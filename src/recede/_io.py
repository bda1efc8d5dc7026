"""Files that survive a kill at any moment, and checkpoints that never execute code when loaded.

Every write goes to a temporary file in the destination's folder and is renamed over it
(``os.replace`` is atomic on POSIX), so a reader, or a run resumed after ``SIGKILL``, sees either the
old complete file or the new complete one, never half of one.

A checkpoint is a folder holding ``weights.safetensors`` (tensors) and ``state.json`` (everything
else). Nothing is ever unpickled: a file that is a pickle (``torch.save`` output, ``pickle.dump``
output, a NumPy object array) is refused with :class:`UnsafeCheckpointError` before it is parsed.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import struct
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "json_safe",
    "UnsafeCheckpointError",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_save_npz",
    "load_npz",
    "read_json",
    "save_checkpoint",
    "load_checkpoint",
    "save_tensors",
    "load_tensors",
]

WEIGHTS_FILE = "weights.safetensors"
STATE_FILE = "state.json"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp's 0600 would hide files from other users


class UnsafeCheckpointError(ValueError):
    """A file that should hold tensors or JSON holds a pickle (or is not the format it claims)."""


# ---------------------------------------------------------------------------------------------- atomic
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    ``fsync=True`` also survives a power cut (not only a killed process), at the cost of a disk flush.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    if fsync:
        _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str, *, fsync: bool = False) -> Path:
    """Write ``text`` (UTF-8) atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, torch.Tensor):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot write {type(x).__name__} as JSON")


def json_safe(x: Any) -> Any:
    """``x`` with every non-finite float (in nested dicts, lists and tuples) replaced by ``None``."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def atomic_write_json(path: str | os.PathLike, obj: Any, *, fsync: bool = False) -> Path:
    """Write ``obj`` as indented JSON atomically (non-finite floats become ``null``)."""
    text = json.dumps(json_safe(obj), indent=2, default=_json_default, allow_nan=False)
    return atomic_write_text(path, text + "\n", fsync=fsync)


def read_json(path: str | os.PathLike) -> Any:
    """Parse a JSON file; a pickle in its place is refused with :class:`UnsafeCheckpointError`."""
    path = Path(path)
    data = path.read_bytes()
    _refuse_pickle(path, data[:8])
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UnsafeCheckpointError(f"{path} is not valid JSON ({e})") from None


def atomic_save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], *, fsync: bool = False,
                    compress: bool = False) -> Path:
    """Save NumPy arrays (numeric or bool only: object arrays would need a pickle) as ``.npz`` atomically.

    ``compress`` deflates the archive (``np.savez_compressed``); :func:`load_npz` reads either.
    """
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise TypeError(f"array {k!r} has dtype object, which NumPy can only store as a pickle")
    buffer = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(path, buffer.getvalue(), fsync=fsync)


def load_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Load every array of an ``.npz`` file, refusing pickled (object) arrays with a clear error."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise UnsafeCheckpointError(
                f"{path} contains a pickled (object) array; recede never unpickles data files"
            ) from None
        raise
    except (zipfile.BadZipFile, OSError) as e:
        with open(path, "rb") as f:
            _refuse_pickle(path, f.read(8))
        raise UnsafeCheckpointError(f"{path} is not a NumPy .npz archive ({e})") from None


# ---------------------------------------------------------------------------------------------- tensors
def _refuse_pickle(path: Path, head: bytes) -> None:
    """Raise if ``head`` (a file's first bytes) marks a pickle or a ``torch.save`` zip archive."""
    if head[:1] == b"\x80" and len(head) > 1 and head[1] <= 5:
        raise UnsafeCheckpointError(
            f"{path} is a Python pickle; recede refuses to load pickles because unpickling runs code "
            f"from the file. Save tensors with safetensors (recede's checkpoints do this)."
        )
    if head[:4] == b"PK\x03\x04" and path.suffix != ".npz":
        raise UnsafeCheckpointError(
            f"{path} is a zip archive, as written by torch.save (a pickle inside); recede refuses to load "
            f"pickles because unpickling runs code from the file. Save tensors with safetensors."
        )


def save_tensors(path: str | os.PathLike, tensors: dict[str, torch.Tensor], *, fsync: bool = False) -> Path:
    """Write ``tensors`` as a safetensors file atomically (tensors are made contiguous CPU copies)."""
    from safetensors.torch import save

    clean = {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}
    return atomic_write_bytes(path, save(clean), fsync=fsync)


def load_tensors(path: str | os.PathLike, *, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Read a safetensors file; anything else (a pickle above all) raises :class:`UnsafeCheckpointError`."""
    from safetensors.torch import load

    path = Path(path)
    data = path.read_bytes()
    _refuse_pickle(path, data[:8])
    if len(data) < 8:
        raise UnsafeCheckpointError(f"{path} is too short to be a safetensors file")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8 or data[8:9] != b"{":
        raise UnsafeCheckpointError(f"{path} is not a safetensors file (bad header)")
    try:
        tensors = load(data)
    except Exception as e:  # safetensors raises its own SafetensorError type
        raise UnsafeCheckpointError(f"{path} is not a valid safetensors file ({e})") from None
    return {k: v.to(device) for k, v in tensors.items()}


def save_checkpoint(path: str | os.PathLike, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> Path:
    """Write checkpoint folder ``path`` (``weights.safetensors`` + ``state.json``) atomically.

    The folder is assembled under a temporary name and renamed into place; an older checkpoint of the
    same name is replaced only once the new one is complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        save_tensors(tmp / WEIGHTS_FILE, tensors)
        atomic_write_json(tmp / STATE_FILE, state)
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return path


def load_checkpoint(
    path: str | os.PathLike, *, device: torch.device | str = "cpu"
) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a checkpoint folder written by :func:`save_checkpoint`: ``(tensors, state)``.

    Raises:
        FileNotFoundError: ``path`` has no ``weights.safetensors`` / ``state.json``.
        UnsafeCheckpointError: a file is a pickle or not the format it should be.
    """
    path = Path(path)
    if path.is_file():
        raise UnsafeCheckpointError(
            f"{path} is a file; a recede checkpoint is a folder with {WEIGHTS_FILE} and {STATE_FILE}"
            + (" (this file looks like a pickle, which recede never loads)" if _looks_pickled(path) else "")
        )
    for name in (WEIGHTS_FILE, STATE_FILE):
        if not (path / name).is_file():
            raise FileNotFoundError(f"checkpoint {path} has no {name}")
    return load_tensors(path / WEIGHTS_FILE, device=device), read_json(path / STATE_FILE)


def _looks_pickled(path: Path) -> bool:
    with open(path, "rb") as f:
        head = f.read(8)
    try:
        _refuse_pickle(path.with_suffix(".bin"), head)
    except UnsafeCheckpointError:
        return True
    return False
