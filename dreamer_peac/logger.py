"""Metrics to metrics.jsonl (always), TensorBoard and wandb (optional), plus console progress.

    runs/<name>/metrics.jsonl   one JSON object per log call: {"step": ..., **metrics}
    runs/<name>/tb/             TensorBoard event files (cfg.tensorboard)
    runs/<name>/wandb/          wandb files (cfg.wandb); offline unless the user configured wandb
    runs/<name>/run.log         text notices (`log_text`)

Tensors are turned into Python numbers here (`.item()` for one-element tensors, `.tolist()` for
others), so the training loop never synchronises with the device except at log time. Non-finite
floats are written as JSON NaN / Infinity (Python's json reads them back).
"""
from __future__ import annotations

import json
import math
import netrc
import numbers
import os
import time
import uuid
from pathlib import Path
from typing import Any, Dict, Optional
from urllib.parse import urlparse

import numpy as np

_WANDB_DIRS = {"WANDB_CACHE_DIR": ".cache", "WANDB_CONFIG_DIR": ".config",
               "WANDB_DATA_DIR": ".data", "WANDB_ARTIFACT_DIR": ".artifacts"}
_ENV_SET_BY_US: Dict[str, str] = {}


def to_python(value: Any) -> Any:
    """Tensors / numpy values -> Python numbers and (nested) lists; other values unchanged."""
    if hasattr(value, "detach"):                   # torch.Tensor
        value = value.detach()
        return value.item() if value.numel() == 1 and value.dim() == 0 else value.cpu().tolist()
    if isinstance(value, np.ndarray):
        return value.item() if value.ndim == 0 else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [to_python(v) for v in value]
    if isinstance(value, dict):
        return {k: to_python(v) for k, v in value.items()}
    return value


def _is_scalar(value: Any) -> bool:
    return isinstance(value, numbers.Number) and not isinstance(value, complex)


def _wandb_configured() -> bool:
    """Whether the user has told wandb how to run: WANDB_MODE, an API key, or a netrc login."""
    if os.environ.get("WANDB_MODE") or os.environ.get("WANDB_API_KEY"):
        return True
    host = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).hostname
    try:
        return netrc.netrc().authenticators(host) is not None
    except (OSError, netrc.NetrcParseError):
        return False


class Logger:
    """Writes metrics of a run. `cfg` is a `LoggerConfig`; `config_dict` goes to wandb's config."""

    def __init__(self, run_dir, cfg, config_dict: Optional[dict] = None):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self._metrics = open(self.run_dir / "metrics.jsonl", "a")
        self._text = open(self.run_dir / "run.log", "a")
        self._tb = None
        self._wandb = None
        if cfg.tensorboard:
            from torch.utils.tensorboard import SummaryWriter
            self._tb = SummaryWriter(log_dir=str(self.run_dir / "tb"))
        if cfg.wandb:
            self._wandb = self._init_wandb(config_dict or {})

    def _init_wandb(self, config_dict: dict):
        wandb_dir = self.run_dir / "wandb"
        for var, sub in _WANDB_DIRS.items():       # keep a user's own choice, else inside the run
            if var not in os.environ or os.environ[var] == _ENV_SET_BY_US.get(var):
                path = str(wandb_dir / sub)
                os.environ[var] = _ENV_SET_BY_US[var] = path
        if not _wandb_configured():
            os.environ["WANDB_MODE"] = "offline"
            self.log_text("wandb: no WANDB_MODE or API key configured; logging offline to "
                          f"{wandb_dir} (upload later with `wandb sync`)")
        wandb_dir.mkdir(parents=True, exist_ok=True)
        import wandb

        id_file = self.run_dir / "wandb_id.txt"          # a resumed run continues the same wandb run
        if id_file.exists():
            run_id = id_file.read_text().strip()
        else:
            run_id = uuid.uuid4().hex[:12]
            id_file.write_text(run_id + "\n")
        return wandb.init(project=self.cfg.wandb_project, name=self.run_dir.name, id=run_id,
                          resume="allow", dir=str(self.run_dir), config=config_dict)

    def log(self, step: int, metrics: Dict[str, Any]) -> Dict[str, Any]:
        """Write one record; returns the converted metrics."""
        values = {k: to_python(v) for k, v in metrics.items()}
        record = {"step": int(step), **values}
        self._metrics.write(json.dumps(record) + "\n")
        self._metrics.flush()
        scalars = {k: v for k, v in values.items() if _is_scalar(v)}
        if self._tb is not None:
            for k, v in scalars.items():
                self._tb.add_scalar(k, float(v), global_step=int(step))
            self._tb.flush()
        if self._wandb is not None:
            self._wandb.log(scalars, step=int(step))
        return values

    def log_text(self, msg: str) -> None:
        """Append a timestamped line to run.log and print it (above a progress bar, if any)."""
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        self._text.write(f"[{stamp}] {msg}\n")
        self._text.flush()
        from tqdm import tqdm
        tqdm.write(msg)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        if self._wandb is not None:
            self._wandb.finish()
            self._wandb = None
        for f in (self._metrics, self._text):
            if not f.closed:
                f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------------------------
# Console
# ----------------------------------------------------------------------------------------------
class Progress:
    """tqdm bar over env frames: count, FPS (frames/s), ETA and a postfix (e.g. the last return).

    `update(frames, **postfix)` takes the *current total* of frames (not an increment), so a resumed
    run passes `initial` = the frames already done and then the running total.
    """

    def __init__(self, total_frames: int, initial: int = 0, enabled: bool = True):
        self.enabled = enabled
        self._bar = None
        if enabled:
            from tqdm import tqdm
            self._bar = tqdm(total=int(total_frames), initial=int(initial), unit="frame",
                             unit_scale=True, dynamic_ncols=True, mininterval=1.0, smoothing=0.05)

    def update(self, frames: int, **postfix) -> None:
        if self._bar is None:
            return
        delta = int(frames) - self._bar.n
        if postfix:
            self._bar.set_postfix({k: _fmt(to_python(v)) for k, v in postfix.items()}, refresh=False)
        if delta > 0:
            self._bar.update(delta)

    def write(self, msg: str) -> None:
        """Print a line above the bar (plain print when disabled)."""
        from tqdm import tqdm
        tqdm.write(msg)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


_FIRST = ("return", "fps", "wm_loss", "actor_loss", "critic_loss")


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        if abs(value) >= 1e7:
            return f"{value:.3e}"
        return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.4g}"
    return str(value)


def summary_line(step: int, metrics: Dict[str, Any], max_items: int = 10) -> str:
    """One console line: the step, then the scalar metrics (returns, fps and losses first)."""
    values = {k: to_python(v) for k, v in metrics.items()}
    scalars = {k: v for k, v in values.items() if _is_scalar(v)}

    def rank(key):
        short = key.split("/")[-1]
        hits = [i for i, name in enumerate(_FIRST) if name in short]
        return (hits[0] if hits else len(_FIRST), key)

    keys = sorted(scalars, key=rank)
    parts = [f"step {int(step):,}"] + [f"{k} {_fmt(scalars[k])}" for k in keys[:max_items]]
    if len(keys) > max_items:
        parts.append(f"(+{len(keys) - max_items} more)")
    return " | ".join(parts)
