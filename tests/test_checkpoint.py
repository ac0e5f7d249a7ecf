"""Checkpointer: atomic writes, keep-last-two, corrupt and missing files, RNG round trip."""
import random

import numpy as np
import pytest
import torch

from dreamer_peac import checkpoint as ckpt_mod
from dreamer_peac.checkpoint import (Checkpointer, CheckpointError, CheckpointWarning, capture_rng,
                                     load_snapshot, restore_rng, validate_compat)


def state(step):
    return {"config": {"seed": 0, "model": {"deter": 8}}, "agent": {"w": torch.full((3,), float(step))},
            "frames": step * 10}


def names(ck):
    return sorted(p.name for p in ck.dir.iterdir())


def test_round_trip_has_format_version_and_config(tmp_path):
    ck = Checkpointer(tmp_path)
    assert ck.load_latest() is None
    path = ck.save(state(5), step=5)
    assert path.name == "ckpt_000000000005.pt"
    data = ck.load_latest()
    assert data["format_version"] == ckpt_mod.FORMAT_VERSION and data["checkpoint_step"] == 5
    assert data["config"] == state(5)["config"] and data["frames"] == 50
    torch.testing.assert_close(data["agent"]["w"], torch.full((3,), 5.0))


def test_state_without_config_is_refused(tmp_path):
    with pytest.raises(ValueError, match="config"):
        Checkpointer(tmp_path).save({"agent": {}}, step=1)


def test_keeps_last_two(tmp_path):
    ck = Checkpointer(tmp_path)
    for step in (100, 200, 300, 400):
        ck.save(state(step), step)
    assert names(ck) == ["ckpt_000000000300.pt", "ckpt_000000000400.pt"]
    assert ck.load_latest()["checkpoint_step"] == 400


def test_save_after_resuming_older_drops_the_abandoned_newer(tmp_path):
    ck = Checkpointer(tmp_path)
    for step in (100, 200):
        ck.save(state(step), step)
    ck.save(state(150), 150)                  # resumed from 100 (200 was unusable), saved again
    assert names(ck) == ["ckpt_000000000100.pt", "ckpt_000000000150.pt"]


def test_crash_in_rename_leaves_previous_checkpoint(tmp_path, monkeypatch):
    ck = Checkpointer(tmp_path)
    ck.save(state(1), 1)

    def crash(*_):
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(ckpt_mod.os, "replace", crash)
    with pytest.raises(OSError):
        ck.save(state(2), 2)
    monkeypatch.undo()
    assert names(ck) == ["ckpt_000000000001.pt"]   # no partial file, no leftover temp file
    assert Checkpointer(tmp_path).load_latest()["checkpoint_step"] == 1


def test_crash_mid_write_never_reaches_final_name(tmp_path, monkeypatch):
    ck = Checkpointer(tmp_path)
    ck.save(state(1), 1)
    real_save = torch.save

    def half_write(obj, f):                      # garbage, then the process "dies"
        f.write(b"PK\x03\x04 garbage")
        raise KeyboardInterrupt

    monkeypatch.setattr(ckpt_mod.torch, "save", half_write)
    with pytest.raises(KeyboardInterrupt):
        ck.save(state(2), 2)
    monkeypatch.setattr(ckpt_mod.torch, "save", real_save)
    assert not ck.path(2).exists()
    assert ck.load_latest()["checkpoint_step"] == 1


def test_stale_temp_files_are_removed(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / ".tmp-ckpt_000000000002.pt.abc").write_bytes(b"partial")
    ck = Checkpointer(tmp_path)
    assert names(ck) == [] and ck.load_latest() is None


def test_corrupt_newest_falls_back_to_older_with_warning(tmp_path):
    logged = []
    ck = Checkpointer(tmp_path, log=logged.append)
    ck.save(state(1), 1)
    ck.save(state(2), 2)
    ck.path(2).write_bytes(b"not a checkpoint")
    with pytest.warns(CheckpointWarning, match="ckpt_000000000002.pt"):
        data = ck.load_latest()
    assert data["checkpoint_step"] == 1
    assert logged and "ckpt_000000000001.pt" in logged[0]


def test_corrupt_only_checkpoint_raises_with_path(tmp_path):
    ck = Checkpointer(tmp_path)
    ck.save(state(1), 1)
    data = ck.path(1).read_bytes()
    ck.path(1).write_bytes(data[: len(data) // 2])          # truncated
    with pytest.raises(CheckpointError, match="ckpt_000000000001.pt"):
        ck.load_latest()


def test_non_checkpoint_pickle_is_rejected(tmp_path):
    ck = Checkpointer(tmp_path)
    torch.save({"agent": 1}, ck.path(3))
    with pytest.raises(CheckpointError, match="format_version"):
        ck.load_latest()


def test_snapshots(tmp_path):
    ck = Checkpointer(tmp_path)
    path = ck.save_snapshot(state(7), frame=100_000)
    assert path == tmp_path / "snapshots" / "100000.pt"
    assert load_snapshot(path)["snapshot_frame"] == 100_000
    assert ck.load_snapshot(path)["frames"] == 70
    assert [p.name for p in ck.snapshots()] == ["100000.pt"]
    with pytest.raises(CheckpointError, match="100000.pt") as err:   # lists what exists
        load_snapshot(tmp_path / "snapshots" / "500000.pt")
    assert "500000.pt" in str(err.value)
    (tmp_path / "snapshots" / "200000.pt").write_bytes(b"\x00" * 10)
    with pytest.raises(CheckpointError, match="200000.pt"):
        load_snapshot(tmp_path / "snapshots" / "200000.pt")


def test_rng_round_trip_reproduces_numbers(tmp_path):
    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    saved = capture_rng()
    ck = Checkpointer(tmp_path)
    ck.save({"config": {}, "rng": saved}, 1)
    first = (random.random(), np.random.rand(3), torch.rand(3))
    restore_rng(ck.load_latest()["rng"])                    # through a file, as on resume
    second = (random.random(), np.random.rand(3), torch.rand(3))
    assert first[0] == second[0]
    np.testing.assert_array_equal(first[1], second[1])
    torch.testing.assert_close(first[2], second[2], rtol=0, atol=0)


def test_validate_compat():
    old = {"model": {"rssm": {"deter": 200}}, "seed": 0}
    assert validate_compat(old, {"model": {"rssm": {"deter": 200}}, "seed": 5}, ["model.rssm"]) == []
    assert validate_compat(old, {"model": {"rssm": {"deter": 100}}}, ["model.rssm", "seed"]) == \
        ["model.rssm", "seed"]
