"""walker_cheetah / walker_humanoid: pair tasks, one action space, one observation shape."""
import gymnasium as gym
import numpy as np
import pytest

import envs
from envs import get_suite, make_env, tasks

FAST = dict(episode_frames=8, action_repeat=1)
REWARD = {("walker", "stand"): tasks.walker_stand_reward, ("walker", "walk"): tasks.walker_walk_reward,
          ("walker", "run"): tasks.walker_run_reward, ("walker", "flip"): tasks.walker_flip_reward,
          ("cheetah", "run"): tasks.cheetah_run_reward, ("cheetah", "flip"): tasks.cheetah_flip_reward,
          ("humanoid", "stand"): tasks.humanoid_stand_reward,
          ("humanoid", "walk"): tasks.humanoid_walk_reward,
          ("humanoid", "run"): tasks.humanoid_run_reward}


def test_registry_is_the_papers_set():
    wc = get_suite("walker_cheetah")
    assert wc.tasks == ("walker_stand+cheetah_run", "walker_run+cheetah_run",
                        "walker_flip+cheetah_run", "walker_flip+cheetah_flip")
    assert [(e.robot, e.params["mass"]) for e in wc.embodiments if e.train] == \
        [("walker", 0.4), ("walker", 1.6), ("cheetah", 0.4), ("cheetah", 1.6)]
    assert wc.robots == ["walker", "cheetah"] and wc.action_dim == 6 and wc.num_train == 4
    wh = get_suite("walker_humanoid")
    assert len(wh.tasks) == 9 and wh.tasks[1] == "walker_stand+humanoid_walk"
    assert [e.robot for e in wh.embodiments] == ["walker", "humanoid"] and wh.unseen_ids == []
    assert [e.action_dim for e in wh.embodiments] == [6, 21] and wh.action_dim == 21
    assert wh.task_for(0, "walker_run+humanoid_stand") == "run"
    assert wh.task_for(1, "walker_run+humanoid_stand") == "stand"
    for s in (wc, wh):
        assert s.pretrain_task == s.tasks[0]
        for t in s.tasks:
            assert envs.gym_id(s.name, t) in gym.registry
    e = gym.make("dreamer_peac/walker_humanoid-walker_run.humanoid_walk-v0", embodiment_id=1,
                 episode_frames=8)
    _, info = e.reset(seed=0)
    assert info["robot"] == "humanoid" and info["robot_task"] == "walk"
    e.close()


@pytest.mark.parametrize("task,pattern", [
    ("walker_stand+quadruped_run", r"'quadruped_run' names no robot.*robots: \['walker', 'cheetah'\]"),
    ("walker_stand", r"must name every robot.*order \['walker', 'cheetah'\]"),
    ("cheetah_run+walker_stand", r"must name every robot.*e\.g\. 'walker_stand\+cheetah_run'"),
    ("walker_jump+cheetah_run", r"unknown walker task 'jump'.*\['stand', 'walk', 'run', 'flip'\]"),
    ("walker_stand+cheetah_stand", r"unknown cheetah task 'stand'.*'run_backward'"),
    ("walker_stand+walker_run", r"twice"),
    ("stand", r"'stand' names no robot.*paper pairs"),
])
def test_bad_pair_tasks_name_the_choices(task, pattern):
    with pytest.raises(ValueError, match=pattern):
        make_env("walker_cheetah", task, 0)


def test_any_valid_pair_is_accepted():
    s = get_suite("walker_cheetah")
    assert s.check_task("walker_walk+cheetah_run_backward") == "walker_walk+cheetah_run_backward"
    assert s.split_task("walker_walk+cheetah_flip_backward") == {"walker": "walk",
                                                                 "cheetah": "flip_backward"}


def test_wrong_action_size_names_the_unified_size():
    env = make_env("walker_humanoid", "walker_stand+humanoid_stand", 0, **FAST)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(21,\), got \(6,\)"):
        env.step(np.zeros(6))
    env.close()


def test_padded_dims_do_not_reach_the_smaller_robot():
    env = make_env("walker_humanoid", "walker_walk+humanoid_walk", 0, obs_state=True, **FAST)
    assert env.action_space.shape == (21,) and env.projector.native_dim == 6
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (4, 21))
    runs = []
    for fill in (None, 1.0, -1.0):
        env.reset(seed=1)
        rewards, states = [], []
        for a in acts:
            a = a.copy()
            if fill is not None:
                a[6:] = fill                          # only the unused dims differ
            obs, r, *_ = env.step(a)
            rewards.append(r)
            states.append(obs["state"])
        runs.append((np.array(rewards), np.stack(states), env.physics.data.ctrl.copy()))
    for rewards, states, ctrl in runs[1:]:
        np.testing.assert_array_equal(rewards, runs[0][0])
        np.testing.assert_array_equal(states, runs[0][1])
        np.testing.assert_array_equal(ctrl, runs[0][2])
    assert runs[0][2].shape == (6,)
    env.close()


@pytest.mark.parametrize("suite,task", [("walker_cheetah", "walker_flip+cheetah_run"),
                                        ("walker_humanoid", "walker_run+humanoid_walk")])
def test_each_robot_gets_its_own_task_reward_and_one_obs_shape(suite, task):
    spec = get_suite(suite)
    parts = spec.split_task(task)
    shapes = set()
    rng = np.random.default_rng(0)
    for eid in spec.all_ids:
        env = make_env(suite, task, eid, obs_state=True, **FAST)
        robot = spec.robot_of(eid)
        assert env.robot == robot and env.robot_task == parts[robot]
        obs, info = env.reset(seed=0)
        assert info["robot"] == robot and info["robot_task"] == parts[robot]
        for _ in range(2):
            obs, r, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            assert r == pytest.approx(REWARD[(robot, parts[robot])](env.physics), abs=1e-12)
        shapes.add((obs["image"].shape, obs["state"].shape, env.action_space.shape))
        assert obs["image"].std() > 5                         # a frame, not a blank
        env.close()
    assert len(shapes) == 1                                   # one shape for every embodiment


def test_reward_free_mixed_env_computes_no_reward():
    env = make_env("walker_humanoid", "walker_stand+humanoid_stand", 1, reward_free=True, **FAST)
    env.reset(seed=0)
    _, r, *_ = env.step(np.zeros(21))
    assert r == 0.0 and env._reward_fn is None
    env.close()


@pytest.mark.parametrize("suite,eid", [("walker_humanoid", 1), ("walker_humanoid", 0),
                                       ("cheetah_torso_length", 4), ("walker_length", 4)])
def test_each_robot_is_whole_in_its_64x64_frame(suite, eid):
    """Every body geom of the robot projects inside its camera's 64x64 frame (at reset and while
    moving), so the robot is framed whole; the demo strip (``dreamer-peac env-demo``) shows it."""
    spec = get_suite(suite)
    env = make_env(suite, spec.pretrain_task, eid, action_repeat=5, episode_frames=100)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    m = env.physics.model
    body_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]      # not the floor
    for step in range(8):
        cam = env._camera                                   # created by the first render
        xyz1 = np.concatenate([env.physics.data.geom_xpos[body_geoms],
                               np.ones((len(body_geoms), 1))], axis=1)
        uvw = xyz1 @ cam.matrix.T
        assert (uvw[:, 2] < 0).all() or (uvw[:, 2] > 0).all()       # all in front of the camera
        uv = uvw[:, :2] / uvw[:, 2:]                        # pixel coordinates of the geom centres
        assert (uv >= 2).all() and (uv < 62).all(), f"step {step}: geoms leave the frame: {uv}"
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
    env.close()
