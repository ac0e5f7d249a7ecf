"""train.compile's one rule for every compiled region of the update (encoder, decoder, RSSM observe,
imagination, the method's losses, the behaviour's score): the compiled callable runs only inside the update."""
from __future__ import annotations

from typing import Callable, Optional

import torch


def region(eager: Optional[Callable], compiled: Optional[Callable]) -> Optional[Callable]:
    """`compiled` where it exists and gradients are on (the update) and no compile is tracing already;
    else `eager`. Acting, evaluation and analysis passes (no grad, batches of any size) thus run eager, so a
    new batch size is never a new compile (nor, on CUDA, a new graph capture)."""
    if compiled is not None and torch.is_grad_enabled() and not torch.compiler.is_compiling():
        return compiled
    return eager
