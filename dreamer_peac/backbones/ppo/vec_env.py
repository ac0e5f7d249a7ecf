"""The batched env PPO steps: envs/a1_batch.py's A1BatchEnv built from a run's config.

The trainer's env slots step one gymnasium env per slot; an on-policy backbone over N = 256..4096 envs
brings its own vector env instead (the registry row's `vector_env`, trainer.OnPolicyRun). It has the
A1BatchEnv interface:

    env.reset() -> obs (N, S) float32
    env.step(actions (N, A)) -> obs, reward (N,), done (N,), info {time_out, terminal_obs, episode?}
    env.embodiment_ids (N,), env.obs_dim, env.action_dim, env.state_dict(), env.load_state_dict(sd)

`env_spec(cfg)` gives the observation and action sizes without building one (the fine-tuning hand-over
check builds its agent from them).
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import numpy as np


def make_vector_env(cfg, ids: Sequence[int], reward_free: bool, seed: int, num_envs: Optional[int] = None,
                    random_start: bool = True):
    """N A1-disabled envs of cfg's suite and task cycling through the embodiment ids `ids`."""
    from envs.a1_batch import A1BatchEnv

    p = cfg.ppo
    return A1BatchEnv(cfg.env.suite, cfg.env.task, num_envs=int(num_envs or p.num_envs), seed=int(seed),
                      embodiments=list(ids), obs=p.obs, reward=p.reward, reward_free=reward_free,
                      levels=p.terrain_levels, tracks=p.terrain_tracks, episode_steps=cfg.env.episode_frames,
                      domain_rand=p.domain_rand, random_start=random_start, nthread=p.nthread or None)


def env_spec(cfg) -> Tuple[Dict[str, tuple], int]:
    """({"state": ((S,), float32)}, A) of the batched env cfg builds."""
    from envs import a1 as A
    from envs.a1_batch import OBS_PARTS, OBS_SETS

    dim = sum(OBS_PARTS[k] for k in OBS_SETS[cfg.ppo.obs])
    return {"state": ((dim,), np.dtype(np.float32))}, int(A.NUM_JOINTS)
