"""Device and mixed-precision helpers: which device, which autocast dtype, and the grad scaler."""
from __future__ import annotations

import contextlib
from typing import Optional

import torch

# CPU default of precision=auto. Measured on this project's 2-core AMX CPU at paper size, batch 16x50:
# see the report in benchmarks/update_throughput.py (fp32 vs bf16). Kept here as one constant.
CPU_AUTO_PRECISION = "fp32"


def resolve_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("train.device=cuda but CUDA is not available")
    return torch.device(name)


def resolve_precision(name: str, device: torch.device) -> str:
    """auto -> bf16 on CUDA if supported (else fp16), CPU_AUTO_PRECISION on CPU."""
    if name != "auto":
        if name == "fp16" and device.type == "cpu":
            raise ValueError("precision=fp16 needs CUDA (use bf16 or fp32 on CPU)")
        return name
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return CPU_AUTO_PRECISION


def autocast_dtype(precision: str) -> Optional[torch.dtype]:
    return {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]


def autocast(device: torch.device, precision: str):
    """Context manager: autocast for bf16/fp16, nothing for fp32."""
    dtype = autocast_dtype(precision)
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def make_scaler(device: torch.device, precision: str) -> torch.amp.GradScaler:
    """A GradScaler that is active only for fp16 (disabled otherwise, so its state_dict is trivial)."""
    return torch.amp.GradScaler(device.type, enabled=(precision == "fp16"))


def use_channels_last(device: torch.device, precision: str) -> bool:
    """channels_last convolutions: on CUDA always, on CPU under bf16 (oneDNN's fast path)."""
    return device.type == "cuda" or precision == "bf16"
