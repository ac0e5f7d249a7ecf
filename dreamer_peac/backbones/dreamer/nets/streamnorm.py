"""Running mean-|x| normaliser (DreamerV2 StreamNorm): x / (mag + eps), mag <- m*mag + (1-m)*mean|x|."""
from __future__ import annotations

import torch
from torch import nn


class StreamNorm(nn.Module):
    """The running magnitude is a buffer (saved in checkpoints). `__call__` uses the updated magnitude
    but only stores it when `commit()` is called, which the agent does after its finiteness check,
    so a non-finite update leaves the normaliser untouched."""

    def __init__(self, momentum: float = 0.95, eps: float = 1e-8, enabled: bool = True):
        super().__init__()
        self.momentum, self.eps, self.enabled = momentum, eps, enabled
        self.register_buffer("mag", torch.ones(()))
        self._pending = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        mag = self.momentum * self.mag + (1 - self.momentum) * x.detach().abs().mean().float()
        self._pending = mag
        return x / (mag + self.eps)

    @torch.no_grad()
    def commit(self) -> None:
        if self._pending is not None:
            self.mag.copy_(self._pending)
            self._pending = None

    def discard(self) -> None:
        self._pending = None
