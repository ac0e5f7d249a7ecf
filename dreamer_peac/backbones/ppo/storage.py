"""The PPO rollout: T steps x N envs, time-major, on the update's device; GAE, returns, mini-batches.

As the fork's `rsl_rl/storage/rollout_storage.py` `RolloutStorage` (github:ZiwenZhuang/parkour at 96317ac),
for a Markovian policy and one observation for actor and critic:

- per step t and env n: s_t, a_t, the extrinsic reward r_t, done_t (the episode ended after this step:
  a termination or a time-out), time_out_t, V(s_t), log pi_old(a_t | s_t), the old mean and std;
  T = ppo.steps_per_env (24), N = ppo.num_envs (4096).
- time-out bootstrapping: a step that ended by time-out gets + gamma * V to its reward, since done_t
  stops the recursion below; V is V(s_t), the value stored when acting (ppo.py:115-116: the fork's envs
  reset in place and never return the truncated successor), or, with `successor_values`, V(s_{t+1}) of
  the truncated successor where the env returns it (ppo.timeout_bootstrap=successor). The term is kept
  apart from r_t (`bootstrap`) so that a method's intrinsic reward can replace r_t and keep it.
- GAE (rollout_storage.py:138-148), with V(s_T) from the obs after the last step:
      delta_t = r_t + (1 - done_t) gamma V(s_{t+1}) - V(s_t)
      A_t     = delta_t + (1 - done_t) gamma lambda A_{t+1};     R_t = A_t + V(s_t)
  then the advantages are normalised over the whole rollout, (A - mean) / (std + 1e-8) (:151-152; std is
  the unbiased one, torch's default).
- mini-batches (:162-200): ONE permutation of the T*N samples, reused by every epoch, cut into
  `mini_batches` equal slices. The fork draws it with torch.randperm from the global RNG; here the caller
  passes it (PPO.update draws it from its own torch.Generator, so runs are reproducible).

Beyond the fork, for the method hook (backbones/ppo/hook.py): s_{t+1} (the successor the env stepped to,
the terminal obs where the episode ended) and the embodiment id per step, and `history(H)`, the H
(s, a) pairs before s_t of every step, read across the rollout boundary from the last H steps of the
previous rollout (kept by `clear`).
"""
from __future__ import annotations

from typing import Dict, Iterator, Optional, Tuple

import torch

Tensor = torch.Tensor

STEP_KEYS = ("obs", "actions", "values", "returns", "advantages", "log_probs", "mu", "sigma")


class RolloutStorage:
    def __init__(self, num_envs: int, steps: int, obs_dim: int, act_dim: int, device="cpu",
                 keep_next_obs: bool = False, history: int = 0):
        if num_envs <= 0 or steps <= 0:
            raise ValueError(f"num_envs and steps must be > 0, got {num_envs}, {steps}")
        self.num_envs, self.steps, self.obs_dim, self.act_dim = num_envs, steps, obs_dim, act_dim
        self.device = torch.device(device)
        T, N, S, A = steps, num_envs, obs_dim, act_dim
        z = lambda *shape, dtype=torch.float32: torch.zeros(*shape, dtype=dtype, device=self.device)  # noqa: E731
        self.obs, self.actions = z(T, N, S), z(T, N, A)
        self.rewards, self.bootstrap = z(T, N), z(T, N)
        self.dones, self.time_outs = z(T, N, dtype=torch.bool), z(T, N, dtype=torch.bool)
        self.values, self.log_probs = z(T, N), z(T, N)
        self.mu, self.sigma = z(T, N, A), z(T, N, A)
        self.returns, self.advantages = z(T, N), z(T, N)
        self.embodiment_id = z(T, N, dtype=torch.long)
        self.next_obs = z(T, N, S) if keep_next_obs else None
        # the H steps before this rollout, for history(): (obs, actions, dones), dones True = no data
        self.history_len = int(history)
        H = self.history_len
        self.prev_obs, self.prev_actions = z(H, N, S), z(H, N, A)
        self.prev_dones = torch.ones(H, N, dtype=torch.bool, device=self.device)
        self.step = 0
        self.returns_ready = False

    # ------------------------------------------------------------------ filling
    def add(self, obs: Tensor, actions: Tensor, rewards: Tensor, dones: Tensor, values: Tensor,
            log_probs: Tensor, mu: Tensor, sigma: Tensor, gamma: float, time_outs: Optional[Tensor] = None,
            next_obs: Optional[Tensor] = None, embodiment_id: Optional[Tensor] = None,
            successor_values: Optional[Tensor] = None) -> None:
        """Record one env step of all N envs: obs (N,S) = s_t, actions (N,A), rewards (N,) extrinsic,
        dones (N,) (any end: termination or time-out), values (N,) = V(s_t), log_probs (N,), mu / sigma
        (N,A) of pi_old; time_outs (N,) bool; next_obs (N,S) = s_{t+1} (needed when keep_next_obs);
        successor_values (N,) = V(s_{t+1}) for the time-out bootstrap in place of V(s_t)."""
        if self.step >= self.steps:
            raise RuntimeError(f"rollout overflow: {self.steps} steps already recorded (call clear())")
        t = self.step
        self.returns_ready = False
        self.obs[t].copy_(obs)
        self.actions[t].copy_(actions)
        self.rewards[t].copy_(rewards.reshape(-1))
        self.dones[t].copy_(dones.reshape(-1).bool())
        self.values[t].copy_(values.reshape(-1))
        self.log_probs[t].copy_(log_probs.reshape(-1))
        self.mu[t].copy_(mu)
        self.sigma[t].copy_(sigma)
        if time_outs is not None:
            to = time_outs.reshape(-1).to(self.device)
            self.time_outs[t].copy_(to.bool())
            boot_v = self.values[t] if successor_values is None else successor_values.reshape(-1)
            # the fork's arithmetic: gamma * (V * time_out), added to the reward (ppo.py:116)
            self.bootstrap[t].copy_(gamma * (boot_v * to.to(boot_v.dtype)))
        else:
            self.time_outs[t].zero_()
            self.bootstrap[t].zero_()
        if self.next_obs is not None:
            if next_obs is None:
                raise ValueError("this rollout keeps s_{t+1} for a method: pass next_obs")
            self.next_obs[t].copy_(next_obs)
        if embodiment_id is not None:
            self.embodiment_id[t].copy_(embodiment_id.reshape(-1))
        self.step += 1

    @property
    def full(self) -> bool:
        return self.step == self.steps

    def clear(self) -> None:
        """Start the next rollout; the last H steps stay as the history of its first steps."""
        self.returns_ready = False
        H = self.history_len
        if H and self.step:
            k = min(H, self.step)
            self.prev_obs = torch.cat([self.prev_obs[k:], self.obs[self.step - k:self.step]])
            self.prev_actions = torch.cat([self.prev_actions[k:], self.actions[self.step - k:self.step]])
            self.prev_dones = torch.cat([self.prev_dones[k:], self.dones[self.step - k:self.step]])
        self.step = 0

    # ------------------------------------------------------------------ returns
    def rewards_for_gae(self, intrinsic: Optional[Tensor] = None, mode: str = "replace",
                        scale: float = 1.0) -> Tensor:
        """(T,N) the reward GAE reads: r_t (extrinsic), or the method's intrinsic reward in its place
        ("replace") or added to it ("add"), each times `scale`; then + the time-out bootstrap."""
        if intrinsic is None:
            r = self.rewards
        else:
            if tuple(intrinsic.shape) != (self.steps, self.num_envs):
                raise ValueError(f"intrinsic reward must be (T, N) = ({self.steps}, {self.num_envs}), got "
                                 f"{tuple(intrinsic.shape)}")
            intrinsic = intrinsic.to(self.device, self.rewards.dtype)
            if mode == "replace":
                r = scale * intrinsic
            elif mode == "add":
                r = self.rewards + scale * intrinsic
            else:
                raise ValueError(f"intrinsic mode must be 'replace' or 'add', got {mode!r}")
        return r + self.bootstrap

    def compute_returns(self, last_values: Tensor, gamma: float, lam: float,
                        intrinsic: Optional[Tensor] = None, mode: str = "replace", scale: float = 1.0) -> None:
        """GAE(gamma, lambda) over the full rollout; last_values (N,) = V(s_T). Sets returns and the
        normalised advantages."""
        if not self.full:
            raise RuntimeError(f"compute_returns needs a full rollout: {self.step} of {self.steps} steps")
        rewards = self.rewards_for_gae(intrinsic, mode, scale)
        last_values = last_values.reshape(-1).to(self.device)
        advantage = 0
        for t in reversed(range(self.steps)):
            next_values = last_values if t == self.steps - 1 else self.values[t + 1]
            not_done = 1.0 - self.dones[t].float()
            delta = rewards[t] + not_done * gamma * next_values - self.values[t]
            advantage = delta + not_done * gamma * lam * advantage
            self.returns[t] = advantage + self.values[t]
        adv = self.returns - self.values
        self.advantages = (adv - adv.mean()) / (adv.std() + 1e-8)
        self.returns_ready = True

    # ------------------------------------------------------------------ mini-batches
    def mini_batches(self, num_mini_batches: int, epochs: int, perm: Tensor) -> Iterator[Dict[str, Tensor]]:
        """`epochs` passes over the rollout, each cut by the one permutation `perm` of the T*N samples into
        num_mini_batches slices: dicts of obs (M,S), actions (M,A), values, returns, advantages, log_probs
        (M,), mu, sigma (M,A); M = T*N // num_mini_batches."""
        if not (self.full and self.returns_ready):
            raise RuntimeError("mini-batches need a full rollout with its returns computed (compute_returns)")
        n = self.steps * self.num_envs
        if n % num_mini_batches:
            raise ValueError(f"{n} samples do not divide into {num_mini_batches} equal mini-batches")
        if perm.numel() != n:
            raise ValueError(f"the permutation has {perm.numel()} entries for {n} samples")
        size = n // num_mini_batches
        perm = perm.to(self.device)
        flat = {k: getattr(self, k).flatten(0, 1) for k in STEP_KEYS}
        for _ in range(epochs):
            for i in range(num_mini_batches):
                idx = perm[i * size:(i + 1) * size]
                yield {k: v[idx] for k, v in flat.items()}

    # ------------------------------------------------------------------ for methods
    def history(self, length: Optional[int] = None, envs=None) -> Tuple[Tensor, Tensor]:
        """The `length` (s, a) pairs before s_t of every recorded step, oldest first:
        pairs (T,N,H,S+A) = cat(s_{t-H+k}, a_{t-H+k}) for k = 0..H-1, and valid (T,N,H) bool, False where the
        pair belongs to an earlier episode (an episode ended at or after it, before t) or precedes the
        first rollout; invalid pairs are zeros. H <= the storage's `history`; `envs` (a slice or an index
        tensor) restricts N to those envs."""
        H = self.history_len if length is None else int(length)
        if H > self.history_len:
            raise ValueError(f"history({H}) exceeds the {self.history_len} steps this rollout keeps")
        T = self.step
        lo = self.history_len - H
        sel = slice(None) if envs is None else envs
        obs = torch.cat([self.prev_obs[lo:, sel], self.obs[:T, sel]])             # (H+T, N, S)
        act = torch.cat([self.prev_actions[lo:, sel], self.actions[:T, sel]])
        dones = torch.cat([self.prev_dones[lo:, sel], self.dones[:T, sel]])        # (H+T, N)
        pairs_all = torch.cat([obs, act], -1)
        # c[j] = number of episode ends in steps 0..j-1 of the joined timeline; pair j is in s_t's episode
        # (t = H + i in the joined timeline) iff no end in j..t-1: c[t] == c[j]
        c = torch.cat([torch.zeros_like(dones[:1], dtype=torch.long), dones.long().cumsum(0)])   # (H+T+1, N)
        ar = torch.arange(T, device=obs.device)[:, None] + torch.arange(H, device=obs.device)[None]  # (T,H)
        pairs = pairs_all[ar]                                            # (T, H, N, S+A)
        valid = c[ar] == c[(torch.arange(T, device=obs.device) + H)][:, None]   # (T, H, N)
        pairs = pairs * valid[..., None]
        return pairs.permute(0, 2, 1, 3), valid.permute(0, 2, 1)
