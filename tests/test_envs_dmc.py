"""DMC embodiment envs: spaces, frames, scaled model arrays, determinism, reward-free mode."""
import gymnasium as gym
import numpy as np
import pytest

import envs
from envs import get_suite, make_env

SHORT = dict(episode_frames=8)   # 4 agent steps


def _rollout(env, seed, actions, key="image"):
    obs, _ = env.reset(seed=seed)
    frames, qpos = [obs[key]], [env.physics.data.qpos.copy()]
    for a in actions:
        obs, *_ = env.step(a)
        frames.append(obs[key])
        qpos.append(env.physics.data.qpos.copy())
    return (np.stack(frames), np.stack(qpos)) if key == "image" else np.stack(qpos)


@pytest.mark.parametrize("suite,camera,act_dim", [("walker_mass", 0, 6), ("quadruped_mass", 2, 12)])
def test_spaces_frames_and_info(suite, camera, act_dim):
    spec = get_suite(suite)
    eid = spec.unseen_ids[0]
    env = make_env(suite, "stand", eid, **SHORT)
    assert env.camera_id == camera
    assert env.action_space == gym.spaces.Box(-1, 1, (act_dim,), np.float32)
    assert env.observation_space["image"] == gym.spaces.Box(0, 255, (3, 64, 64), np.uint8)
    assert env.observation_space["embodiment_id"].shape == ()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(4):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        img = obs["image"]
        assert img.shape == (3, 64, 64) and img.dtype == np.uint8 and img.flags.c_contiguous
        assert img.std() > 5 and len(np.unique(img)) > 20          # not blank
        assert obs["embodiment_id"].dtype == np.int64 and int(obs["embodiment_id"]) == eid
        assert info["embodiment_id"] == eid and info["split"] == "unseen"
        assert info["embodiment_scale"] == spec.embodiment(eid).scale
        assert info["embodiment_name"] == spec.embodiment(eid).name
        assert isinstance(r, float) and not term
    assert trunc                                                    # 8 frames / repeat 2 = 4 steps
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())
    env.close()


def test_gymnasium_checker_and_registration():
    from gymnasium.utils.env_checker import check_env
    env = make_env("walker_mass", "walk", 3, **SHORT)
    check_env(env, skip_render_check=True)
    env.close()
    assert envs.gym_id("walker_mass", "walk") in gym.registry
    for name in envs.list_suites():
        for task in get_suite(name).tasks:
            assert envs.gym_id(name, task) in gym.registry
    e = gym.make("dreamer_peac/quadruped_damping-jump-v0", embodiment_id=6, reward_free=True,
                 **SHORT)
    obs, info = e.reset(seed=0)
    assert info["embodiment_id"] == 6 and info["embodiment_scale"] == 0.8
    e.close()


@pytest.mark.parametrize("suite,array", [("walker_mass", "body_mass"),
                                         ("quadruped_mass", "body_mass"),
                                         ("quadruped_damping", "dof_damping")])
def test_scaled_arrays_persist_across_resets(suite, array):
    spec = get_suite(suite)
    base_id = next(e.id for e in spec.embodiments if e.scale == 1.0)
    base_env = make_env(suite, "stand", base_id)
    base = getattr(base_env.physics.model, array).copy()
    base_inertia = base_env.physics.model.body_inertia.copy()
    base_env.close()
    assert np.count_nonzero(base) >= 5
    for eid in (spec.train_ids[0], spec.unseen_ids[-1]):
        env = make_env(suite, "stand", eid, pixels=False, obs_state=True, **SHORT)
        scale = spec.embodiment(eid).scale
        for _ in range(3):
            np.testing.assert_allclose(getattr(env.physics.model, array), base * scale, rtol=1e-12)
            np.testing.assert_array_equal(env.physics.model.body_inertia, base_inertia)
            with env.physics.reset_context():       # a reset without rendering (cheap)
                env._task.initialize(env.physics, np.random.RandomState(0))
        env.reset(seed=1)
        env.step(np.zeros(env.action_space.shape))
        np.testing.assert_allclose(getattr(env.physics.model, array), base * scale, rtol=1e-12)
        env.close()


def test_embodiments_change_dynamics_same_one_is_deterministic():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (6, 6)).astype(np.float32)
    kw = dict(episode_frames=40)
    a1 = make_env("walker_mass", "walk", 0, **kw)
    a2 = make_env("walker_mass", "walk", 0, **kw)
    b = make_env("walker_mass", "walk", 4, **kw)
    fa1, qa1 = _rollout(a1, 7, actions)
    fa2, qa2 = _rollout(a2, 7, actions)
    fb, qb = _rollout(b, 7, actions)
    np.testing.assert_array_equal(qa1, qa2)
    np.testing.assert_array_equal(fa1, fa2)
    np.testing.assert_array_equal(qa1[0], qb[0])        # same seed: same initial state
    assert np.abs(qa1[-1] - qb[-1]).max() > 1e-3         # different masses: different trajectories
    # resetting with the same seed reproduces the episode on the same env
    fa3, qa3 = _rollout(a1, 7, actions)
    np.testing.assert_array_equal(qa1, qa3)
    for e in (a1, a2, b):
        e.close()


def test_damping_changes_dynamics():
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (4, 12)).astype(np.float32)
    kw = dict(episode_frames=40, pixels=False, obs_state=True)
    low = make_env("quadruped_damping", "walk", 0, **kw)    # l = 0.2
    high = make_env("quadruped_damping", "walk", 4, **kw)   # l = 1.8
    ql = _rollout(low, 3, actions, key="state")
    qh = _rollout(high, 3, actions, key="state")
    np.testing.assert_array_equal(ql[0], qh[0])
    assert np.abs(ql[-1] - qh[-1]).max() > 1e-3
    low.close(), high.close()


def test_reward_free_never_computes_the_task_reward(monkeypatch):
    import dataclasses
    from envs import tasks

    def boom(physics):
        raise AssertionError("task reward computed")

    key = ("walker", "run")
    monkeypatch.setitem(tasks.TASKS, key, dataclasses.replace(tasks.TASKS[key], reward=boom))
    env = make_env("walker_mass", "run", 1, reward_free=True, **SHORT)
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert r == 0.0
        assert not any("reward" in k for k in info)
    env.close()
    # the same env with rewards does call the task reward
    env = make_env("walker_mass", "run", 1, **SHORT)
    env.reset(seed=0)
    with pytest.raises(AssertionError, match="task reward computed"):
        env.step(env.action_space.sample())
    env.close()


def test_rewarded_env_gives_rewards():
    env = make_env("walker_mass", "stand", 1, **SHORT)
    env.reset(seed=0)
    _, r, *_ = env.step(env.action_space.sample())
    assert 0.0 < r <= 2.0                                    # two repeats, each in [0, 1]
    env.close()


def test_state_and_scale_observations_and_action_repeat():
    env = make_env("quadruped_mass", "stand", 5, obs_state=True, obs_scale=True, action_repeat=4,
                   episode_frames=8)
    assert env.observation_space["state"].shape == (78,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["embodiment_scale"] == np.float32(1.2)
    t0 = env.physics.data.time
    _, _, _, trunc, _ = env.step(np.zeros(12))
    assert env.physics.data.time == pytest.approx(t0 + 4 * 0.02)   # 4 control steps of 20 ms
    assert not trunc
    assert env.step(np.zeros(12))[3]                               # 8 frames / 4 = 2 agent steps
    env.close()
    w = make_env("walker_mass", "stand", 0, obs_state=True, **SHORT)
    assert w.observation_space["state"].shape == (24,)
    w.close()


def test_actions_are_clipped_and_validated():
    env = make_env("walker_mass", "stand", 0, **SHORT)
    env.reset(seed=0)
    env.step(np.full(6, 5.0))
    np.testing.assert_array_equal(env.physics.data.ctrl, np.ones(6))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(np.zeros(5))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full(6, np.nan))
    env.close()


def test_shadowsize_option():
    env = make_env("walker_mass", "stand", 0, shadowsize=512, **SHORT)
    assert env.physics.model.vis.quality.shadowsize == 512
    obs, _ = env.reset(seed=0)
    assert obs["image"].std() > 5
    env.close()
    env = make_env("walker_mass", "stand", 0, **SHORT)
    assert env.physics.model.vis.quality.shadowsize == 2048        # the model's own
    env.close()


def test_state_only_mode_renders_nothing():
    env = make_env("walker_mass", "walk", 2, obs_state=True, pixels=False, **SHORT)
    assert "image" not in env.observation_space.spaces
    obs, _ = env.reset(seed=0)
    obs, r, *_ = env.step(np.zeros(6))
    assert set(obs) == {"state", "embodiment_id"} and obs["state"].dtype == np.float32
    assert env._camera is None                                   # no GL context was made
    env.close()
    with pytest.raises(ValueError, match="obs_state=True"):
        make_env("walker_mass", "walk", 2, pixels=False)


@pytest.mark.parametrize("suite", ["quadruped_mass", "walker_mass", "cheetah_torso_length",
                                   "walker_humanoid"])
def test_unit_actions_reach_the_ends_of_each_ctrlrange(suite):
    """URLB / official: [-1, 1] maps linearly onto each actuator's ctrlrange (issue 9, item 11)."""
    spec = get_suite(suite)
    eid = spec.all_ids[-1]
    env = make_env(suite, spec.pretrain_task, eid, pixels=False, obs_state=True, episode_frames=8)
    lo, hi = env.physics.model.actuator_ctrlrange.T
    if suite == "quadruped_mass":      # the quadruped's ranges are not all [-1, 1]
        assert {(a, b) for a, b in zip(lo.round(3), hi.round(3))} == \
            {(-1.0, 1.0), (-1.0, 1.1), (-0.8, 0.8)}
    env.reset(seed=0)
    n = env.projector.native_dim
    for value, target in ((1.0, hi), (-1.0, lo), (0.0, (lo + hi) / 2)):
        env.step(np.full(env.action_space.shape, value, np.float32))
        np.testing.assert_allclose(env.physics.data.ctrl, target, atol=1e-12)
    a = np.random.default_rng(0).uniform(-1, 1, env.action_space.shape)
    env.step(a)
    np.testing.assert_allclose(env.physics.data.ctrl, lo + (a[:n] + 1) * (hi - lo) / 2, atol=1e-12)
    env.close()
