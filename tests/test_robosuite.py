"""robosuite suites (envs/robosuite_env.py): every (task, arm) pair, frames, projector, seeding, errors.

Kept short (robosuite renders ~10-20 frames/s per core here): a handful of steps per pair.
"""
import gc

import gymnasium as gym
import numpy as np
import pytest

from envs import get_suite, make_env
from envs.actions import ActionProjector
from envs.registry import EmbodimentSpec

pytest.importorskip("robosuite")      # the robosuite extra (absent on a bare GPU node: setup.sh --offline)
rse = pytest.importorskip("envs.robosuite_env")

SUITES = {"robosuite_door": "door", "robosuite_lift": "lift", "robosuite_peg_in_hole": "peg_in_hole"}
ARMS = ["Panda", "IIWA", "Kinova3", "Jaco"]
NATIVE_DIMS = {"door": 7, "lift": 7, "peg_in_hole": 12}   # OSC_POSE 6 + gripper 1; no grippers


def _subtree_geoms(model, root):
    out = []
    for g in range(model.ngeom):
        b = model.geom_bodyid[g]
        while b not in (0, root):
            b = model.body_parentid[b]
        if b == root and model.geom_rgba[g, 3] > 0:
            out.append(g)
    return out


def _paint_arm_and_support(env):
    """Paints the first arm green and what it stands on (its mount, the table) blue, unlit colours."""
    import mujoco
    rs = env.unwrapped_robosuite
    model = rs.sim.model._model
    base = model.body(rs.robots[0].robot_model.root_body).id
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(model.nbody)]
    roots = [b for b in range(model.nbody)
             if (model.body_parentid[b] == base and "mount" in names[b]) or names[b] == "table"]
    support = sorted({g for b in roots for g in _subtree_geoms(model, b)})
    arm = [g for g in _subtree_geoms(model, base) if g not in support]
    assert arm and support
    model.geom_rgba[arm] = [0.0, 1.0, 0.0, 1.0]
    model.geom_matid[arm] = -1
    model.geom_rgba[support] = [0.0, 0.0, 1.0, 1.0]
    model.geom_matid[support] = -1


def _rows_of(img_chw, channel):
    x = img_chw.transpose(1, 2, 0).astype(int)
    others = [c for c in range(3) if c != channel]
    mask = ((x[..., channel] > 100) & (x[..., others[0]] < x[..., channel] - 60)
            & (x[..., others[1]] < x[..., channel] - 60))
    return np.nonzero(mask)[0]


def _check_frame(img, size=64):
    assert img.shape == (3, size, size) and img.dtype == np.uint8
    assert not rse.is_blank_frame(img), rse.frame_stats(img)
    assert not rse.is_noise_frame(img), rse.frame_stats(img)


# ---------------------------------------------------------------------------------------------
# every (task, arm) pair
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("suite", list(SUITES))
@pytest.mark.parametrize("eid", range(4))
def test_pair_loads_frames_upright_projector(suite, eid):
    task = SUITES[suite]
    spec = get_suite(suite)
    env = make_env(suite, task, eid, seed=eid, action_repeat=1, episode_frames=50)
    try:
        rs = env.unwrapped_robosuite
        # embodiment and robots
        assert env.robot == ARMS[eid] and spec.embodiment(eid).name == ARMS[eid]
        assert [r.name for r in rs.robots] == [ARMS[eid]] * (2 if task == "peg_in_hole" else 1)
        # spaces
        assert isinstance(env.observation_space, gym.spaces.Dict)
        assert env.observation_space["image"] == gym.spaces.Box(0, 255, (3, 64, 64), np.uint8)
        assert env.observation_space["embodiment_id"].dtype == np.int64
        assert "state" not in env.observation_space.spaces
        assert env.action_space == gym.spaces.Box(-1.0, 1.0, (spec.action_dim,), np.float32)
        # projector: unified -> this arm's action size (and back by zero padding)
        assert env.native_action_dim == rs.action_dim == NATIVE_DIMS[task]
        assert (env.projector.native_dim, env.projector.unified_dim) == (rs.action_dim,
                                                                         spec.action_dim)

        # frames over a few resets: non-blank, not noise, and flipped from MuJoCo's bottom-up frame
        for k in range(3):
            obs, info = env.reset(seed=100 + k)
            assert env.observation_space.contains(obs)
            assert int(obs["embodiment_id"]) == eid
            assert info["embodiment_id"] == eid and info["embodiment_name"] == ARMS[eid]
            assert info["split"] == ("train" if eid < 3 else "unseen")
            _check_frame(obs["image"])
            raw = env.render_raw()
            assert np.array_equal(obs["image"], raw[::-1].transpose(2, 0, 1))
            assert not np.array_equal(raw[::-1], raw)
        if task in ("lift", "door"):
            # the table (lift) / the lit floor (door) fill the bottom of an upright frame
            img = obs["image"].astype(np.float32)
            assert img[:, -16:].mean() > img[:, :16].mean() + 15

        # semantic up/down: the arm stands on its mount / behind the table, so in an upright frame
        # the arm is above (smaller rows than) what supports it; a flipped frame has it below
        _paint_arm_and_support(env)
        sent = []
        step = rs.step
        rs.step = lambda a: (sent.append(np.array(a)), step(a))[1]
        obs, r, term, trunc, info = env.step(np.zeros(spec.action_dim, np.float32))
        arm, support = _rows_of(obs["image"], 1), _rows_of(obs["image"], 2)
        assert arm.size >= 30 and support.size >= 100, (arm.size, support.size)
        assert arm.mean() + 8 < support.mean(), (arm.mean(), support.mean())
        # actions reach the arm(s): OSC delta z = -1 (-5 cm per step) lowers every end effector
        eef_z = lambda: [rs.sim.data.site_xpos[rb.eef_site_id["right"]][2] for rb in rs.robots]
        z0 = eef_z()
        down = np.zeros(spec.action_dim, np.float32)
        down[2] = -1.0                                  # first arm: OSC delta z
        if task == "peg_in_hole":
            down[6 + 2] = -1.0                          # second arm
        for _ in range(3):
            obs, r, term, trunc, info = env.step(down)
        rs.step = step
        assert all(z1 < z - 0.02 for z, z1 in zip(z0, eef_z())), (z0, eef_z())
        _check_frame(obs["image"])
        # what robosuite received is the slice of the unified action
        assert all(a.shape == (NATIVE_DIMS[task],) for a in sent)
        assert np.array_equal(sent[-1], env.projector.to_native(down.astype(np.float64)))
        assert np.isfinite(r) and r >= 0.0 and not term and not trunc
        assert isinstance(info["success"], bool) and info["embodiment_id"] == eid
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------
# projector with two sizes
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("native,unified", [(7, 7), (12, 14), (6, 7)])
def test_projector_sizes(native, unified):
    p = ActionProjector(native, unified)
    a = np.linspace(-1, 1, unified).astype(np.float32)
    n = p.to_native(a)
    assert n.shape == (native,) and np.array_equal(n, a[:native])
    back = p.to_unified(n)
    assert back.shape == (unified,)
    assert np.array_equal(back[:native], n) and not back[native:].any()
    batch = np.tile(a, (5, 1))
    assert p.to_native(batch).shape == (5, native)
    with pytest.raises(ValueError):
        p.to_native(np.zeros(unified + 1))


def test_registry_dims_cover_native_dims():
    for suite, task in SUITES.items():
        spec = get_suite(suite)
        assert spec.action_dim >= NATIVE_DIMS[task]
        assert spec.train_ids == [0, 1, 2] and spec.unseen_ids == [3]
        assert [e.name for e in spec.embodiments] == ARMS


# ---------------------------------------------------------------------------------------------
# episodes, rewards, state, seeding
# ---------------------------------------------------------------------------------------------
def test_horizon_reward_free_and_state():
    env = make_env("robosuite_lift", "lift", 0, seed=0, reward_free=True, obs_state=True,
                   action_repeat=2, episode_frames=6)
    try:
        assert env.max_episode_steps == 3
        assert env.observation_space["state"].shape == (29,)
        assert env.observation_space["state"].dtype == np.float32
        obs, info = env.reset(seed=0)
        assert obs["state"].dtype == np.float32 and obs["state"].shape == (29,)
        assert env.unwrapped_robosuite.reward(None) == 0.0     # the task reward is never computed
        truncs = []
        for _ in range(3):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert r == 0.0 and not term
            assert "success" not in info and "reward" not in info
            assert set(info) >= {"embodiment_id", "embodiment_name"}
            truncs.append(trunc)
        assert truncs == [False, False, True]
        assert env.unwrapped_robosuite.timestep == 6            # 3 agent steps x action repeat 2
        with pytest.raises(RuntimeError):
            env.step(env.action_space.sample())
        with pytest.raises(ValueError):
            env.reset()
            env.step(np.zeros(8))
    finally:
        env.close()


def test_horizon_kwarg_and_shaped_reward():
    env = make_env("robosuite_lift", "lift", 2, seed=0, action_repeat=1, horizon=4)
    try:
        assert env.max_episode_steps == 4 and env.episode_frames == 4
        env.reset(seed=0)
        rewards = [env.step(np.zeros(7, np.float32))[1] for _ in range(4)]
        assert all(r > 0.0 for r in rewards)        # shaped: the reaching term is always positive
    finally:
        env.close()


def _rollout(seed, n=4):
    env = make_env("robosuite_door", "door", 1, seed=seed, obs_state=True, action_repeat=1,
                   episode_frames=50)
    try:
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        imgs, states, rewards = [obs["image"]], [obs["state"]], []
        for _ in range(n):
            obs, r, *_ = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
            imgs.append(obs["image"])
            states.append(obs["state"])
            rewards.append(r)
        again, _ = env.reset(seed=seed)
        other, _ = env.reset(seed=seed + 1)
        return np.stack(imgs), np.stack(states), rewards, again, other
    finally:
        env.close()


def test_seeded_reproducibility():
    a, b = _rollout(7), _rollout(7)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]
    # reset(seed=s) on the same env reproduces the initial state; another seed does not
    assert np.array_equal(a[3]["image"], a[0][0]) and np.array_equal(a[3]["state"], a[1][0])
    assert not np.array_equal(a[4]["state"], a[1][0])


def test_two_envs_in_one_process_and_close():
    """Each env renders into its own GL context; closing (and collecting) one spares the other."""
    keep = make_env("robosuite_lift", "lift", 3, seed=0)
    try:
        keep.reset(seed=0)
        for k in range(2):
            other = make_env("robosuite_door", "door", k, seed=k)
            other.reset(seed=k)
            _check_frame(keep.step(keep.action_space.sample())[0]["image"])
            _check_frame(other.step(other.action_space.sample())[0]["image"])
            other.close() if k == 0 else None
            del other
            gc.collect()
            for _ in range(2):
                _check_frame(keep.step(keep.action_space.sample())[0]["image"])
        _check_frame(keep.reset()[0]["image"])
    finally:
        keep.close()


def test_image_out_buffer():
    env = make_env("robosuite_lift", "lift", 0, seed=0, image_size=32)
    try:
        buf = np.zeros((3, 32, 32), np.uint8)
        env.image_out = buf
        obs, _ = env.reset(seed=0)
        assert obs["image"] is buf and buf.any()
        assert env.render().shape == (32, 32, 3)
    finally:
        env.close()


def test_fast_render_looks_the_same():
    frames = []
    for fast in (False, True):
        env = make_env("robosuite_door", "door", 0, seed=0, fast_render=fast)
        try:
            obs, _ = env.reset(seed=0)
            _check_frame(obs["image"])
            frames.append(obs["image"].astype(np.int16))
        finally:
            env.close()
    diff = np.abs(frames[0] - frames[1]).mean()
    assert 0.0 < diff < 12.0, diff      # no reflections / anti-aliasing, same scene


# ---------------------------------------------------------------------------------------------
# noise detector
# ---------------------------------------------------------------------------------------------
def test_noise_detector_on_synthetic_garbage():
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    assert rse.is_noise_frame(noise) and rse.is_noise_frame(noise.transpose(2, 0, 1))
    assert noise.std() > 0          # a std check would pass it
    # a mostly black frame crossed by a few rows of noise (the other kind seen on llvmpipe)
    streaks = np.zeros((64, 64, 3), np.uint8)
    for r in (3, 20, 41, 42, 58):
        streaks[r] = rng.integers(0, 256, (64, 3))
    assert rse.is_noise_frame(streaks)
    # a smooth, real-looking frame is not noise, a constant one is blank
    yy, xx = np.mgrid[0:64, 0:64]
    smooth = np.stack([yy * 3, xx * 3, (yy + xx)], -1).astype(np.uint8)
    assert not rse.is_noise_frame(smooth) and not rse.is_blank_frame(smooth)
    assert rse.is_blank_frame(np.full((64, 64, 3), 128, np.uint8))
    # a real frame with a band of noise over a quarter of its rows
    band = smooth.copy()
    band[10:26] = rng.integers(0, 256, (16, 64, 3))
    assert rse.is_noise_frame(band)


# ---------------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------------
def test_errors_are_clear():
    with pytest.raises(ValueError, match="valid tasks"):
        make_env("robosuite_lift", "door", 0)
    with pytest.raises(ValueError, match="valid ids"):
        make_env("robosuite_door", "door", 4)
    with pytest.raises(ValueError, match="valid suites"):
        make_env("robosuite_drawer", "drawer", 0)
    bogus = EmbodimentSpec(id=0, name="Robbie", params={}, train=True, action_dim=7,
                           robot="Robbie")
    with pytest.raises(ValueError, match="unknown robot arm 'Robbie'.*Panda"):
        rse.make_robosuite_env(get_suite("robosuite_lift"), bogus, "lift")
    with pytest.raises(ValueError, match="multiple of action_repeat"):
        make_env("robosuite_lift", "lift", 0, action_repeat=2, episode_frames=5)
