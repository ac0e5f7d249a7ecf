"""DreamerV2 recurrent state-space model with 32x32 categorical latents (shapes: ../SHAPES.md).

State: deter (N, D) GRU state and stoch (N, S, C) one-hot sample. Feature = cat(stoch.flatten, deter).
    prior:     deter_t = GRU(ELU(Linear(cat(stoch_{t-1}, a_{t-1}))), deter_{t-1});  z_t ~ Cat(prior(deter_t))
    posterior: z_t ~ Cat(post(cat(deter_t, embed_t)))
The posterior's first layer Linear(D + E -> H) is stored as two parts (deter part, embed part) so the
embed part is computed for all B*T steps in one matmul before the time loop; the prior head is applied
to all deter states after the loop. Both are the same function as one Linear on the concatenation.

Compiled (train.compile): `compiled_observe` holds torch.compile(self.observe) (set by
WorldModel.compile_update). `observe` then runs as ONE graph with the T-step loop unrolled (static shapes),
forward and backward, instead of ~40 small ops per step; outside training (no grad: analysis passes over
batches of any size) the eager loop runs, so no new shape triggers a compile.
"""
from __future__ import annotations

from typing import Dict, Optional

import torch
import torch.nn.functional as F
from torch import nn

from .compiled import region
from .dists import onehot_mode, onehot_st_sample

Tensor = torch.Tensor


class LayerNormGRUCell(nn.Module):
    """DreamerV2 GRU: gates = LayerNorm(Linear(cat(x, h))) (the Linear has a bias, as the official
    GRUCell: bias=norm is not None, CEURL dreamer_utils.py:541), update bias -1.
        r, c, u = split(gates);  c = tanh(sigmoid(r) * c);  u = sigmoid(u - 1);  h' = u * c + (1 - u) * h
    The gate arithmetic runs in fp32 (also under autocast) so the recurrent state keeps full precision."""

    def __init__(self, inp: int, size: int, update_bias: float = -1.0):
        super().__init__()
        self.linear = nn.Linear(inp + size, 3 * size)
        self.norm = nn.LayerNorm(3 * size)
        self.update_bias = update_bias

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        parts = self.linear(torch.cat([x, h.to(x.dtype)], -1))
        parts = F.layer_norm(parts.float(), self.norm.normalized_shape, self.norm.weight, self.norm.bias)
        reset, cand, update = parts.chunk(3, -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update + self.update_bias)
        return update * cand + (1 - update) * h.float()


class RSSM(nn.Module):
    def __init__(self, embed_dim: int, act_dim: int, deter: int = 200, hidden: int = 200, stoch: int = 32,
                 classes: int = 32):
        super().__init__()
        self.deter_dim, self.stoch, self.classes = deter, stoch, classes
        self.stoch_dim = stoch * classes
        self.feat_dim = self.stoch_dim + deter
        self.img_in = nn.Linear(self.stoch_dim + act_dim, hidden)
        self.gru = LayerNormGRUCell(hidden, deter)
        self.prior_net = nn.Sequential(nn.Linear(deter, hidden), nn.ELU(), nn.Linear(hidden, self.stoch_dim))
        self.post_deter = nn.Linear(deter, hidden, bias=False)   # posterior layer 1, deter part
        self.post_embed = nn.Linear(embed_dim, hidden)           # posterior layer 1, embed part (+ bias)
        self.post_out = nn.Linear(hidden, self.stoch_dim)
        self.compiled_observe = None   # torch.compile(self.observe) under train.compile (module docstring)

    # ---- helpers ----------------------------------------------------------------------------------
    def initial(self, n: int, device) -> Dict[str, Tensor]:
        return dict(deter=torch.zeros(n, self.deter_dim, device=device),
                    stoch=torch.zeros(n, self.stoch, self.classes, device=device))

    @staticmethod
    def feat(stoch: Tensor, deter: Tensor) -> Tensor:
        """(..., S, C), (..., D) -> (..., S*C + D)."""
        return torch.cat([stoch.flatten(-2).to(deter.dtype), deter], -1)

    def _logits(self, x: Tensor) -> Tensor:
        return x.float().unflatten(-1, (self.stoch, self.classes))

    def prior_logits(self, deter: Tensor) -> Tensor:
        return self._logits(self.prior_net(deter))

    def _deter_step(self, stoch: Tensor, deter: Tensor, action: Tensor) -> Tensor:
        x = F.elu(self.img_in(torch.cat([stoch.flatten(-2), action.to(stoch.dtype)], -1)))
        return self.gru(x, deter)

    # ---- one step ---------------------------------------------------------------------------------
    def img_step(self, stoch: Tensor, deter: Tensor, action: Tensor, sample: bool = True):
        """Prior step: (N,S,C), (N,D), (N,A) -> stoch (N,S,C), deter (N,D), prior logits (N,S,C)."""
        deter = self._deter_step(stoch, deter, action)
        logits = self.prior_logits(deter)
        stoch = onehot_st_sample(logits) if sample else onehot_mode(logits)
        return stoch, deter, logits

    def obs_step(self, stoch: Tensor, deter: Tensor, prev_action: Tensor, embed: Tensor, is_first: Tensor,
                 sample: bool = True):
        """Posterior step for acting. Resets state and action where is_first (N,) bool.
        -> stoch (N,S,C), deter (N,D)."""
        keep = (~is_first).to(deter.dtype)[:, None]
        stoch, deter, prev_action = stoch * keep[..., None], deter * keep, prev_action * keep
        deter = self._deter_step(stoch, deter, prev_action)
        logits = self._logits(self.post_out(F.elu(self.post_deter(deter) + self.post_embed(embed))))
        stoch = onehot_st_sample(logits) if sample else onehot_mode(logits)
        return stoch, deter

    # ---- a sequence -------------------------------------------------------------------------------
    def observe(self, embed: Tensor, action: Tensor, is_first: Tensor,
                state: Optional[Dict[str, Tensor]] = None) -> Dict[str, Tensor]:
        """Posterior over a batch of sequences.
        embed (B,T,E), action (B,T,A) (action[:, t] led to obs t), is_first (B,T) bool.
        -> deter (B,T,D), stoch (B,T,S,C), post_logits (B,T,S,C), prior_logits (B,T,S,C)."""
        compiled = region(None, self.compiled_observe)
        if compiled is not None:
            return compiled(embed, action, is_first, state)
        B, T = embed.shape[:2]
        if state is None:
            state = self.initial(B, embed.device)
        stoch, deter = state["stoch"], state["deter"]
        embed_part = self.post_embed(embed)                           # (B,T,H), one matmul for all steps
        keep = (~is_first).to(torch.float32)                          # (B,T)
        deters, stochs, logits = [], [], []
        for t in range(T):
            k = keep[:, t, None]
            stoch = stoch * k[..., None].to(stoch.dtype)
            deter = self._deter_step(stoch, deter * k, action[:, t] * k.to(action.dtype))
            lg = self._logits(self.post_out(F.elu(self.post_deter(deter) + embed_part[:, t])))
            stoch = onehot_st_sample(lg)
            deters.append(deter), stochs.append(stoch), logits.append(lg)
        deter = torch.stack(deters, 1)
        return dict(deter=deter, stoch=torch.stack(stochs, 1), post_logits=torch.stack(logits, 1),
                    prior_logits=self.prior_logits(deter))
