"""What every env of this package provides (DMC, robosuite, A1): one embodiment of one suite, one task.

:class:`EmbodimentEnv` is the common frame of ``envs.dmc.DMCEnv``, ``envs.robosuite_env.RobosuiteEnv``
and ``envs.a1.A1Env`` (docs/contracts.md, envs/). It says once what they all share:

* attributes: ``suite`` (SuiteSpec), ``embodiment`` (EmbodimentSpec), ``task_name``, ``reward_free``,
  ``render_mode``, ``render_backend``, ``projector`` (:class:`envs.actions.ActionProjector`, native
  actuators -> the suite's unified action size A), ``image_out`` (an optional caller-owned (3, S, S)
  uint8 buffer, e.g. the vector env's shared memory, that every frame is copied into);
* read-only counters: ``action_repeat`` (frames per agent step), ``episode_frames``,
  ``max_episode_steps`` = episode_frames // action_repeat, ``elapsed_steps`` (agent steps this episode);
* spaces: ``action_space`` Box(-1, 1, (A,), float32); ``observation_space`` a Dict (gymnasium keeps
  its keys sorted) of ``image`` Box(0, 255, (3, S, S), uint8) (when the env renders), ``embodiment_id``
  Box int64 shape () in [0, num_embodiments - 1], ``state`` float32 (D,) (with ``obs_state``) and the
  env's own extras;
* ``info``: a fresh dict at every reset and step with ``embodiment_id``, ``embodiment_name``,
  ``embodiment_scale``, ``embodiment_params``, ``split``, then the env's own keys (robot, ...);
* ``render()``: the last observed frame as (H, W, 3) uint8 (None before the first one);
* ``step`` preconditions: ``reset()`` first (and again once the episode has ended); the action has
  shape (A,) and finite values (then it is clipped to [-1, 1] by the env).

A subclass calls :meth:`_setup` early in ``__init__``, :meth:`_build_spaces` once it knows its native
action size and state size, and uses :meth:`_start_episode` / :meth:`_checked_action` /
:meth:`_end_step` / :meth:`_keep_frame` in ``reset`` / ``step`` / its observation.
Nothing here imports dm_control, robosuite or mujoco (nor anything of dreamer_peac).
"""
from __future__ import annotations

from typing import Dict, Optional

import gymnasium as gym
import numpy as np

from envs.actions import ActionProjector
from envs.registry import EmbodimentSpec, SuiteSpec


def check_int(name: str, value, minimum: int) -> int:
    """``value`` as an int >= ``minimum`` (bools are refused), else a ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def check_frames(action_repeat: int, episode_frames: int) -> None:
    """An episode must be a whole number (>= 1) of agent steps of ``action_repeat`` frames."""
    if episode_frames < action_repeat or episode_frames % action_repeat:
        raise ValueError(f"episode_frames must be a positive multiple of action_repeat="
                         f"{action_repeat}, got {episode_frames!r}")


class EmbodimentEnv(gym.Env):
    """The common frame of the package's envs (module doc). Not an env by itself."""

    metadata = {"render_modes": ["rgb_array"]}
    # how step() names the end of an episode in its "call reset()" error
    _ENDED = "after the episode ended (truncated=True)"

    def _setup(self, suite: SuiteSpec, embodiment: EmbodimentSpec, task: str, reward_free: bool,
               render_mode: Optional[str], render_backend: Optional[str], action_repeat: int,
               episode_frames: int) -> None:
        """The attributes every env has; the episode counters start 'reset needed'."""
        self.suite, self.embodiment, self.task_name = suite, embodiment, task
        self.reward_free = bool(reward_free)
        self.render_mode = render_mode
        self.render_backend = render_backend
        self._action_repeat = int(action_repeat)
        self._episode_frames = int(episode_frames)
        self._max_steps = int(episode_frames) // int(action_repeat)
        self._elapsed = 0
        self._needs_reset = True
        self.image_out: Optional[np.ndarray] = None   # optional caller buffer (3,H,W) uint8
        self._last_image: Optional[np.ndarray] = None

    def _build_spaces(self, native_action_dim: int, image_size: Optional[int],
                      state_dim: Optional[int], **extra: gym.Space) -> None:
        """projector, action_space and observation_space (image if image_size, embodiment_id, state if
        state_dim, and ``extra``)."""
        spec = self.suite
        self.projector = ActionProjector(native_action_dim, spec.action_dim)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (spec.action_dim,), np.float32)
        spaces: Dict[str, gym.Space] = {}
        if image_size is not None:
            spaces["image"] = gym.spaces.Box(0, 255, (3, image_size, image_size), np.uint8)
        spaces["embodiment_id"] = gym.spaces.Box(0, spec.num_embodiments - 1, (), np.int64)
        if state_dim is not None:
            spaces["state"] = gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
        spaces.update(extra)
        self.observation_space = gym.spaces.Dict(spaces)

    def _set_info(self, **extra) -> None:
        """The embodiment's info entries (module doc), then the env's own ``extra`` keys."""
        emb = self.embodiment
        self._info = {"embodiment_id": emb.id, "embodiment_name": emb.name,
                      "embodiment_scale": emb.scale, "embodiment_params": dict(emb.params),
                      "split": emb.split, **extra}

    # ------------------------------------------------------------------------------------------
    @property
    def elapsed_steps(self) -> int:
        return self._elapsed

    @property
    def max_episode_steps(self) -> int:
        return self._max_steps

    @property
    def episode_frames(self) -> int:
        return self._episode_frames

    @property
    def action_repeat(self) -> int:
        return self._action_repeat

    # ------------------------------------------------------------------------------------------
    def _new_info(self) -> dict:
        """A fresh info dict (nothing shared between calls)."""
        info = dict(self._info)
        info["embodiment_params"] = dict(self.embodiment.params)
        return info

    def _embodiment_obs(self) -> np.ndarray:
        return np.array(self.embodiment.id, np.int64)

    def _keep_frame(self, chw: np.ndarray) -> np.ndarray:
        """A (3, H, W) view as the observed frame: copied into ``image_out`` if set, else a contiguous
        array; remembered for :meth:`render`."""
        if self.image_out is not None:
            np.copyto(self.image_out, chw)
            image = self.image_out
        else:
            image = np.ascontiguousarray(chw)
        self._last_image = image
        return image

    def _start_episode(self) -> None:
        self._elapsed = 0
        self._needs_reset = False

    def _checked_action(self, action) -> np.ndarray:
        """The action as float64 (A,), after the step preconditions (module doc)."""
        if self._needs_reset:
            raise RuntimeError(f"step() called before reset() or {self._ENDED}; call reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.projector.unified_dim,):
            raise ValueError(f"action must have shape ({self.projector.unified_dim},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has non-finite values: {a}")
        return a

    def _end_step(self, terminated: bool = False) -> bool:
        """Counts the agent step; returns ``truncated`` (the step limit, unless ``terminated``)."""
        self._elapsed += 1
        truncated = (not terminated) and self._elapsed >= self._max_steps
        self._needs_reset = terminated or truncated
        return truncated

    def render(self):
        """The last observed frame as (H, W, 3) uint8."""
        if self._last_image is None:
            return None
        return self._last_image.transpose(1, 2, 0)


class ClosesOnDelete:
    """Mixin for an env that holds GL / simulator resources: ``close()`` when garbage-collected (best
    effort: an error there, e.g. at interpreter shutdown, is dropped)."""

    def __del__(self):
        try:
            self.close()
        except Exception:   # noqa: BLE001 (interpreter shutdown)
            pass
