"""Cross-embodiment environment suites (stands alone: imports nothing from dreamer_peac).

    from envs import make_env, get_suite, list_suites
    env = make_env("walker_mass", "walk", embodiment_id=5)       # an unseen embodiment (mass 0.4)
    obs, info = env.reset(seed=0)                                  # obs["image"]: (3, 64, 64) uint8

Importing this package is cheap: it imports neither MuJoCo nor dm_control. The rendering backend is
chosen (``envs.rendering.ensure_backend``) when the first env is built.

Gymnasium ids (registered on import): ``dreamer_peac/<suite>-<task>-v0``, with the embodiment and the
other :func:`make_env` arguments as keyword arguments, e.g.
``gymnasium.make("dreamer_peac/quadruped_damping-jump-v0", embodiment_id=2, reward_free=True)``; a
pair task of a mixed suite is spelled with "." there (``walker_humanoid-walker_run.humanoid_walk-v0``).
"""
from __future__ import annotations

from typing import Optional

from envs.actions import ActionProjector
from envs.registry import SUITES, EmbodimentSpec, SuiteSpec, get_suite, list_suites

__all__ = ["make_env", "get_suite", "list_suites", "SuiteSpec", "EmbodimentSpec", "ActionProjector",
           "SUITES", "GYM_NAMESPACE", "gym_id", "register_gym_envs"]

GYM_NAMESPACE = "dreamer_peac"


DMC_ACTION_REPEAT = 2        # the paper's DMC-pixels setting
DMC_EPISODE_FRAMES = 1000    # control steps per episode (500 agent steps)


def make_env(suite: str, task: str, embodiment_id: int, seed: Optional[int] = 0,
             image_size: int = 64, action_repeat: Optional[int] = None,
             episode_frames: Optional[int] = None, reward_free: bool = False,
             obs_state: bool = False, shadowsize: int = 0, **kw):
    """Builds one embodiment env of ``suite`` (gymnasium API, see docs/contracts.md).

    ``action_repeat`` / ``episode_frames`` default (None) to the suite kind's own setting: 2 / 1000 for
    DMC; robosuite suites get them only when given (its module has its own defaults).

    ``reward_free=True`` (pre-training): the task reward is never computed; reward is 0.0 and info has
    no reward. Extra DMC keywords: ``camera`` (index; default the suite's), ``obs_scale`` (adds
    ``embodiment_scale`` to the observations), ``pixels=False`` (no frames and no GL context: state
    observations only, needs ``obs_state=True``). All arguments are validated before any simulation.
    """
    spec = get_suite(suite)
    spec.check_task(task)
    emb = spec.embodiment(embodiment_id)
    if spec.kind == "dmc":
        from envs.dmc import DMCEnv   # imports dm_control after the backend choice
        return DMCEnv(spec, task, emb.id, seed=seed, image_size=image_size,
                      action_repeat=DMC_ACTION_REPEAT if action_repeat is None else action_repeat,
                      episode_frames=DMC_EPISODE_FRAMES if episode_frames is None
                      else episode_frames,
                      reward_free=reward_free, obs_state=obs_state, shadowsize=shadowsize, **kw)
    if spec.kind == "robosuite":
        from envs.rendering import ensure_backend
        ensure_backend()
        from envs.robosuite_env import make_robosuite_env
        if action_repeat is not None:
            kw["action_repeat"] = action_repeat
        if episode_frames is not None:
            kw["episode_frames"] = episode_frames
        return make_robosuite_env(spec, emb, task, seed=seed, image_size=image_size,
                                  reward_free=reward_free, obs_state=obs_state,
                                  shadowsize=shadowsize, **kw)
    if spec.kind == "a1":
        from envs.a1 import make_a1_env   # A1-disabled (needs pybullet's a1 assets)
        if action_repeat is not None:
            kw["action_repeat"] = action_repeat
        if episode_frames is not None:
            kw["episode_frames"] = episode_frames
        return make_a1_env(spec, emb, task, seed=seed, image_size=image_size,
                           reward_free=reward_free, obs_state=obs_state, shadowsize=shadowsize, **kw)
    raise ValueError(f"suite {spec.name!r} has unknown kind {spec.kind!r}; valid kinds: "
                     f"['dmc', 'robosuite', 'a1']")


def gym_id(suite: str, task: str) -> str:
    """``dreamer_peac/<suite>-<task>-v0``; a pair task's "+" is written "." (gymnasium ids allow
    letters, digits, "_", "-", ".", ":" only): ``dreamer_peac/walker_cheetah-walker_stand.cheetah_run-v0``."""
    return f"{GYM_NAMESPACE}/{suite}-{task.replace('+', '.')}-v0"


def _gym_entry(suite: str, task: str, embodiment_id: int = 0, **kw):
    return make_env(suite, task, embodiment_id, **kw)


def register_gym_envs() -> None:
    """Registers ``dreamer_peac/<suite>-<task>-v0`` for every suite and task (idempotent)."""
    import gymnasium
    for spec in SUITES.values():
        for task in spec.tasks:
            env_id = gym_id(spec.name, task)
            if env_id in gymnasium.registry:
                continue
            gymnasium.register(id=env_id, entry_point="envs:_gym_entry",
                               kwargs={"suite": spec.name, "task": task},
                               disable_env_checker=False)


register_gym_envs()
