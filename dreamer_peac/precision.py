"""Device and mixed-precision helpers: which device, which autocast dtype, and the grad scaler."""
from __future__ import annotations

import contextlib
from typing import Optional

import torch

# CPU default of precision=auto, on CPUs with native bf16 (AMX / AVX512-BF16). Measured on the project's
# 2-core Sapphire-Rapids-class VM, paper preset, batch 16x50 (benchmarks/update_throughput.py), full update:
# bf16 + channels_last about 2.0 s uncontended, fp32 about 4.2 s. A 300-update learning check on a toy image
# task (small preset) gave the same image NLL (11344.9 vs 11344.9), reward NLL (0.94 vs 0.94) and imagined
# return (6.01 vs 5.98) for bf16 and fp32. Without native bf16, CPU auto is fp32 (emulated bf16 is slow).
CPU_AUTO_PRECISION = "bf16"


def cpu_has_native_bf16() -> bool:
    try:
        flags = open("/proc/cpuinfo").read()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def resolve_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("train.device=cuda but CUDA is not available")
    return torch.device(name)


def cuda_has_native_bf16(device: torch.device) -> bool:
    """bf16 units on this CUDA device (compute capability 8.0+, Ampere and later; ROCm: every arch).

    Not `torch.cuda.is_bf16_supported()`: by default it also counts emulation (it creates a bf16 tensor
    and says yes on V100 / T4, where bf16 matmuls run emulated and slowly), and it asks about the current
    device rather than this one (torch/cuda/__init__.py, is_bf16_supported(including_emulation=True))."""
    if torch.version.hip:
        return True
    index = device.index if device.index is not None else torch.cuda.current_device()
    return torch.cuda.get_device_properties(index).major >= 8


def resolve_precision(name: str, device: torch.device) -> str:
    """auto -> bf16 on CUDA devices with native bf16 (else fp16), CPU_AUTO_PRECISION on CPU."""
    if name != "auto":
        if name == "fp16" and device.type == "cpu":
            raise ValueError("precision=fp16 needs CUDA (use bf16 or fp32 on CPU)")
        return name
    if device.type == "cuda":
        return "bf16" if cuda_has_native_bf16(device) else "fp16"
    return CPU_AUTO_PRECISION if cpu_has_native_bf16() else "fp32"


def autocast_dtype(precision: str) -> Optional[torch.dtype]:
    return {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]


def autocast(device: torch.device, precision: str):
    """Context manager: autocast for bf16/fp16, nothing for fp32."""
    dtype = autocast_dtype(precision)
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def set_tf32(on: bool) -> str:
    """TF32 for fp32 matmuls (cuBLAS) and convolutions (cuDNN) on CUDA, on or off. -> the setting as the
    getters report it.

    Through the legacy flags (`torch.backends.cuda.matmul.allow_tf32`, `torch.backends.cudnn.allow_tf32`),
    never the newer `fp32_precision` attributes: setting a legacy flag also sets the new attribute, so
    both APIs read back consistently afterwards, while setting only the new attribute makes every later
    read through a legacy getter (`allow_tf32`, `torch.get_float32_matmul_precision()`, which other
    libraries and older torch code still call) raise "mix of legacy and new APIs" (torch 2.13). A legacy
    set also clears such a mix left by earlier code. Works without CUDA (the flags are process state)."""
    torch.backends.cuda.matmul.allow_tf32 = bool(on)
    torch.backends.cudnn.allow_tf32 = bool(on)
    return (f"matmul.allow_tf32={torch.backends.cuda.matmul.allow_tf32} "
            f"cudnn.allow_tf32={torch.backends.cudnn.allow_tf32} "
            f"float32_matmul_precision={torch.get_float32_matmul_precision()}")


def adam_options(device: torch.device) -> dict:
    """The implementation options of the agent's Adam optimisers on `device`.

    CUDA: fused (one kernel per parameter group and step; its step counts stay on the device, so no
    `aten::item` per step as in foreach Adam, and under the fp16 GradScaler it takes the inf check as a
    device tensor instead of syncing the host). CPU: foreach, measured faster than fused on this project's
    CPU (dreamer_peac/agent.py `_adam`). The update rule is the same; the numbers differ in the last bits."""
    if torch.device(device).type == "cuda":
        return {"fused": True}
    return {"foreach": True}


ADAM_CHOICES = ("default", "fused")


def adam_choice(choice: str, default: dict) -> dict:
    """The Adam implementation options `train.adam` selects, for every optimiser of a backbone.

    "default": `default`, the backbone's own (the model-free backbones: torch's default, the official's;
    the Dreamer: `adam_options`). "fused": torch's fused Adam on any device (one kernel per parameter group;
    on this project's AVX2 CPU a step over DrQ's 10.6M-parameter trunk takes 10 ms against 67 ms for
    foreach). The update rule is the same, but the fused kernel rounds otherwise (fp32, last bits: 3.0e-8
    after four steps), so it is an option, not the default (docs/performance.md)."""
    if choice == "fused":
        return {"fused": True}
    if choice == "default":
        return dict(default)
    raise ValueError(f"train.adam {choice!r} is not one of {list(ADAM_CHOICES)}")


def make_scaler(device: torch.device, precision: str) -> torch.amp.GradScaler:
    """A GradScaler that is active only for fp16 (disabled otherwise, so its state_dict is trivial)."""
    return torch.amp.GradScaler(device.type, enabled=(precision == "fp16"))


def use_channels_last(device: torch.device, precision: str) -> bool:
    """channels_last conv weights: on CUDA always, on CPU under bf16 (oneDNN's fast path)."""
    return device.type == "cuda" or precision == "bf16"


# Below this many frames a conv input stays NCHW (acting: 1..16 frames), at or above it (a training batch of
# B*T frames) it is made channels_last. On CPU in fp32, with the weights left NCHW, oneDNN then runs the
# training convolutions in its channels_last kernels, which were faster for the paper encoder at 800 frames;
# at 1 frame a channels_last encoder pass took 5.3 ms against 2.9 ms NCHW (2026-12-16, one thread).
CHANNELS_LAST_MIN_FRAMES = 64


def use_channels_last_batches(device: torch.device, precision: str) -> bool:
    """Whether training batches of images go channels_last (see CHANNELS_LAST_MIN_FRAMES)."""
    return use_channels_last(device, precision) or (device.type == "cpu" and precision == "fp32")
