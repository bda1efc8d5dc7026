"""Atomic files and checkpoints that refuse pickles."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from recede._io import (
    UnsafeCheckpointError,
    atomic_save_npz,
    atomic_write_json,
    load_checkpoint,
    load_npz,
    load_tensors,
    read_json,
    save_checkpoint,
    save_tensors,
)


def _no_temp_files(folder) -> bool:
    return not [p for p in os.listdir(folder) if p.endswith(".tmp")]


def test_json_and_npz_round_trip_leave_no_temp_files(tmp_path):
    atomic_write_json(tmp_path / "a.json", {"x": 1.5, "nan": float("nan"), "arr": np.arange(3)})
    assert read_json(tmp_path / "a.json") == {"x": 1.5, "nan": None, "arr": [0, 1, 2]}
    atomic_write_json(tmp_path / "a.json", {"x": 2})  # replaced, not appended
    assert read_json(tmp_path / "a.json") == {"x": 2}
    atomic_save_npz(tmp_path / "e.npz", {"obs": np.ones((3, 2), np.float32), "done": np.zeros(3, bool)})
    back = load_npz(tmp_path / "e.npz")
    assert back["obs"].shape == (3, 2) and back["done"].dtype == bool
    assert _no_temp_files(tmp_path)


def test_checkpoint_round_trip(tmp_path):
    tensors = {"w": torch.randn(3, 4), "idx": torch.arange(5)}
    save_checkpoint(tmp_path / "ck", tensors, {"step": 7})
    save_checkpoint(tmp_path / "ck", {k: v + 1 for k, v in tensors.items()}, {"step": 8})  # overwrite in place
    back, state = load_checkpoint(tmp_path / "ck")
    assert state == {"step": 8}
    assert torch.equal(back["w"], tensors["w"] + 1) and torch.equal(back["idx"], tensors["idx"] + 1)
    assert _no_temp_files(tmp_path)


@pytest.mark.parametrize("how", ["torch.save", "pickle"])
def test_pickled_weights_are_refused_with_a_clear_error(tmp_path, how):
    save_checkpoint(tmp_path / "ck", {"w": torch.zeros(2)}, {"step": 1})
    target = tmp_path / "ck" / "weights.safetensors"
    if how == "torch.save":
        torch.save({"w": torch.zeros(2)}, target)
    else:
        target.write_bytes(pickle.dumps({"w": [0.0, 0.0]}))
    with pytest.raises(UnsafeCheckpointError, match="pickle"):
        load_checkpoint(tmp_path / "ck")
    with pytest.raises(UnsafeCheckpointError, match="pickle"):
        load_tensors(target)


def test_pickled_state_and_data_are_refused(tmp_path):
    save_checkpoint(tmp_path / "ck", {"w": torch.zeros(2)}, {"step": 1})
    (tmp_path / "ck" / "state.json").write_bytes(pickle.dumps({"step": 1}))
    with pytest.raises(UnsafeCheckpointError, match="pickle"):
        load_checkpoint(tmp_path / "ck")
    np.savez(tmp_path / "obj.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(UnsafeCheckpointError, match="pickle"):
        load_npz(tmp_path / "obj.npz")
    with pytest.raises(TypeError, match="object"):
        atomic_save_npz(tmp_path / "x.npz", {"a": np.array([None], dtype=object)})
    torch.save({"w": torch.zeros(1)}, tmp_path / "model.pt")
    with pytest.raises(UnsafeCheckpointError, match="pickle"):
        load_checkpoint(tmp_path / "model.pt")


def test_save_tensors_rejects_nothing_valid_and_reads_back(tmp_path):
    save_tensors(tmp_path / "t.safetensors", {"a": torch.ones(2, 2).t()})  # non-contiguous is fine
    assert torch.equal(load_tensors(tmp_path / "t.safetensors")["a"], torch.ones(2, 2))
    (tmp_path / "junk.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!")
    with pytest.raises(UnsafeCheckpointError):
        load_tensors(tmp_path / "junk.safetensors")
