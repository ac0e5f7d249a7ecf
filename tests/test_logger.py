"""Logger: metrics.jsonl records, TensorBoard events, offline wandb inside the run folder, console."""
import json
import os

import numpy as np
import pytest
import torch

from dreamer_peac.config import LoggerConfig
from dreamer_peac.logger import Logger, Progress, summary_line, to_python

METRICS = {
    "wm_loss": torch.tensor(1.25),
    "one": torch.tensor([3.0]),
    "confusion": torch.tensor([[3, 1], [0, 4]]),
    "np_scalar": np.float32(0.5),
    "fps": 120,
    "phase": "pretrain",
}


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_metrics_jsonl_holds_converted_values(tmp_path):
    logger = Logger(tmp_path, LoggerConfig(tensorboard=False, wandb=False, progress=False), {})
    logger.log(10, METRICS)
    # the line is on disk before close (flushed at each write)
    first = read_jsonl(tmp_path / "metrics.jsonl")
    assert first == [{"step": 10, "wm_loss": 1.25, "one": [3.0], "confusion": [[3, 1], [0, 4]],
                      "np_scalar": 0.5, "fps": 120, "phase": "pretrain"}]
    logger.log(20, {"wm_loss": torch.tensor(0.75)})
    logger.close()
    records = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in records] == [10, 20] and records[1]["wm_loss"] == 0.75
    assert not (tmp_path / "tb").exists()
    # a second logger on the same folder appends (resume)
    again = Logger(tmp_path, LoggerConfig(tensorboard=False), {})
    again.log(30, {"x": 1})
    again.close()
    assert [r["step"] for r in read_jsonl(tmp_path / "metrics.jsonl")] == [10, 20, 30]


def test_tensorboard_events_hold_the_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logger = Logger(tmp_path, LoggerConfig(tensorboard=True, wandb=False), {})
    logger.log(10, METRICS)
    logger.log(20, {"wm_loss": torch.tensor(0.5)})
    logger.close()
    events = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert events
    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    assert {"wm_loss", "fps", "np_scalar"} <= set(acc.Tags()["scalars"])
    assert "confusion" not in acc.Tags()["scalars"]
    assert [(e.step, e.value) for e in acc.Scalars("wm_loss")] == [(10, 1.25), (20, 0.5)]


def test_wandb_defaults_to_offline_inside_run_folder(tmp_path, monkeypatch):
    pytest.importorskip("wandb")              # the wandb extra
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))                 # no ~/.netrc login
    for var in ("WANDB_MODE", "WANDB_API_KEY", "WANDB_BASE_URL", "WANDB_DIR", "WANDB_CACHE_DIR",
                "WANDB_CONFIG_DIR", "WANDB_DATA_DIR", "WANDB_ARTIFACT_DIR", "NETRC"):
        monkeypatch.delenv(var, raising=False)
    run = tmp_path / "run"
    logger = Logger(run, LoggerConfig(tensorboard=False, wandb=True), {"seed": 3})
    assert os.environ["WANDB_MODE"] == "offline"
    for var in ("WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR", "WANDB_ARTIFACT_DIR"):
        assert os.environ[var].startswith(str(run))
    logger.log(1, {"loss": torch.tensor(2.0), "confusion": torch.eye(2)})
    logger.close()
    assert list((run / "wandb").glob("offline-run-*"))
    assert not list(home.iterdir())                        # nothing written outside the run folder
    assert (run / "wandb_id.txt").read_text().strip()
    assert "offline" in (run / "run.log").read_text()


def test_log_text_appends_and_prints(tmp_path, capsys):
    logger = Logger(tmp_path, LoggerConfig(tensorboard=False), {})
    logger.log_text("render backend: egl")
    logger.log_text("resumed from step 10")
    logger.close()
    lines = (tmp_path / "run.log").read_text().splitlines()
    assert len(lines) == 2 and lines[0].endswith("render backend: egl")
    assert "resumed from step 10" in capsys.readouterr().out


def test_summary_line_and_progress(capsys):
    line = summary_line(5000, {"z_metric": torch.tensor(0.123456), "return": torch.tensor(812.0),
                               "fps": 1534.2, "confusion": torch.eye(2)})
    assert line.startswith("step 5,000 | return 812 | fps 1,534")
    assert "z_metric 0.1235" in line and "confusion" not in line
    bar = Progress(total_frames=1000, initial=100, enabled=True)
    bar.update(300, ret=torch.tensor(1.5))
    bar.update(300)                              # the total, not an increment: no change
    assert bar._bar.n == 300
    bar.write("a summary line")
    bar.close()
    off = Progress(1000, 0, enabled=False)
    off.update(10, ret=1.0)
    off.write("another line")
    off.close()
    out = capsys.readouterr()
    assert "a summary line" in out.out and "another line" in out.out


def test_to_python():
    assert to_python(torch.tensor(2)) == 2 and isinstance(to_python(torch.tensor(2.5)), float)
    assert to_python({"a": [np.int64(1), torch.tensor([1.0, 2.0])]}) == {"a": [1, [1.0, 2.0]]}


def test_metrics_logged_after_a_resume_truncation_reach_the_file(tmp_path):
    """Resume cuts metrics.jsonl back to the checkpoint while the logger already holds it open: the
    records logged afterwards must land in the run folder's file (they were lost when the cut replaced
    the file by a new one)."""
    import json
    from dreamer_peac.config import LoggerConfig
    from dreamer_peac.logger import Logger
    from dreamer_peac.rundir import truncate_jsonl
    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps({"step": s, "x": 1.0}) + "\n" for s in (10, 20, 30)))
    logger = Logger(tmp_path, LoggerConfig(tensorboard=False, wandb=False, progress=False), {})
    assert truncate_jsonl(path, "step", 20) == 1
    logger.log(25, {"x": 2.0})
    logger.close()
    steps = [json.loads(l)["step"] for l in path.read_text().splitlines()]
    assert steps == [10, 20, 25]
