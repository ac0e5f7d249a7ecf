"""One unified action space for embodiments with different action sizes (CE-MDP, PEAC Sec. 3).

The agent acts in ``unified_dim`` dims. An embodiment with ``native_dim <= unified_dim`` actuators uses
the first ``native_dim`` of them (slice); its own actions map back by zero padding. The projector works on
single actions (A,) and batches (..., A).
"""
from __future__ import annotations

import numpy as np


class ActionProjector:
    def __init__(self, native_dim: int, unified_dim: int):
        native_dim, unified_dim = int(native_dim), int(unified_dim)
        if native_dim < 1 or unified_dim < 1:
            raise ValueError(f"action dims must be >= 1, got native_dim={native_dim}, "
                             f"unified_dim={unified_dim}")
        if native_dim > unified_dim:
            raise ValueError(f"native action dim {native_dim} exceeds the unified dim "
                             f"{unified_dim}")
        self.native_dim = native_dim
        self.unified_dim = unified_dim

    @property
    def identity(self) -> bool:
        return self.native_dim == self.unified_dim

    def to_native(self, action: np.ndarray) -> np.ndarray:
        """Unified (..., unified_dim) -> native (..., native_dim), by slicing (a view)."""
        action = np.asarray(action)
        if action.shape[-1:] != (self.unified_dim,):
            raise ValueError(f"expected an action of shape (..., {self.unified_dim}), got "
                             f"{action.shape}")
        return action if self.identity else action[..., :self.native_dim]

    def to_unified(self, action: np.ndarray) -> np.ndarray:
        """Native (..., native_dim) -> unified (..., unified_dim), by zero padding."""
        action = np.asarray(action)
        if action.shape[-1:] != (self.native_dim,):
            raise ValueError(f"expected an action of shape (..., {self.native_dim}), got "
                             f"{action.shape}")
        if self.identity:
            return action
        out = np.zeros(action.shape[:-1] + (self.unified_dim,), dtype=action.dtype)
        out[..., :self.native_dim] = action
        return out

    def __repr__(self) -> str:
        return f"ActionProjector(native_dim={self.native_dim}, unified_dim={self.unified_dim})"
