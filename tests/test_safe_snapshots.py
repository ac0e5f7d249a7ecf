"""Snapshots and checkpoints are safe to share: written as tensors and plain containers, read with
torch.load(weights_only=True). A file with a pickle payload is refused by finetune, eval, tsne and
resume with an error that names --trust-file, and the payload never runs; older files load behind the
flag only. The device and precision of a snapshot are the reader's choice.
"""
import random
import shutil

import numpy as np
import pytest
import torch

from dreamer_peac import checkpoint as ck
from dreamer_peac.checkpoint import Checkpointer, CheckpointError, UnsafeFileError, load_snapshot
from dreamer_peac.cli import main

TINY = ["preset=small", "env.suite=walker_mass", "model.obs=state", "env.episode_frames=60", "train.batch_size=4",
        "train.batch_length=8", "train.seed_frames=120", "train.train_every=30", "train.log_every=60",
        "train.replay_capacity=20000", "model.horizon=4", "logger.tensorboard=false", "logger.progress=false",
        "train.checkpoint_minutes=0", "train.snapshot_frames=[]", "method=peac_lbs"]


class Payload:
    """Unpickling this creates `marker` (open(marker, "w")): the stand-in for code in a shared file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished tiny pre-training: a snapshot and two checkpoints written by this code."""
    d = tmp_path_factory.mktemp("safe") / "pretrain"
    assert main(["pretrain", *TINY, "train.frames=240", f"run_dir={d}"]) == 0
    return d


def poisoned(src, dst, marker):
    """`src` (a real file) with one more entry whose unpickling runs code."""
    state = torch.load(src, map_location="cpu", weights_only=True)
    state["extra"] = Payload(marker)
    torch.save(state, dst)
    return dst


def refused(capsys, rc, marker):
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "was not loaded" in err and "--trust-file" in err and "can run code" in err, err
    assert not marker.exists()  # the payload never ran
    return err


def test_files_written_here_load_with_weights_only(run):
    files = [run / "snapshots" / "240.pt", *sorted((run / "checkpoints").glob("ckpt_*.pt"))]
    assert len(files) == 3
    for f in files:
        state = torch.load(f, map_location="cpu", weights_only=True)
        assert state["format_version"] == ck.FORMAT_VERSION and "agent" in state and "config" in state
    rng = state["rng"]
    assert torch.is_tensor(rng["numpy"]["state"]["key"]) and torch.is_tensor(rng["torch"])


def test_saving_converts_numpy_and_refuses_other_objects(tmp_path):
    c = Checkpointer(tmp_path)
    path = c.save({"config": {}, "a": np.arange(3, dtype=np.float32), "n": np.int64(7), "t": (1, "x", None)}, 1)
    data = torch.load(path, weights_only=True)
    assert torch.equal(data["a"], torch.arange(3, dtype=torch.float32)) and data["n"] == 7 and type(data["n"]) is int
    assert data["t"] == (1, "x", None)
    with pytest.raises(TypeError, match=r"\['agent'\]\['x'\] is a .*Payload"):
        c.save({"config": {}, "agent": {"x": Payload(tmp_path / "never")}}, 2)
    assert not (tmp_path / "never").exists() and [p.name for p in c.paths()] == [path.name]


def test_payload_is_refused_by_the_python_api_and_runs_only_behind_trust(run, tmp_path):
    marker = tmp_path / "marker"
    evil = poisoned(run / "snapshots" / "240.pt", tmp_path / "evil.pt", marker)
    with pytest.raises(UnsafeFileError, match="io.open") as err:
        load_snapshot(evil)
    assert "--trust-file" in str(err.value) and not marker.exists()
    assert isinstance(err.value, CheckpointError)
    # the flag is the only gate: with it, full unpickling runs what the file holds
    with pytest.warns(ck.CheckpointWarning, match="full unpickling"):
        load_snapshot(evil, trust=True)
    assert marker.exists()


def test_finetune_eval_tsne_refuse_a_payload(run, tmp_path, capsys):
    marker = tmp_path / "marker"
    evil = poisoned(run / "snapshots" / "240.pt", tmp_path / "evil.pt", marker)
    refused(capsys, main(["finetune", f"snapshot={evil}", "task=stand", f"run_dir={tmp_path / 'ft'}"]), marker)
    assert not (tmp_path / "ft").exists()
    refused(capsys, main(["eval", "--snapshot", str(evil), "--embodiments", "0", "--episodes", "1"]), marker)
    refused(capsys, main(["tsne", f"snapshot={evil}", "embodiments=0", "episodes=1"]), marker)


def test_resume_refuses_a_payload_in_the_newest_checkpoint(run, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    marker = tmp_path / "marker"
    newest = sorted((copy / "checkpoints").glob("ckpt_*.pt"))[-1]
    poisoned(newest, newest, marker)
    rc = main(["pretrain", *TINY, "train.frames=300", "--resume", str(copy)])
    err = refused(capsys, rc, marker)
    assert newest.name in err  # refused, not skipped for the older checkpoint


def test_an_older_format_file_resumes_behind_the_flag_only(run, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    for f in (copy / "checkpoints").glob("ckpt_*.pt"):   # as format 1 wrote them: numpy's legacy RNG tuple
        state = torch.load(f, map_location="cpu", weights_only=True)
        random.seed(0), np.random.seed(0)
        state["rng"]["numpy"], state["format_version"] = np.random.get_state(), 1
        torch.save(state, f)
    rc = main(["pretrain", *TINY, "train.frames=300", "--resume", str(copy)])
    err = capsys.readouterr().err
    assert rc == 2 and "numpy" in err and "--trust-file" in err, err
    rc = main(["pretrain", *TINY, "train.frames=300", "--resume", str(copy), "--trust-file"])
    assert rc == 0
    assert "resumed from checkpoint at frame 240" in (copy / "run.log").read_text()
    assert ck.TRUST_ENV not in __import__("os").environ   # the flag lasts for its command only
    newest = sorted((copy / "checkpoints").glob("ckpt_*.pt"))[-1]
    assert torch.load(newest, weights_only=True)["format_version"] == ck.FORMAT_VERSION  # rewritten safe


def test_snapshot_device_and_precision_are_the_readers(run, tmp_path, capsys):
    """A snapshot written on a GPU in fp16 opens on this machine: eval and finetune use auto (or what
    the reader asks for), not the snapshot's train.device / train.precision."""
    state = torch.load(run / "snapshots" / "240.pt", weights_only=True)
    state["config"]["train"].update(device="cuda", precision="fp16")
    gpu = tmp_path / "gpu_snapshot.pt"
    torch.save(state, gpu)
    if not torch.cuda.is_available():  # the premise: read as written, this snapshot cannot run here
        from dreamer_peac.config import config_from_dict
        from dreamer_peac.trainer import resolve_device
        with pytest.raises(ValueError, match="cuda"):
            resolve_device(config_from_dict(state["config"]))
    out = tmp_path / "eval"
    assert main(["eval", "--snapshot", str(gpu), "--embodiments", "0", "--episodes", "1", "--task", "stand",
                 "--out", str(out)]) == 0, capsys.readouterr().err
    assert (out / "eval.jsonl").exists()
    assert main(["eval", "--snapshot", str(gpu), "--embodiments", "0", "--episodes", "1", "--task", "stand",
                 "--out", str(out), "--device", "cpu", "--precision", "fp32"]) == 0

    from dreamer_peac.phases import finetune_base
    base, _ = finetune_base([f"snapshot={gpu}", "env.task=stand"], resuming=False)
    assert (base.train.device, base.train.precision) == ("auto", "auto")
    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={gpu}", "task=stand", "train.frames=120", "train.eval_every=0",
                 "model.horizon=4", f"run_dir={ft}"]) == 0, capsys.readouterr().err
    import yaml
    saved = yaml.safe_load((ft / "config.yaml").read_text())["train"]
    assert (saved["device"], saved["precision"]) == ("auto", "auto")
