"""Pieces of the number-by-number parity harnesses: a deterministic CPU block, the official weights copied
into ours, the gradients recorded at each optimiser step, the pinned draws."""
from __future__ import annotations

import contextlib
from typing import Callable, Dict, List, Optional, Sequence

import torch

Tensor = torch.Tensor


@contextlib.contextmanager
def deterministic_cpu(threads: int = 1):
    """`threads` torch threads and deterministic algorithms for the block (restored after)."""
    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)


def copy_params(theirs: Dict[str, Tensor], mine: Dict[str, Tensor], name_of: Callable[[str], str], who: str,
                unused: Sequence[str] = ()) -> None:
    """Every official parameter (`theirs`, by official name) -> ours (`mine`, by our name; name_of(ours) is
    the official name). Raises on a parameter of either side left without a counterpart (except official
    names starting with one of `unused`) and on a shape mismatch; `who` starts the messages."""
    used = set()
    with torch.no_grad():
        for name, p in mine.items():
            src = name_of(name)
            if src not in theirs:
                raise KeyError(f"{who}: {name} -> {src}, which the official agent does not have")
            if tuple(p.shape) != tuple(theirs[src].shape):
                raise RuntimeError(f"{who}: {name} {tuple(p.shape)} != official {src} {tuple(theirs[src].shape)}")
            p.copy_(theirs[src])
            used.add(src)
    left = sorted(n for n in set(theirs) - used if not (unused and n.startswith(tuple(unused))))
    if left:
        raise RuntimeError(f"{who}: official parameters with no counterpart in ours: {left}")


class GradRecorder:
    """A step pre-hook on each of `optimisers`: the gradient of every parameter it holds at its step (after
    that loss's backward), by the parameter's name in `named`, into `grads`: {name: grad or None} (a later
    step overwrites), or with `every_step` {name: [grad at its 1st step, 2nd, ...]}. Assign a fresh dict to
    `grads` to start a new record; `close()` (or the end of a with block) removes the hooks."""

    def __init__(self, named: Dict[str, Tensor], optimisers: Sequence[torch.optim.Optimizer],
                 every_step: bool = False, grads: Optional[Dict] = None):
        self.grads: Dict = {} if grads is None else grads
        names = {id(p): n for n, p in named.items()}

        def hook(optimizer, args, kwargs):
            for group in optimizer.param_groups:
                for p in group["params"]:
                    g = None if p.grad is None else p.grad.detach().clone()
                    if every_step:
                        self.grads.setdefault(names[id(p)], []).append(g)
                    else:
                        self.grads[names[id(p)]] = g
        self.handles: List = [o.register_step_pre_hook(hook) for o in optimisers]

    def close(self) -> None:
        for h in self.handles:
            h.remove()
        self.handles = []

    def __enter__(self) -> "GradRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class DrawQueue:
    """Prepared draws (pinned noise) handed out in order by `next(shape)`, each request's shape checked
    against the draw's; `who` and `what` name the side and the draws in the errors."""

    def __init__(self, who: str, what: str, draws: Sequence[Tensor]):
        self.who, self.what, self.draws, self.used = who, what, list(draws), 0

    def next(self, shape) -> Tensor:
        if self.used >= len(self.draws):
            raise RuntimeError(f"{self.who}: {self.what} draw {self.used + 1} requested, {len(self.draws)} prepared")
        x = self.draws[self.used]
        if tuple(shape) != tuple(x.shape):
            raise RuntimeError(f"{self.who}: {self.what} draw {self.used + 1} has shape {tuple(shape)}, "
                               f"prepared {tuple(x.shape)}")
        self.used += 1
        return x

    def check_done(self) -> None:
        if self.used != len(self.draws):
            raise RuntimeError(f"{self.who}: {self.used} {self.what} draws used, {len(self.draws)} prepared")
