"""The env side of a run: env slots stepped by one batched policy.

A *slot* is one stream of episodes. Each slot plays its list of embodiments round-robin, one episode
each (the official code advances the embodiment id by one at every reset). Two layouts:

- in-process (default): one slot that cycles through all embodiments, B = 1;
- parallel (`env.parallel=true`): one vector-env worker process per embodiment, B = N.

Steps follow the DreamerV2 convention of docs/contracts.md: the record for step t holds obs_t, the
action that led to it, the reward received on arriving, and `is_first`.

A step is split in two, `Collector.act` (policy on obs_t, records of obs_t, actions sent) and
`Collector.observe` (obs_t+1 back, finished episodes reset), so that the trainer can run its updates in
between. With `overlap=True` (train.async_collect) the vector-env workers step and render during those
updates; otherwise the step runs inside `observe`. Nothing else differs: the policy runs in the
learner process on the learner's current weights (no copy to refresh), the updates due after a step
run before the next policy step, and every update sees the same committed replay in both modes.
"""
from __future__ import annotations

import contextlib
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import torch

MakeEnv = Callable[[int], "object"]  # embodiment id -> gymnasium env


@contextlib.contextmanager
def acting_threads(device: torch.device, threads: int = 1):
    """Act with one CPU thread. A policy step at batch 1-9 gains nothing from more threads, and
    OpenMP threads that spin beside the renderer's threads (llvmpipe) can slow a 1 ms step to 50 ms
    on a busy 2-core machine. Updates keep torch's thread count."""
    if device.type != "cpu":
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def episode_seed(seed: int, slot: int, episode: int) -> int:
    """A distinct, reproducible env seed for every (run seed, slot, episode)."""
    return int(np.random.SeedSequence([seed, slot, episode]).generate_state(1)[0])


def obs_to_torch(obs: Dict[str, np.ndarray], is_first: np.ndarray, device: torch.device) -> Dict[str, torch.Tensor]:
    out = {k: torch.as_tensor(v, device=device) for k, v in obs.items()}
    out["is_first"] = torch.as_tensor(is_first, device=device)
    return out


class EnvSlots:
    """B slots of embodiment envs behind one batched interface (obs dicts of (B, ...) arrays)."""

    def __init__(self, make_env: MakeEnv, slots: Sequence[Sequence[int]], seed: int, parallel: bool = False,
                 overlap: bool = False, action_dims: Optional[Dict[int, int]] = None):
        if overlap and not parallel:
            raise ValueError("overlapped steps (train.async_collect=true) need worker processes: set "
                             "env.parallel=true")
        self.slots = [list(s) for s in slots]
        self.seed = seed
        # embodiment id -> its native action size in a mixed-robot suite (the rest of the unified action
        # is unused by that robot); None: every dim is used
        self.action_dims = dict(action_dims) if action_dims else None
        self.parallel = parallel
        self.overlap = overlap
        self._actions: Optional[np.ndarray] = None  # sent by step_async, not yet collected
        self.episodes = [0] * len(self.slots)  # episodes started per slot (drives round-robin and seeds)
        if parallel:
            from envs.vector import VectorEnv

            if any(len(s) != 1 for s in self.slots):
                raise ValueError("parallel slots hold exactly one embodiment each")
            fns = [_EnvFn(make_env, s[0]) for s in self.slots]
            self.vector = VectorEnv(fns)
            self.envs = None
        else:
            self.vector = None
            self._make_env = make_env
            self.envs = [dict() for _ in self.slots]  # slot -> {embodiment id: env}, made on first use

    @property
    def size(self) -> int:
        return len(self.slots)

    def current_embodiment(self, slot: int) -> int:
        ids = self.slots[slot]
        return ids[(self.episodes[slot] - 1) % len(ids)]

    def _env(self, slot: int):
        eid = self.current_embodiment(slot)
        cache = self.envs[slot]
        if eid not in cache:
            cache[eid] = self._make_env(eid)
        return cache[eid]

    def reset(self, slot: int) -> Dict[str, np.ndarray]:
        """Start the next episode of one slot; returns that slot's obs (unbatched)."""
        s = episode_seed(self.seed, slot, self.episodes[slot])
        self.episodes[slot] += 1
        if self.parallel:
            obs, _ = self.vector.reset_one(slot, seed=s)
        else:
            obs, _ = self._env(slot).reset(seed=s)
        return obs

    def reset_all(self) -> Dict[str, np.ndarray]:
        return stack([self.reset(i) for i in range(self.size)])

    def step(self, actions: np.ndarray):
        """-> obs (B, ...), reward (B,), done (B,), terminal (B,) for a batch of actions (B, A).
        done = terminated or truncated; terminal = terminated only (a fall, not a time limit)."""
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray) -> None:
        """Hands a batch of actions (B, A) over. With overlap the workers start stepping now; otherwise
        the step runs in `step_wait`."""
        if self._actions is not None:
            raise RuntimeError("step_async() while a step is in flight: call step_wait() first")
        self._actions = np.asarray(actions)
        if self.overlap:
            self.vector.step_async(self._actions)

    def step_wait(self):
        """-> obs (B, ...), reward (B,), done (B,), terminal (B,) of the actions given to `step_async`."""
        actions, self._actions = self._actions, None
        if actions is None:
            raise RuntimeError("step_wait() without a step_async()")
        if self.parallel:
            obs, reward, term, trunc, _ = self.vector.step_wait() if self.overlap else self.vector.step(actions)
            term = np.asarray(term, bool)
            return obs, np.asarray(reward, np.float32), np.logical_or(term, trunc), term
        outs = [self._env(i).step(actions[i]) for i in range(self.size)]
        obs = stack([o[0] for o in outs])
        reward = np.array([o[1] for o in outs], np.float32)
        done = np.array([o[2] or o[3] for o in outs])
        return obs, reward, done, np.array([bool(o[2]) for o in outs])

    def close(self) -> None:
        if self.vector is not None:
            self.vector.close()
        for cache in self.envs or []:
            for env in cache.values():
                env.close()


class _EnvFn:
    """A picklable env factory for worker processes."""

    def __init__(self, make_env: MakeEnv, eid: int):
        self.make_env, self.eid = make_env, eid

    def __call__(self):
        return self.make_env(self.eid)


def stack(items: List[Dict[str, np.ndarray]]) -> Dict[str, np.ndarray]:
    return {k: np.stack([np.asarray(it[k]) for it in items]) for k in items[0]}


class Collector:
    """Steps EnvSlots with a policy and emits one replay record per slot and step.

    `act(policy_fn)` runs the policy on obs_t, hands the actions to the slots and returns the records
    of obs_t as (slot, dict) pairs of unbatched numpy; `observe()` takes obs_t+1 and returns the
    records of the episodes that ended there (their final obs) and those episodes (slot, embodiment
    id, return, length), whose slots it resets. `step(policy_fn)` is the two in a row.
    """

    def __init__(self, slots: EnvSlots, act_dim: int, device: torch.device):
        self.slots = slots
        self.act_dim = act_dim
        self.device = device
        self.obs: Optional[Dict[str, np.ndarray]] = None
        self.state = None
        B = slots.size
        self.prev_action = np.zeros((B, act_dim), np.float32)
        self.prev_reward = np.zeros(B, np.float32)
        self.is_first = np.ones(B, bool)
        self.ep_return = np.zeros(B, np.float64)
        self.ep_length = np.zeros(B, np.int64)
        self._out: Optional[Dict[str, np.ndarray]] = None  # the policy's outputs of the step in flight

    def begin(self) -> None:
        """Start fresh episodes in every slot (at run start and after a resume)."""
        self.obs = self.slots.reset_all()
        self.state = None
        self.is_first[:] = True
        self.prev_action[:] = 0
        self.prev_reward[:] = 0
        self.ep_return[:] = 0
        self.ep_length[:] = 0

    def step(self, policy_fn):
        records = self.act(policy_fn)
        more, finished = self.observe()
        return records + more, finished

    def act(self, policy_fn):
        """policy_fn(obs_torch, state) -> (out dict of tensors (B, ...), state). -> records of obs_t."""
        if self._out is not None:
            raise RuntimeError("act() twice without observe()")
        obs_t = obs_to_torch(self.obs, self.is_first, self.device)
        with acting_threads(self.device):
            out, self.state = policy_fn(obs_t, self.state)
        # the one device->host copy per step: the env needs the action on the CPU
        out_np = {k: v.detach().float().cpu().numpy() if v.is_floating_point() else v.detach().cpu().numpy()
                  for k, v in out.items()}
        action = out_np["action"].astype(np.float32)
        if self.slots.action_dims:   # zeros in a robot's unused dims, as the official replay stores them
            for i in range(self.slots.size):
                action[i, self.slots.action_dims[self.slots.current_embodiment(i)]:] = 0
            out_np["action"] = action
        records = []
        for i in range(self.slots.size):
            rec = {k: v[i] for k, v in self.obs.items()}
            rec.update({k: v[i] for k, v in out_np.items() if k != "action"})
            rec["action"] = self.prev_action[i].copy()
            rec["reward"] = np.float32(self.prev_reward[i])
            rec["is_first"] = bool(self.is_first[i])
            rec["is_terminal"] = False
            records.append((i, rec))
        self.slots.step_async(action)
        self._out = out_np
        return records

    def observe(self):
        """-> (records of final obs, finished episodes) once the step sent by `act` is done."""
        if self._out is None:
            raise RuntimeError("observe() without act()")
        out_np, self._out = self._out, None
        action = out_np["action"].astype(np.float32)
        obs, reward, done, terminal = self.slots.step_wait()
        records = []
        self.ep_return += reward
        self.ep_length += 1
        finished = []
        self.prev_action = action.copy()
        self.prev_reward = reward.copy()
        self.is_first[:] = False
        self.obs = obs
        if done.any():
            obs = {k: v.copy() for k, v in obs.items()}
            for i in np.flatnonzero(done):
                last = {k: v[i] for k, v in self.obs.items()}
                last.update({k: v[i] for k, v in out_np.items() if k != "action"})
                last["action"] = action[i].copy()
                last["reward"] = np.float32(reward[i])
                last["is_first"] = False
                last["is_terminal"] = bool(terminal[i])   # a terminal state (not a time limit)
                records.append((int(i), last))  # the final obs of the episode
                finished.append(dict(slot=int(i), embodiment_id=self.slots.current_embodiment(int(i)),
                                     ret=float(self.ep_return[i]), length=int(self.ep_length[i])))
                self.ep_return[i] = 0
                self.ep_length[i] = 0
                new = self.slots.reset(int(i))
                for k in obs:
                    obs[k][i] = new[k]
                self.prev_action[i] = 0
                self.prev_reward[i] = 0
                self.is_first[i] = True
            self.obs = obs
        return records, finished
