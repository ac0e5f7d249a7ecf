"""Observation decoders: the mean of a unit-variance Normal over the image (or state vector)."""
from __future__ import annotations

import torch
from torch import nn

from .heads import mlp


OUT_ACTS = ("elu", "linear")


class ConvDecoder(nn.Module):
    """Linear(F -> 32d) -> (32d,1,1) -> ConvT k5/5/6/6 s2, channels 4d, 2d, d, 3: 1 -> 5 -> 13 -> 30 -> 64.
    ELU between layers. (N, F) -> (N, 3, 64, 64).

    out_act (model.decoder.out_act): what follows the last transposed conv.
      "elu"    (default, official): an ELU there too, so the predicted pixel mean is bounded below by -1. The
               official Decoder appends its activation after every transposed conv, the last one included:
               the `act = nn.Identity()` it sets for the last layer is never used (CEURL
               agent/dreamer_utils.py:451-456, mastering-urlb the same).
      "linear" no activation after the last layer (DreamerV2's decoder)."""

    def __init__(self, feat_dim: int, depth: int = 48, kernels=(5, 5, 6, 6), out_ch: int = 3,
                 out_act: str = "elu"):
        super().__init__()
        if out_act not in OUT_ACTS:
            raise ValueError(f"decoder out_act {out_act!r} is not one of {list(OUT_ACTS)}")
        self.embed = nn.Linear(feat_dim, 32 * depth)
        chans = [32 * depth, 4 * depth, 2 * depth, depth, out_ch]
        layers = []
        for i, k in enumerate(kernels):
            layers.append(nn.ConvTranspose2d(chans[i], chans[i + 1], k, stride=2))
            if i < len(kernels) - 1 or out_act == "elu":
                layers.append(nn.ELU())
        self.net = nn.Sequential(*layers)

    def forward(self, feat: torch.Tensor, channels_last: bool = False) -> torch.Tensor:
        x = self.embed(feat)                                              # (N, 32d)
        # The first transposed conv sees a 1x1 input, so it IS a dense layer:
        #   out[n, c, i, j] = sum_k x[n, k] W[k, c, i, j] + b[c].
        # One matmul computes it exactly (oneDNN's transposed conv on a 1x1 input is ~20x slower on CPU).
        first = self.net[0]
        cout, k = first.out_channels, first.kernel_size[0]
        x = (x @ first.weight.to(x.dtype).flatten(1)).view(-1, cout, k, k) + first.bias.to(x.dtype)[:, None, None]
        if channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.net[1:](x)


class MLPDecoder(nn.Module):
    """(N, F) -> (N, D) mean of the state vector."""

    def __init__(self, feat_dim: int, out_dim: int, layers: int, units: int):
        super().__init__()
        self.net = mlp(feat_dim, out_dim, layers, units)

    def forward(self, feat: torch.Tensor, channels_last: bool = False) -> torch.Tensor:
        return self.net(feat)
