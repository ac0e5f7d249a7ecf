"""A1-disabled (envs/a1.py, envs/a1_tasks.py): failed joints, actions, falls, rewards, obstacles, camera.

Skipped as a whole when the A1 assets (the pybullet==3.2.7 wheel's pybullet_data/a1) are absent.
Physics-only checks build envs with ``pixels=False`` (no GL context), so they are fast.
"""
import math

import numpy as np
import pytest

from envs import a1_tasks as T
from envs import get_suite, make_env
from envs.a1 import assets_available

pytestmark = pytest.mark.skipif(not assets_available(),
                                reason="A1 assets missing: pip install 'pybullet==3.2.7'")

SUITE = "a1_disabled"


def physics_env(eid, task="run", **kw):
    kw.setdefault("pixels", False)
    kw.setdefault("obs_state", True)
    return make_env(SUITE, task, eid, seed=0, **kw)


def trot(t: int) -> np.ndarray:
    """An open-loop trot: diagonal leg pairs (FR+RL, FL+RR) swing thigh and calf in anti-phase."""
    phase = 2 * math.pi * t / 25.0                     # 0.5 s period at 50 Hz
    a = np.zeros(12, np.float32)
    for leg, sign in ((0, 1), (3, 1), (1, -1), (2, -1)):   # FR, RL vs FL, RR
        s = sign * math.sin(phase)
        a[3 * leg + 1] = 0.6 * s                        # thigh
        a[3 * leg + 2] = -0.6 * max(s, 0.0)             # calf lifts the foot in the swing phase
        a[3 * leg + 0] = 0.2 * math.cos(phase)          # hip
    return a


def run_trot(env, steps=60):
    env.reset(seed=0)
    forces, qvel = [], []
    for t in range(steps):
        _, _, term, trunc, _ = env.step(trot(t))
        forces.append(env.data.actuator_force.copy())
        qvel.append(env.data.qvel[6:].copy())
        if term or trunc:
            break
    return np.array(forces), np.array(qvel)


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------
def test_registry_embodiments_and_split():
    s = get_suite(SUITE)
    assert s.kind == "a1" and s.num_train == 12 and s.unseen_ids == [] and s.action_dim == 12
    assert [e.params["failed_joint"] for e in s.embodiments] == list(range(12))
    assert s.embodiment(4).name == "failed_FL_thigh"
    h = get_suite("a1_disabled_heldout")
    assert h.num_train == 9 and len(h.unseen_ids) == 3
    assert [h.embodiment(i).name for i in h.unseen_ids] == ["failed_FL_hip", "failed_RR_thigh",
                                                             "failed_RL_calf"]
    assert sorted(e.params["failed_joint"] for e in h.embodiments) == list(range(12))
    assert all(e.scale is None for e in h.embodiments)    # two params: no single "scale"


# ---------------------------------------------------------------------------------------------
# Failed joints
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("eid", range(12))
def test_failed_actuator_gives_exactly_zero_force_while_moving(eid):
    env = physics_env(eid)
    j = env.failed_joint
    assert j == eid and env.model.actuator(j).name == get_suite(SUITE).embodiment(eid).name[7:]
    forces, qvel = run_trot(env)
    env.close()
    assert len(forces) >= 15                             # steps before the episode ended
    assert np.all(forces[:, j] == 0.0)                  # exactly zero, at every step
    others = np.delete(forces, j, axis=1)
    assert np.all(np.abs(others).max(axis=0) > 1.0)     # every other motor works
    assert np.abs(qvel).max() > 1.0                     # the robot moves (the free joint too)
    assert np.abs(qvel[:, j]).max() > 0.05              # the failed joint is moved by the others


def test_a_healthy_model_has_force_on_every_actuator():
    from envs.a1 import build_spec
    import mujoco
    m = build_spec(None).compile()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.ctrl[:] = d.qpos[7:] + 0.2                        # targets off the current pose
    mujoco.mj_forward(m, d)
    assert np.all(np.abs(d.actuator_force) > 1.0)
    # ctrl = 0 is not a failure: a position actuator drives the joint to 0 at full torque
    d.ctrl[:] = 0.0
    mujoco.mj_forward(m, d)
    assert np.abs(d.actuator_force).max() > 10.0


def test_each_failure_changes_the_trunk_motion():
    from envs.a1 import build_spec   # the healthy robot, as the reference
    import mujoco

    def trunk_path(model):
        d = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, d, 0)
        path = []
        for t in range(50):
            d.ctrl[:] = np.clip(np.array([0.0, 0.9, -1.8] * 4) + 0.5 * trot(t),
                                model.jnt_range[1:, 0], model.jnt_range[1:, 1])
            mujoco.mj_step(model, d, nstep=4)
            path.append(np.concatenate([d.qpos[:7], d.qvel[:6]]))
        return np.array(path)

    healthy = trunk_path(build_spec(None).compile())
    paths = [trunk_path(build_spec(j).compile()) for j in range(12)]
    diffs = [np.abs(p[:, :3] - healthy[:, :3]).max() for p in paths]
    assert sum(d > 0.01 for d in diffs) >= 10, diffs     # > 1 cm off the healthy trunk path
    # and the failures differ from each other
    distinct = {tuple(np.round(p[-1, :3], 3)) for p in paths}
    assert len(distinct) >= 10


# ---------------------------------------------------------------------------------------------
# Actions, observations, episodes
# ---------------------------------------------------------------------------------------------
def test_action_mapping():
    """targets = HOME + clip(0.5 a, torque rule): the reference's target clip at the current q, qdot."""
    import mujoco
    from envs.a1 import ACTION_SCALE, HOME, KD, KP, TORQUE_LIMIT
    env = physics_env(0)
    env.reset(seed=0)
    env.data.qpos[7:] = HOME
    env.data.qvel[:] = 0.0
    mujoco.mj_forward(env.model, env.data)
    np.testing.assert_allclose(env.targets(np.zeros(12)), HOME)
    # at the home pose and at rest the torque rule allows +-25/50 = +-0.5 rad: a = +-1 is not clipped
    np.testing.assert_allclose(env.targets(np.ones(12)), HOME + ACTION_SCALE)
    np.testing.assert_allclose(env.targets(-np.ones(12)), HOME - ACTION_SCALE)
    np.testing.assert_allclose(env.targets(5 * np.ones(12)), env.targets(np.ones(12)))  # clipped
    # 0.3 rad past home: a = -1 (0.8 rad back) would ask 40 N m, so the target is clipped to 25 N m
    env.data.qpos[7:] = HOME + 0.3
    env.data.qvel[6:] = 2.0
    mujoco.mj_forward(env.model, env.data)
    t = env.targets(-np.ones(12))
    np.testing.assert_allclose(KP * (t - env.data.qpos[7:]) - KD * env.data.qvel[6:], -TORQUE_LIMIT)
    env.reset(seed=0)
    a = np.linspace(-1, 1, 12).astype(np.float32)
    q, qd = env.data.qpos[7:].copy(), env.data.qvel[6:].copy()
    env.step(a)
    low = HOME + np.maximum(ACTION_SCALE * a, (-TORQUE_LIMIT + KD * qd) / KP + q - HOME)
    np.testing.assert_allclose(env.data.ctrl, np.minimum(low, HOME + (TORQUE_LIMIT + KD * qd) / KP
                                                         + q - HOME), rtol=1e-6)
    assert np.all(np.abs(KP * (env.data.ctrl - q) - KD * qd) <= TORQUE_LIMIT + 1e-9)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(11, np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full(12, np.nan, np.float32))
    env.close()


def test_state_observation():
    env = physics_env(0)
    obs, info = env.reset(seed=0)
    s = obs["state"]
    assert s.shape == (45,) and s.dtype == np.float32
    np.testing.assert_allclose(s[24:27], [0, 0, -1], atol=0.02)   # gravity in the trunk frame
    assert np.abs(s[:12]).max() <= 0.05 + 1e-6                     # home + init noise
    a = np.full(12, 0.5, np.float32)
    obs, *_ = env.step(a)
    np.testing.assert_allclose(obs["state"][33:], a)               # the previous action
    assert info["embodiment_id"] == 0 and info["failed_joint"] == "FR_hip"
    env.close()


def test_episode_truncates_after_episode_frames():
    env = physics_env(3, episode_frames=6, action_repeat=2)
    env.reset(seed=0)
    out = [env.step(np.zeros(12, np.float32)) for _ in range(3)]
    assert [o[3] for o in out] == [False, False, True] and not any(o[2] for o in out)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(12, np.float32))
    env.close()


def _set_trunk(env, pos, quat=(1.0, 0.0, 0.0, 0.0)):
    import mujoco
    env.data.qpos[:3] = pos
    env.data.qpos[3:7] = quat
    env.data.qvel[:] = 0.0
    mujoco.mj_forward(env.model, env.data)


def test_termination_on_a_fall():
    env = physics_env(0)
    env.reset(seed=0)
    _set_trunk(env, (0, 0, 0.35), (0.0, 1.0, 0.0, 0.0))           # upside down
    _, _, term, trunc, info = env.step(np.zeros(12, np.float32))
    assert term and not trunc and info["fall"] == "tilt"
    env.reset(seed=0)
    _set_trunk(env, (0, 0, 0.06))                                   # trunk on the floor
    _, _, term, trunc, info = env.step(np.zeros(12, np.float32))
    assert term and not trunc and info["fall"] == "height"
    env.reset(seed=0)                                               # standing: no fall
    _, _, term, trunc, _ = env.step(np.zeros(12, np.float32))
    assert not term and not trunc
    env.close()
    env = physics_env(0, task="leap")
    env.reset(seed=0)
    gap = env.layout.obstacles[0]
    _set_trunk(env, (gap["x"] + gap["width"] / 2, 0, -0.25))        # down in the first gap
    _, _, term, _, info = env.step(np.zeros(12, np.float32))
    assert term and info["fall"] == "pit"
    env.close()


def test_fell_uses_the_ground_under_the_trunk():
    lay = T.Layout("climb", 0.0, (T.Box("step", (2.0, 0.0, 0.1), (0.5, 1.5, 0.1)),), ())
    up = np.eye(3)
    assert T.fell(lay, np.array([2.0, 0.0, 0.28]), up) == "height"   # 0.08 above the step's top
    assert T.fell(lay, np.array([0.0, 0.0, 0.28]), up) is None       # 0.28 above the floor
    assert T.ground_height(lay, 2.2, 0.3) == pytest.approx(0.2)


# ---------------------------------------------------------------------------------------------
# Rewards
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("task", T.TASKS)
def test_reward_formula(task):
    v = T.TARGET_SPEED[task]
    z = np.zeros(12)
    assert T.reward(task, v, 0.0, 0.0, z) == pytest.approx(1.0)
    assert T.reward(task, 0.0, 0.0, 0.0, z) == pytest.approx(math.exp(-4.0))
    assert T.reward(task, 2 * v, 0.0, 0.0, z) == pytest.approx(math.exp(-4.0))
    assert T.reward(task, v, 0.0, math.pi, z) == pytest.approx(0.0, abs=1e-12)  # facing backwards
    assert T.reward(task, v, 0.0, math.pi / 2, z) == pytest.approx(0.5)
    assert T.reward(task, v, 1.0, 0.0, z) == pytest.approx(math.exp(-1.0))
    assert T.reward(task, v, 0.0, 0.0, np.full(12, T.TAU_MAX)) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="valid tasks"):
        T.reward("jump", v, 0, 0, z)


@pytest.mark.parametrize("task", T.TASKS)
def test_reward_on_hand_set_physics_states(task):
    env = physics_env(5, task=task)
    env.reset(seed=0)
    import mujoco
    v = T.TARGET_SPEED[task]
    env.data.qpos[7:] = env.data.ctrl                              # joints at their targets
    env.data.qvel[:] = 0.0
    env.data.qvel[0] = v                                            # trunk at the target speed
    mujoco.mj_forward(env.model, env.data)
    assert np.all(env.data.actuator_force == 0.0)
    assert env.task_reward() == pytest.approx(1.0)
    env.data.qvel[0] = 0.0
    env.data.qpos[1] = 0.5                                          # standing, off the centre line
    mujoco.mj_forward(env.model, env.data)
    assert env.task_reward() == pytest.approx(math.exp(-4.0) * math.exp(-0.25))
    env.close()


def test_reward_free_env_gives_no_reward_and_the_pretraining_terrain():
    env = physics_env(1, task="climb", reward_free=True)
    _, info = env.reset(seed=0)
    assert env.terrain == T.PRETRAIN_TERRAIN
    for _ in range(5):
        _, r, _, _, info = env.step(np.zeros(12, np.float32))
        assert r == 0.0 and "reward" not in info
    env.close()


# ---------------------------------------------------------------------------------------------
# Obstacles
# ---------------------------------------------------------------------------------------------
def _within(v, lo_hi):
    return lo_hi[0] <= v <= lo_hi[1]


def test_obstacle_sizes_within_their_ranges():
    rng = np.random.default_rng(0)
    kinds = set()
    for _ in range(100):
        for terrain in T.TERRAINS:
            lay = T.sample_layout(terrain, rng)
            assert len(lay.boxes) <= T.MAX_BOXES
            if terrain == "run":
                assert lay.boxes == () and lay.obstacles == ()
                continue
            assert len(lay.obstacles) == T.NUM_OBSTACLES
            xs = [o["x"] for o in lay.obstacles]
            assert _within(xs[0], T.FIRST_X)
            assert all(_within(b - a, T.SPACING) for a, b in zip(xs, xs[1:]))
            for o in lay.obstacles:
                kinds.add((terrain, o["kind"]))
                if o["kind"] == "step":
                    assert _within(o["height"], T.STEP_HEIGHT) and _within(o["length"], T.STEP_LENGTH)
                elif o["kind"] == "gap":
                    assert _within(o["width"], T.GAP_WIDTH)
                elif o["kind"] == "bar":
                    assert _within(o["clearance"], T.BAR_CLEARANCE)
                    assert _within(o["depth"], T.BAR_DEPTH)
                else:
                    assert o["kind"] == "slot"
                    assert _within(o["width"], T.SLOT_WIDTH) and _within(o["length"], T.SLOT_LENGTH)
                    assert _within(abs(o["roll"]), T.SLOT_ROLL)
            # the boxes say the same as the drawn sizes
            if terrain == "climb":
                assert [b.top for b in lay.boxes] == pytest.approx([o["height"] for o in lay.obstacles])
            if terrain == "crawl":
                assert [b.pos[2] - b.half[2] for b in lay.boxes] == pytest.approx(
                    [o["clearance"] for o in lay.obstacles])
            if terrain == "leap":
                gaps = [b.pos[0] - b.half[0] - (a.pos[0] + a.half[0])
                        for a, b in zip(lay.boxes, lay.boxes[1:])]
                assert gaps == pytest.approx([o["width"] for o in lay.obstacles])
                assert all(b.top == pytest.approx(0.0) for b in lay.boxes)
    assert {k for t, k in kinds if t == T.PRETRAIN_TERRAIN} == {"step", "bar", "slot"}


def test_slot_walls_leave_the_drawn_perpendicular_width():
    roll, width = 0.4, 0.33
    w1, w2 = T.slot_walls(3.0, 0.8, width, roll)
    n = np.array([math.cos(roll), math.sin(roll)])                  # the walls' normal in (y, z)
    inner1 = np.dot(np.array(w1.pos[1:]), n) - w1.half[1]
    inner2 = np.dot(np.array(w2.pos[1:]), n) + w2.half[1]
    assert inner1 - inner2 == pytest.approx(width)
    assert w1.roll == w2.roll == roll


def test_obstacles_are_placed_as_a_compiled_spec_would_build_them():
    """In-place edits of the box geoms match a scene compiled with those boxes (incl. the
    broad-phase bounds), and the robot really collides with them."""
    import mujoco
    from envs.a1 import build_spec
    env = physics_env(0, task="tilt")
    env.reset(seed=3)
    spec = build_spec(0)
    for k, b in enumerate(env.layout.boxes):
        g = spec.geom(f"box{k}")
        g.pos, g.size, g.quat = list(b.pos), list(b.half), [math.cos(b.roll / 2), math.sin(b.roll / 2), 0, 0]
    ref = spec.compile()
    for k in range(len(env.layout.boxes)):
        gid = env._box_ids[k]
        for field in ("geom_pos", "geom_quat", "geom_size", "geom_rbound", "geom_aabb"):
            np.testing.assert_allclose(getattr(env.model, field)[gid], getattr(ref, field)[gid],
                                       atol=1e-9, err_msg=field)
    env.close()
    # stand the robot above a step: it must land on the step's top, not fall through
    env = physics_env(0, task="climb")
    env.reset(seed=0)
    step = env.layout.obstacles[0]
    from envs.a1 import home_height
    _set_trunk(env, (step["x"] + step["length"] / 2, 0.0, step["height"] + home_height() + 0.02))
    for _ in range(40):
        _, _, term, _, info = env.step(np.zeros(12, np.float32))
        assert not term, info
    assert env.data.qpos[2] > step["height"] + 0.15                 # standing on the step
    env.close()


# ---------------------------------------------------------------------------------------------
# Camera
# ---------------------------------------------------------------------------------------------
def test_camera_sees_the_robot():
    import mujoco
    env = make_env(SUITE, "climb", 0, seed=0, image_size=64)
    obs, _ = env.reset(seed=0)
    img = obs["image"]
    assert img.shape == (3, 64, 64) and img.dtype == np.uint8 and img.std() > 10
    seg = mujoco.Renderer(env.model, 64, 64)
    seg.enable_segmentation_rendering()
    robot_bodies = set(range(env.trunk_id, env.model.nbody))

    def robot_share():
        seg.update_scene(env.data, camera="track")
        ids = seg.render()[..., 0]                                  # geom id per pixel, -1 none
        geoms = np.unique(ids[ids >= 0])
        robot = [g for g in geoms if env.model.geom_bodyid[g] in robot_bodies]
        mask = np.isin(ids, robot)
        rows, cols = np.nonzero(mask)
        return mask.mean(), (rows.mean() if len(rows) else -1), (cols.mean() if len(cols) else -1)

    share, r, c = robot_share()
    assert share > 0.03 and 10 < r < 54 and 10 < c < 54, (share, r, c)
    _set_trunk(env, (6.0, 0.3, 0.27))                               # far down the track: still framed
    share2, r2, c2 = robot_share()
    assert share2 == pytest.approx(share, rel=0.5) and 10 < r2 < 54 and 10 < c2 < 54
    # the observation shows the robot: its pixels differ from the same frame without it
    frame = env.render_frame()
    env.model.geom_rgba[[g for g in range(env.model.ngeom)
                         if env.model.geom_bodyid[g] in robot_bodies], 3] = 0.0
    hidden = env.render_frame()
    assert np.abs(frame.astype(int) - hidden.astype(int)).max(axis=-1).astype(bool).mean() > 0.03
    seg.close()
    env.close()


# ---------------------------------------------------------------------------------------------
# Training on the suite
# ---------------------------------------------------------------------------------------------
TINY = ["preset=small", "env.episode_frames=60", "train.batch_size=4", "train.batch_length=8",
        "train.train_every=40", "train.log_every=80", "train.replay_capacity=20000", "model.horizon=5",
        "logger.progress=false", "logger.tensorboard=false"]


def _jsonl(path):
    import json
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def test_tiny_pretraining_run(tmp_path):
    from dreamer_peac.cli import main
    pre = tmp_path / "pre"
    assert main(["pretrain", "method=peac_lbs", "suite=a1_disabled_heldout", *TINY,
                 "train.seed_frames=80", "train.frames=120", "train.snapshot_frames=[120]",
                 f"run_dir={pre}"]) == 0
    assert (pre / "snapshots" / "120.pt").exists()
    metrics = _jsonl(pre / "metrics.jsonl")
    assert metrics and not any(k.startswith("episode/return") for m in metrics for k in m)


@pytest.mark.slow
def test_pretrain_finetune_eval_on_the_heldout_split(tmp_path):
    """pretrain -> finetune (climb) with evaluation on the 9 training and 3 unseen failures -> eval."""
    from dreamer_peac.cli import main
    pre, ft, ev = tmp_path / "pre", tmp_path / "ft", tmp_path / "ev"
    assert main(["pretrain", "method=peac_lbs", "suite=a1_disabled_heldout", *TINY,
                 "train.seed_frames=80", "train.frames=240", f"run_dir={pre}"]) == 0
    assert main(["finetune", f"snapshot={pre / 'snapshots' / '240'}", "task=climb", *TINY,
                 "train.frames=160", "train.seed_frames=80", "train.eval_every=160",
                 "train.eval_episodes=1", f"run_dir={ft}"]) == 0
    rows = _jsonl(ft / "eval.jsonl")
    assert sorted(r["embodiment_id"] for r in rows) == list(range(12))
    assert {r["split"] for r in rows if r["embodiment_id"] >= 9} == {"unseen"}
    assert all(np.isfinite(r["return_mean"]) and r["return_mean"] >= 0 for r in rows)
    ckpt = sorted((ft / "checkpoints").glob("ckpt_*.pt"))[-1]
    assert main(["eval", "--snapshot", str(ckpt), "--embodiments", "unseen", "--episodes", "1",
                 "--out", str(ev)]) == 0
    assert sorted(r["embodiment_id"] for r in _jsonl(ev / "eval.jsonl")) == [9, 10, 11]
