"""The PPO agent behind the contract (backbones/contract.py), driven by trainer.OnPolicyRun.

An on-policy backbone: the trainer steps the agent's own batched env (the registry row's `vector_env`,
backbones/ppo/vec_env.py) and hands every step of the N envs to `record`; its "batches" are the rollout
it just collected:

    out, _ = agent.policy({"state": (N,S)}, None, "explore")   # action, value, log_prob, mu, sigma
    obs2, r, done, info = env.step(out["action"])
    agent.record(obs, out, r, done, info, obs2)               # T = ppo.steps_per_env times, then
    agent.ready(None) -> True;  batch = next(agent.batches(None, start, 0))
    agent.update(batch)                                       # one PPO iteration:
        r_int = method.reward(view)             pre-training: the method's per-step reward (hook.py)
        method's own Adam steps on the rollout  (pre-training; fine-tuning where it keeps training)
        GAE on r_int (pre-training) or r_ext (fine-tuning, plain PPO), then PPO's 5 x 4 mini-batch steps

`nets` = {actor_critic: the ActorCritic (actor, critic, std), method: the method's modules}; the
fine-tuning hand-over copies actor_critic (the actor, the critic and the std parameter, as the fork's
runner resumes a policy); the method's modules, the optimisers and the generators start fresh.
The actions are PPO's Gaussian samples, not squashed to [-1, 1]: the env clips them at +-100 (the
reference's clip_actions) and scales them by 0.5 around the default pose.
A checkpoint holds the nets, PPO's optimiser, learning rate and generators, the method's optimisers and
generator, the (s, a) history before the rollout, and the rollout recorded so far with its position.
"""
from __future__ import annotations

from typing import Any, Dict, Iterator, List, Optional

import torch
from torch import nn

from ...precision import adam_choice
from ..contract import NonFiniteLossError, copy_modules, load_optimisers
from .method_table import make_method
from .nets import ActorCritic

Tensor = torch.Tensor

ROLLOUT_KEYS = ("obs", "actions", "rewards", "bootstrap", "dones", "time_outs", "values", "log_probs", "mu",
                "sigma", "embodiment_id", "next_obs")


class PPOAgent:
    precision = "fp32"
    on_policy = True

    def __init__(self, cfg, obs_spec, act_dim: int, num_embodiments: int, device):
        from .algorithm import PPO

        self.cfg, self.device = cfg, torch.device(device)
        (obs_dim,), _ = obs_spec["state"]
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.method = make_method(cfg, self.obs_dim, self.act_dim, num_embodiments)
        actor_critic = ActorCritic.from_config(cfg.ppo, self.obs_dim, self.act_dim)
        self.nets = nn.ModuleDict({"actor_critic": actor_critic, "method": self.method}).to(self.device)
        self.updates = 0
        self.pretrain = cfg.phase == "pretrain"
        self.ppo = None
        if self.device.type == "meta":   # shapes only (the hand-over check): no rollout, no generators
            return
        adam = adam_choice(cfg.train.adam, {})      # default: torch's, as rsl_rl
        self.ppo = PPO(actor_critic, cfg.ppo, self.device, seed=cfg.seed, keep_next_obs=True,
                       history=self.method.history, adam=adam)
        self.optims = {f"method/{g}": torch.optim.Adam([p for n in names for p in
                                                        self.method.get_submodule(n).parameters()], lr=lr, **adam)
                       for g, (names, lr) in self.method.groups().items()}
        self.method_generator = torch.Generator(device="cpu")
        self.method_generator.manual_seed(int(cfg.seed) + 2_000_003)
        self.last_obs: Optional[Tensor] = None

    # ---- contract -------------------------------------------------------------------------------
    @property
    def replay_spec(self):
        return {}

    @torch.no_grad()
    def policy(self, obs: Dict[str, Any], state: Any, mode: str):
        x = obs["state"].to(self.device, torch.float32)
        if mode == "eval":
            return {"action": self.nets["actor_critic"].act_inference(x)}, state
        if mode == "random":
            return {"action": torch.rand(x.shape[0], self.act_dim, device=self.device) * 2 - 1}, state
        out = self.ppo.act(x)
        return out, state

    def record(self, obs: Tensor, out: Dict[str, Tensor], reward: Tensor, done: Tensor, time_out: Tensor,
               terminal_obs: Tensor, next_obs: Tensor, embodiment_id: Tensor) -> None:
        """One step of the N envs: s_t, pi_old's output, r_t (extrinsic; 0 reward-free), done_t, the
        time-outs, s_{t+1} before any reset (the terminal obs where an episode ended), the obs the envs
        go on from (after their resets) and the true embodiment ids."""
        self.ppo.record(obs, out, reward, done, time_outs=time_out, next_obs=terminal_obs,
                        embodiment_id=embodiment_id, successor_obs=terminal_obs)
        self.last_obs = next_obs

    def ready(self, replay) -> bool:
        return self.ppo.storage.full

    def batches(self, replay, start: int, prefetch: int) -> Iterator[Dict[str, Any]]:
        while True:
            yield {"rollout": self.ppo.rollout_view(self.method.history, build_history=False)}

    def update(self, batch: Dict[str, Any]) -> Dict[str, Tensor]:
        view, m = batch["rollout"], self.method
        metrics: Dict[str, Tensor] = {}
        intrinsic = None
        if self.pretrain and m.has_reward:
            intrinsic = m.reward(view)
            if not torch.isfinite(intrinsic).all():
                raise NonFiniteLossError(f"method {m.name!r}: non-finite intrinsic reward at update {self.updates}")
            metrics["intrinsic_reward"] = intrinsic.mean()
        if m.trains_now and self.optims:
            metrics.update(self._train_method(view))
        metrics["extrinsic_reward"] = view.storage.rewards.mean()
        self.ppo.compute_returns(self.last_obs, intrinsic=intrinsic)
        metrics.update({f"ppo/{k}": v for k, v in self.ppo.update().items()})
        m.after_update()
        self.updates += 1
        return metrics

    def _train_method(self, view) -> Dict[str, Tensor]:
        sums: Dict[str, Tensor] = {}
        count = 0
        for b in self.method.rollout_batches(view, self.method_generator):
            losses, mets, _ = self.method.losses(b)
            total = sum(losses.values())
            if not torch.isfinite(total):
                raise NonFiniteLossError(f"method {self.method.name!r} loss is {float(total)} at update {self.updates}")
            for o in self.optims.values():
                o.zero_grad(set_to_none=True)
            total.backward()
            for o in self.optims.values():
                o.step()
            count += 1
            for k, v in mets.items():
                if torch.is_tensor(v) and v.ndim == 0:
                    sums[k] = sums.get(k, 0) + v.detach().float()
        return {f"method/{k}": v / max(count, 1) for k, v in sums.items()}

    def transfer_modules(self) -> List[str]:
        return self.method.transfer_modules()

    def load_pretrained(self, snapshot_state: dict) -> List[str]:
        return copy_modules(self.nets, snapshot_state, self.transfer_modules(), self.method.name)

    def state_dict(self) -> dict:
        s = self.ppo.storage
        rollout = {"step": s.step}
        if s.step:   # a checkpoint between two updates holds the steps recorded so far
            rollout.update({k: getattr(s, k).clone() for k in ROLLOUT_KEYS if getattr(s, k) is not None})
        return {"nets": self.nets.state_dict(), "ppo": self.ppo.state_dict(),
                "optims": {k: o.state_dict() for k, o in self.optims.items()},
                "method_generator": self.method_generator.get_state(), "updates": self.updates,
                "rollout": rollout, "last_obs": self.last_obs}

    def load_state_dict(self, sd: dict) -> None:
        self.nets.load_state_dict(sd["nets"])
        self.ppo.load_state_dict(sd["ppo"])
        load_optimisers(self.optims, sd["optims"])
        self.method_generator.set_state(sd["method_generator"])
        self.updates = int(sd["updates"])
        s, rollout = self.ppo.storage, sd["rollout"]
        s.step = int(rollout["step"])
        for k in ROLLOUT_KEYS:
            if k in rollout:
                getattr(s, k).copy_(rollout[k])
        s.returns_ready = False
        self.last_obs = None if sd["last_obs"] is None else sd["last_obs"].to(self.device)

    def features(self, batch: Dict[str, Any]) -> Tensor:
        """The state itself (B,T,S): the policy is an MLP of it."""
        x = batch["state"].float()
        return x if x.ndim == 3 else x[:, None]
