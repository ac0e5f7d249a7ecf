"""Observation encoders: 4-layer CNN on 64x64x3 frames, or an MLP on a state vector."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .heads import mlp


def preprocess_image(image: torch.Tensor) -> torch.Tensor:
    """uint8 (..., 3, H, W) -> float in [-0.5, 0.5]: x / 255 - 0.5, in place on the new float copy (two
    passes over a training batch's 9.8M pixels fewer; the same numbers). A float input is not modified."""
    x = image.float()
    if x is image:
        return x / 255.0 - 0.5
    return x.div_(255.0).sub_(0.5)


class ConvEncoder(nn.Module):
    """Conv k4 s2 ELU x4, channels d, 2d, 4d, 8d: 64 -> 31 -> 14 -> 6 -> 2, so 8d*2*2 (1536 for d=48).
    (N, 3, 64, 64) float -> (N, E)."""

    def __init__(self, depth: int = 48, kernel: int = 4, in_ch: int = 3, size: int = 64):
        super().__init__()
        layers, ch = [], in_ch
        for i in range(4):
            layers += [nn.Conv2d(ch, depth * 2 ** i, kernel, stride=2), nn.ELU()]
            ch = depth * 2 ** i
            size = (size - kernel) // 2 + 1
        self.net = nn.Sequential(*layers)
        self.out_dim = ch * size * size

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.net[:-2](x)
        last = self.net[-2]
        # The last conv (6x6 -> 2x2 for 64x64 frames) as patches + one matmul: the same function, but
        # oneDNN's bf16 weight gradient (and unfold on channels_last) at this tiny size is several times slower.
        k, s = last.kernel_size[0], last.stride[0]
        n_out = (x.shape[-1] - k) // s + 1
        patches = torch.stack([x[:, :, i * s:i * s + k, j * s:j * s + k].flatten(1)       # (N, Cin*k*k)
                               for i in range(n_out) for j in range(n_out)], 1)            # (N, L, Cin*k*k)
        out = F.linear(patches, last.weight.flatten(1).to(patches.dtype), last.bias.to(patches.dtype))
        # (N, Cout*L), the (C, H, W) order of a conv; the ELU (elementwise) after the reordering copy, so its
        # backward sees a contiguous gradient (under AOTAutograd a transposed one broke a view: aot_eager)
        return F.elu(out.transpose(1, 2).flatten(1))


class MLPEncoder(nn.Module):
    """State vector (N, D) -> (N, units) through `layers` ELU layers."""

    def __init__(self, inp: int, layers: int, units: int):
        super().__init__()
        self.net = nn.Sequential(mlp(inp, units, layers - 1, units), nn.ELU())
        self.out_dim = units

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.float())
