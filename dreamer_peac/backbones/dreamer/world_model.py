"""DreamerV2 world model: encoder, RSSM, decoder and (outside pre-training) a reward head.

Loss (per update, means over B and T):
    image_scale * NLL(decoder) + reward_scale * NLL(reward) [+ discount NLL] + kl_scale * KL_balanced
Heads not listed in `grad_heads` are trained on detached features (they do not shape the model).
Pre-training builds no reward head at all: it structurally cannot use an env reward.
"""
from __future__ import annotations

import functools
from typing import Dict, List, Tuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .nets import (RSSM, ConvDecoder, ConvEncoder, MLPDecoder, MLPEncoder, ScalarHead, kl_balanced, region,
                   preprocess_image, unit_normal_nll)
from ...precision import CHANNELS_LAST_MIN_FRAMES

Tensor = torch.Tensor


# ---- train.compile -------------------------------------------------------------------------------
def compile_options(device) -> Dict:
    """torch.compile settings of the update's compiled regions (encoder, decoder, RSSM observe, imagine).

    dynamic=False everywhere: the training shapes never change (B, T, H fixed by the config), and a static
    graph is what CUDA graphs need; an acting or evaluation batch of another size is one more static
    compile of the encoder, and recompilations stay bounded by torch._dynamo.config.recompile_limit
    (8 per function by default; past it dynamo runs that function eagerly, with a warning).
    CUDA: mode="reduce-overhead", i.e. inductor kernels replayed as CUDA graphs (cudagraph trees). The
    update is thousands of small kernels (a 50-step RSSM loop and a 15-step rollout, tiny matmuls and
    pointwise ops), so its GPU time is kernel-launch overhead; one graph replay per region removes it. The
    parameters are static inputs (updated in place by Adam) and the shapes are static, as cudagraph trees
    ask; they also ask that no region output outlive the next update (the agent's metrics are new tensors;
    a method that stored a region's output itself would have to clone it). Not yet run on a GPU.
    "max-autotune-no-cudagraphs" would only tune GEMM tiles at a long compile, and leave the launches.
    CPU: inductor's default mode (C++/OpenMP kernels). reduce-overhead means nothing without CUDA, and
    max-autotune would add GEMM-template benchmarking to an already long compile (docs/performance.md)."""
    if torch.device(device).type == "cuda":
        return dict(mode="reduce-overhead", dynamic=False)
    return dict(dynamic=False)


@functools.lru_cache(maxsize=None)
def compiler_problem(device_type: str) -> str:
    """'' where torch.compile works on this device type, else why not (once per process: a tiny probe).
    On CPU inductor builds C++ kernels, so it needs a C++ compiler (torch._inductor.config.cpp.cxx,
    g++ by default, or $CXX)."""
    if device_type == "cpu":
        from torch._inductor import cpp_builder
        try:
            cxx = cpp_builder.get_cpp_compiler()
        except Exception as e:  # noqa: BLE001 (InvalidCxxCompiler and friends)
            return (f"torch.compile on CPU needs a C++ compiler (inductor builds C++ kernels); none found "
                    f"({type(e).__name__}: {e}). Install g++ (apt-get install g++) or set CXX, or use "
                    f"train.compile=false")
    else:
        cxx = ""
    try:
        x = torch.ones(4, device=device_type)
        torch.compile(lambda v: torch.tanh(v) * 2 + 1, dynamic=False)(x)
    except Exception as e:  # noqa: BLE001
        return f"torch.compile fails on {device_type}{f' (compiler {cxx})' if cxx else ''}: {type(e).__name__}: {e}"
    return ""


class WorldModel(nn.Module):
    def __init__(self, cfg, obs_space: Dict[str, tuple], act_dim: int):
        super().__init__()
        m = cfg.model
        self.cfg = m
        self.obs_key = "image" if m.obs == "pixels" else "state"
        if self.obs_key not in obs_space:
            raise ValueError(f"model.obs={m.obs} needs obs key {self.obs_key!r}; got {sorted(obs_space)}")
        obs_shape = tuple(obs_space[self.obs_key][0])
        self.obs_shape = obs_shape
        if self.obs_key == "image":
            self.encoder = ConvEncoder(m.encoder.cnn_depth, m.encoder.cnn_kernel, obs_shape[0], obs_shape[-1])
        else:
            self.encoder = MLPEncoder(int(np.prod(obs_shape)), m.encoder.mlp_layers, m.encoder.mlp_units)
        r = m.rssm
        self.rssm = RSSM(self.encoder.out_dim, act_dim, r.deter, r.hidden, r.stoch, r.classes)
        self.feat_dim = self.rssm.feat_dim
        if self.obs_key == "image":
            self.decoder = ConvDecoder(self.feat_dim, m.decoder.cnn_depth, m.decoder.cnn_kernels, obs_shape[0],
                                       m.decoder.out_act)
        else:
            self.decoder = MLPDecoder(self.feat_dim, int(np.prod(obs_shape)), m.decoder.mlp_layers,
                                      m.decoder.mlp_units)
        self.reward = ScalarHead(self.feat_dim, m.head_layers, m.head_units) if cfg.phase != "pretrain" else None
        self.discount = ScalarHead(self.feat_dim, m.head_layers, m.head_units) if m.discount_head else None
        self.channels_last = False
        self.compiled_imagine = None     # behavior.imagine compiled, under train.compile (compile_update)
        self.compiled_encoder = self.compiled_decoder = None    # their forwards, likewise

    def compile_update(self, device) -> Dict:
        """train.compile: compile the encoder, the decoder, the RSSM observe loop and the imagination rollout
        (behavior.imagine, which every behaviour calls) with `compile_options(device)` -> those options (the
        agent compiles the method's and the behaviour's regions with them). Each is one graph with its loop
        unrolled (T = batch_length posterior steps, H = horizon prior steps); gradients flow through them as
        through the eager code. Every compiled region runs only where gradients are on (the update); acting,
        evaluation and analysis passes (no grad, batches of any size) run the eager modules, so a new
        acting or evaluation batch size is never a new compile (nor, on CUDA, a new graph capture)."""
        from .behavior import imagine
        opts = compile_options(device)
        # compiled forwards of the modules (functions, not submodules: the state_dict keys stay as they are)
        self.compiled_encoder = torch.compile(self.encoder.forward, **opts)
        self.compiled_decoder = torch.compile(self.decoder.forward, **opts)
        self.rssm.compiled_observe = torch.compile(self.rssm.observe, **opts)
        self.compiled_imagine = torch.compile(imagine, **opts)
        return opts

    # ---- observations ------------------------------------------------------------------------------
    def preprocess(self, obs: Tensor) -> Tensor:
        """(..., *obs_shape) raw -> float model input (images in [-0.5, 0.5])."""
        return preprocess_image(obs) if self.obs_key == "image" else obs.float()

    def _channels_last(self, frames: int) -> bool:
        """Whether a conv pass over this many frames runs channels_last (precision.CHANNELS_LAST_MIN_FRAMES)."""
        return self.channels_last and frames >= CHANNELS_LAST_MIN_FRAMES

    def encode(self, x: Tensor) -> Tensor:
        """Preprocessed obs (N, *obs_shape) -> embedding (N, E); all B*T frames in one conv pass."""
        if x.dim() == 4 and self._channels_last(x.shape[0]):
            x = x.contiguous(memory_format=torch.channels_last)
        return region(self.encoder, self.compiled_encoder)(x)

    def observe(self, batch: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """Posterior states of a batch: feat (B,T,F), deter, stoch, post/prior logits, obs (B,T,...)."""
        raw = batch[self.obs_key]
        B, T = raw.shape[:2]
        if raw.dim() == 5 and self._channels_last(B * T):
            # Reorder the uint8 frames (a quarter of the bytes of floats); the float image keeps that layout,
            # so the encoder input and the reconstruction target need no further copy.
            raw = raw.flatten(0, 1).contiguous(memory_format=torch.channels_last).unflatten(0, (B, T))
        obs = self.preprocess(raw)
        embed = self.encode(obs.flatten(0, 1)).unflatten(0, (B, T))
        post = self.rssm.observe(embed, batch["action"], batch["is_first"].bool())
        post["feat"] = self.rssm.feat(post["stoch"], post["deter"])
        post["embed"] = embed                                            # (B,T,E), for ICM / Plan2Explore
        post["obs"] = obs
        return post

    # ---- heads ---------------------------------------------------------------------------------
    def predict_reward(self, feat: Tensor) -> Tensor:
        if self.reward is None:
            raise RuntimeError("no reward head in phase=pretrain (pre-training never uses an env reward)")
        return self.reward(feat).float()

    def predict_discount(self, feat: Tensor) -> Tensor:
        """gamma * P(not terminal) (discount head) or the constant gamma. (..., F) -> (...)."""
        if self.discount is None:
            return torch.full(feat.shape[:-1], self.cfg.discount, device=feat.device)
        return self.cfg.discount * torch.sigmoid(self.discount(feat).float())

    def decode(self, feat: Tensor) -> Tensor:
        """(N, F) -> reconstruction mean (N, *obs_shape); all B*T at once."""
        out = region(self.decoder, self.compiled_decoder)(feat, channels_last=self._channels_last(feat.shape[0]))
        return out.reshape(out.shape[0], *self.obs_shape)

    # ---- loss ----------------------------------------------------------------------------------
    def loss(self, batch: Dict[str, Tensor], grad_heads: List[str]) -> Tuple[Tensor, Dict, Dict]:
        """-> (loss 0-d, post dict with `kl` (B,T), metrics)."""
        m = self.cfg
        post = self.observe(batch)
        feat = post["feat"]                                              # (B,T,F)
        B, T = feat.shape[:2]
        kl_loss, kl = kl_balanced(post["post_logits"], post["prior_logits"], m.kl_balance, m.kl_free)
        post["kl"] = kl                                                  # (B,T)

        def head_in(name):
            return feat if name in grad_heads else feat.detach()

        target = post.pop("obs").flatten(0, 1)               # (BT, *obs), channels_last already (observe)
        recon = self.decode(head_in("decoder").flatten(0, 1))
        image_nll = unit_normal_nll(recon.float(), target, len(self.obs_shape)).mean()
        loss = m.image_scale * image_nll + m.kl_scale * kl_loss
        metrics = dict(image_nll=image_nll.detach(), kl=kl.detach().mean(), kl_loss=kl_loss.detach())
        if self.reward is not None:
            if "reward" not in batch:
                raise KeyError("phase needs batch['reward'] (only pre-training batches have none)")
            reward_nll = unit_normal_nll(self.predict_reward(head_in("reward")), batch["reward"].float(), 0).mean()
            loss = loss + m.reward_scale * reward_nll
            metrics["reward_nll"] = reward_nll.detach()
        if self.discount is not None:
            cont = 1.0 - batch.get("is_terminal", torch.zeros(B, T, device=feat.device)).float()
            disc_logit = self.discount(head_in("discount")).float()
            disc_nll = F.binary_cross_entropy_with_logits(disc_logit, cont)
            loss = loss + disc_nll
            metrics["discount_nll"] = disc_nll.detach()
        metrics["wm_loss"] = loss.detach()
        return loss, post, metrics
