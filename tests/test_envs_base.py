"""envs/base.py EmbodimentEnv: the common frame of the package's envs, on a stand-in env (no simulator).

Catches: an info dict shared between calls (a caller's edit leaking into the next step), the step limit
off by one, a terminated step also reported truncated, steps allowed after the end, the caller's
image_out buffer not filled, and an env class that stops using the frame (or says a piece of it again)."""
import gymnasium as gym
import numpy as np
import pytest

from envs.base import EmbodimentEnv, check_frames, check_int
from envs.registry import get_suite


class Stub(EmbodimentEnv):
    """One int counter as the 'physics'; a fall when the action's first entry is > 0.9."""

    def __init__(self, episode_frames=6, action_repeat=2, pixels=True):
        spec = get_suite("walker_mass")
        self._setup(spec, spec.embodiment(1), "stand", False, "rgb_array", "stub", action_repeat,
                    episode_frames)
        self._build_spaces(6, 4 if pixels else None, 3,
                           extra=gym.spaces.Box(0.0, 1.0, (), np.float32))
        self._set_info(robot="walker")
        self._pixels = pixels

    def _observe(self):
        obs = {"embodiment_id": self._embodiment_obs()}
        if self._pixels:
            frame = np.full((4, 4, 3), self._elapsed, np.uint8)           # (H, W, 3)
            obs["image"] = self._keep_frame(frame.transpose(2, 0, 1))
        return obs

    def reset(self, *, seed=None, options=None):
        self._start_episode()
        return self._observe(), self._new_info()

    def step(self, action):
        a = self._checked_action(action)
        terminated = bool(a[0] > 0.9)
        truncated = self._end_step(terminated)
        return self._observe(), 0.0, terminated, truncated, self._new_info()


def test_spaces_order_and_counters():
    env = Stub()
    assert sorted(env.observation_space.spaces) == ["embodiment_id", "extra", "image", "state"]
    assert env.observation_space["image"] == gym.spaces.Box(0, 255, (3, 4, 4), np.uint8)
    assert env.observation_space["embodiment_id"].high == env.suite.num_embodiments - 1
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (env.suite.action_dim,), np.float32)
    assert env.projector.unified_dim == env.suite.action_dim
    assert (env.action_repeat, env.episode_frames, env.max_episode_steps) == (2, 6, 3)
    assert sorted(Stub(pixels=False).observation_space.spaces) == ["embodiment_id", "extra", "state"]


def test_step_preconditions_and_episode_end():
    env = Stub()
    zero = np.zeros(env.action_space.shape)
    with pytest.raises(RuntimeError, match=r"before reset\(\) or after the episode ended \(truncated=True\)"):
        env.step(zero)
    env.reset()
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros(env.action_space.shape[0] + 1))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full(env.action_space.shape, np.nan))
    flags = [env.step(zero)[3] for _ in range(3)]
    assert flags == [False, False, True] and env.elapsed_steps == 3
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(zero)
    env.reset()
    fall = zero.copy()
    fall[0] = 1.0
    _, _, terminated, truncated, _ = env.step(fall)
    assert terminated and not truncated
    with pytest.raises(RuntimeError):
        env.step(zero)


def test_info_is_fresh_and_complete():
    env = Stub()
    _, info = env.reset()
    assert info == {"embodiment_id": 1, "embodiment_name": env.embodiment.name,
                    "embodiment_scale": env.embodiment.scale, "embodiment_params": dict(env.embodiment.params),
                    "split": env.embodiment.split, "robot": "walker"}
    info["robot"] = "edited"
    info["embodiment_params"]["mass"] = -1.0
    _, _, _, _, info2 = env.step(np.zeros(env.action_space.shape))
    assert info2["robot"] == "walker" and info2["embodiment_params"] == dict(env.embodiment.params)


def test_frames_go_into_image_out_and_render():
    env = Stub()
    assert env.render() is None
    buf = np.zeros((3, 4, 4), np.uint8)
    env.image_out = buf
    env.reset()
    obs = env.step(np.zeros(env.action_space.shape))[0]
    assert obs["image"] is buf and int(buf.max()) == 1
    assert env.render().shape == (4, 4, 3) and int(env.render().min()) == 1
    env.image_out = None
    obs = env.step(np.zeros(env.action_space.shape))[0]
    assert obs["image"] is not buf and obs["image"].flags["C_CONTIGUOUS"] and int(buf.max()) == 1


def test_checks():
    assert check_int("n", np.int64(3), 1) == 3
    for bad in (0, True, 1.0, "2"):
        with pytest.raises(ValueError, match="n must be an int >= 1"):
            check_int("n", bad, 1)
    check_frames(2, 6)
    for frames in (1, 5):
        with pytest.raises(ValueError, match="positive multiple of action_repeat=2"):
            check_frames(2, frames)


def test_the_three_envs_use_the_frame():
    """Each env inherits the frame and does not define its pieces again (the duplicates this replaced)."""
    from envs.a1 import A1Env
    from envs.dmc import DMCEnv
    from envs.robosuite_env import RobosuiteEnv
    shared = [n for n, v in vars(EmbodimentEnv).items() if callable(v) or isinstance(v, property)]
    shared = [n for n in shared if not n.startswith("__")]
    for cls in (DMCEnv, RobosuiteEnv, A1Env):
        assert issubclass(cls, EmbodimentEnv)
        assert [n for n in shared if n in vars(cls)] == [], cls
