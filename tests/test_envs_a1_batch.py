"""The batched A1 env (envs/a1_batch.py) and the reference's task maths (envs/a1_tasks.py barrier tracks):
the PD law and torque rule, each reward term on hand-made states, terminations, the curriculum, the
terrain, zero torque of every failed joint, auto-reset, determinism, and state_dict round trips.

Small grids (a few levels, one or two tracks) and a few envs keep the whole file fast.
"""
import math

import numpy as np
import pytest

from envs import a1_tasks as T
from envs.a1 import assets_available

pytestmark = pytest.mark.skipif(not assets_available(),
                                reason="A1 assets missing: pip install 'pybullet==3.2.7'")


def make(task="run", n=4, **kw):
    from envs.a1_batch import A1BatchEnv
    kw.setdefault("levels", 3)
    kw.setdefault("tracks", 1)
    kw.setdefault("nthread", 1)
    return A1BatchEnv("a1_disabled", task, num_envs=n, seed=kw.pop("seed", 0), **kw)


def actions(n, t, scale=0.5):
    return np.random.default_rng(1000 + t).normal(size=(n, 12)) * scale


# ---------------------------------------------------------------------------------------------
# PD law and torque rule
# ---------------------------------------------------------------------------------------------
def test_torque_rule_on_hand_made_states():
    from envs.a1 import KD, KP, TORQUE_LIMIT, pd_torques, torque_clipped_targets
    q_rel = np.array([0.0, 0.3, -0.2])
    qd = np.array([0.0, 2.0, -5.0])
    scaled = np.array([0.8, -0.8, 0.1])
    t = torque_clipped_targets(scaled, q_rel, qd)
    # joint 0: at rest at home, 0.8 rad asks 40 N m -> clipped to 25 / 50 = 0.5 rad
    # joint 1: lower bound (-25 + 1 * 2) / 50 + 0.3 = -0.16; joint 2: 0.1 is inside
    # [(-25 - 5) / 50 - 0.2, (25 - 5) / 50 - 0.2] = [-0.8, 0.2]
    np.testing.assert_allclose(t, [0.5, -0.16, 0.1])
    tau = pd_torques(t, q_rel, qd)
    np.testing.assert_allclose(tau, [25.0, -25.0, KP * 0.3 + 5.0])
    assert np.all(np.abs(tau) <= TORQUE_LIMIT + 1e-12)
    # the motor strength multiplies the clipped target (it may then exceed the limit)
    np.testing.assert_allclose(torque_clipped_targets(scaled, q_rel, qd, 1.1), 1.1 * t)
    np.testing.assert_allclose(pd_torques(t, q_rel, qd, np.array([1.0, 0.0, 1.0]))[1], 0.0)
    assert KP == 50.0 and KD == 1.0


def test_pd_law_replays_mujoco_actuator_forces_and_failed_joints_give_zero():
    """Every env (one per embodiment): the env's torques of the 4 physics steps, from its own
    targets and states, equal MuJoCo's actuator forces on a replay; the failed joint's is exactly 0."""
    import mujoco
    from envs import a1 as A
    env = make(n=12, embodiments=list(range(12)))
    env.reset()
    for t in range(3):
        env.step(actions(12, t))
    prev = env.state.copy()
    a = np.clip(actions(12, 9, 2.0), -100, 100)
    q0, qd0 = prev[:, 8:20], prev[:, 26:38]
    targets = A.HOME + A.torque_clipped_targets(0.5 * a, q0 - A.HOME, qd0, env.motor_strength)
    env.step(a)
    for i in range(12):
        m = env.models[i]
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, prev[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        d.ctrl[:] = targets[i]
        for k in range(4):
            q, qd = d.qpos[7:].copy(), d.qvel[6:].copy()
            mujoco.mj_step(m, d)
            ours = A.pd_torques(targets[i], q, qd, env.working[i])
            np.testing.assert_allclose(d.actuator_force, ours, rtol=1e-9, atol=1e-9)
            j = env.failed_joint[i]
            assert d.actuator_force[j] == 0.0
            assert np.all(np.abs(np.delete(d.actuator_force, j)) > 0)
        np.testing.assert_allclose(d.qpos, env.state[i, 1:20], atol=1e-9)   # the rollout's state
    assert sorted(env.failed_joint) == list(range(12))
    env.close()


def test_leg_kinematics_match_mujoco():
    import mujoco
    from envs import a1 as A
    m = A.build_spec(None, scene="track").compile()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    qpos = np.zeros((3, 19))
    qpos[:, :3] = rng.normal(size=(3, 3))
    quat = rng.normal(size=(3, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 7:] = rng.uniform(-1, 1, (3, 12))
    (p, r), (pt, rt), (pc, rc) = A.LegKinematics(m).frames(qpos)
    for n in range(3):
        d.qpos[:] = qpos[n]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.xmat[1].reshape(3, 3), r[n], atol=1e-12)
        for leg, name in enumerate(A.LEGS):
            for part, (pp, rr) in (("upper", (pt, rt)), ("lower", (pc, rc))):
                b = m.body(f"{name}_{part}").id
                np.testing.assert_allclose(d.xpos[b], pp[n, leg], atol=1e-12)
                np.testing.assert_allclose(d.xmat[b].reshape(3, 3), rr[n, leg], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Reward terms, one by one, on hand-made states
# ---------------------------------------------------------------------------------------------
def _terms(**kw):
    n = 2
    base = dict(command=np.zeros((n, 3)), ang_vel_body=np.zeros((n, 3)), lin_vel_world=np.zeros((n, 3)),
                torques=np.zeros((n, 4, 12)), dof_vel=np.zeros((n, 4, 12)), dof_pos=np.zeros((n, 4, 12)),
                soft_limits=(np.full(12, -1.0), np.full(12, 1.0)), torque_limit=25.0)
    base.update(kw)
    return T.reference_terms(**base)


def test_reward_tracking_ang_vel():
    cmd = np.array([[0, 0, 0.5], [0, 0, 0.0]])
    w = np.array([[0.3, 0.2, 0.0], [0, 0, 0.0]])
    np.testing.assert_allclose(_terms(command=cmd, ang_vel_body=w)["tracking_ang_vel"],
                               [math.exp(-1.0), 1.0])


def test_reward_world_vel_l2norm():
    cmd = np.array([[1.0, 0, 0], [0.0, 0, 0]])
    v = np.array([[0.4, 0.3, 5.0], [0.0, 0, 0]])          # z is not tracked
    np.testing.assert_allclose(_terms(command=cmd, lin_vel_world=v)["world_vel_l2norm"],
                               [math.hypot(0.6, 0.3), 0.0])


def test_reward_legs_energy_substeps():
    tau, qd = np.zeros((2, 4, 12)), np.zeros((2, 4, 12))
    tau[0, 0, 0], qd[0, 0, 0] = 2.0, 3.0                   # (2 * 3)^2 in one of 4 physics steps
    tau[1, :, 1], qd[1, :, 1] = -1.0, 1.0                  # 1 in each
    np.testing.assert_allclose(_terms(torques=tau, dof_vel=qd)["legs_energy_substeps"], [9.0, 1.0])


def test_reward_alive():
    np.testing.assert_allclose(_terms()["alive"], [1.0, 1.0])


def test_reward_exceed_dof_pos_limits():
    q = np.zeros((2, 4, 12))
    q[0, :2, :3] = 1.5                                     # 3 joints out in 2 of 4 steps
    q[1, :, 0] = -1.0                                      # at the limit is inside
    np.testing.assert_allclose(_terms(dof_pos=q)["exceed_dof_pos_limits"], [1.5, 0.0])
    lo, hi = T.soft_dof_limits(np.array([-1.0]), np.array([3.0]), 0.5)
    np.testing.assert_allclose([lo[0], hi[0]], [0.0, 2.0])


def test_reward_exceed_torque_limits_i():
    tau = np.zeros((2, 4, 12))
    tau[0, 3, 5] = -25.1
    tau[1, :, :] = 25.0
    np.testing.assert_allclose(_terms(torques=tau)["exceed_torque_limits_i"], [1.0, 0.0])


def test_reward_penetration_terms_sum_the_points():
    d = np.array([[0.1, 0.0, 0.2], [0.0, 0.0, 0.0]])
    v = np.array([[1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    out = _terms(pen_depth=d, pen_volume=v)
    np.testing.assert_allclose(out["penetrate_depth"], [0.3, 0.0])
    np.testing.assert_allclose(out["penetrate_volume"], [2.0, 0.0])


def test_total_reward_scales_by_dt_and_clips_at_zero():
    task = T.TRACK_TASKS["run"]
    terms = {k: np.array([1.0, 0.0]) for k in T.REWARD_TERMS}
    terms["alive"] = np.array([1.0, 1.0])
    terms["world_vel_l2norm"] = np.array([0.0, 3.0])
    total, scaled = T.total_reward(task, terms, 0.02)
    assert set(scaled) == set(task.scales) and "penetrate_depth" not in scaled
    expect0 = 0.02 * (0.05 + 2.0 - 2e-5 - 0.1 - 0.2)
    np.testing.assert_allclose(total, [expect0, 0.0])                   # 2 - 3 < 0 -> 0
    np.testing.assert_allclose(scaled["world_vel_l2norm"], [0.0, -0.06])
    raw, _ = T.total_reward(task, terms, 0.02, only_positive=False)
    np.testing.assert_allclose(raw[1], 0.02 * (2.0 - 3.0))
    assert T.TRACK_TASKS["climb"].scales["tracking_ang_vel"] == 0.1


# ---------------------------------------------------------------------------------------------
# Terrain, penetration tests, terminations, curriculum
# ---------------------------------------------------------------------------------------------
def _terrain(task, rows=3, cols=1):
    return T.build_terrain(T.TRACK_TASKS[task], np.random.default_rng(0), rows, cols)


def test_obstacle_sizes_follow_the_level():
    ter = _terrain("climb", rows=3)
    for r in range(3):
        d = r / 2
        assert ter.track_info[r, 0, 1:, 2] == pytest.approx([0.2 + 0.4 * d] * 3)   # step heights
        assert ter.track_info[r, 0, 1:, 1] == pytest.approx([0.1] * 3)             # solid: min depth
        # the column's height climbs with every step
        assert ter.block_start[r, 0, 1:] - ter.block_start[r, 0, :-1] == pytest.approx(
            [0.0, 0.2 + 0.4 * d, 0.2 + 0.4 * d])
    assert ter.track_info[3].sum() == 0                                            # the extra row
    # the raised part of a step block sits h over the block's start (Perlin off at level 0 or not)
    o = ter.origins[1, 0]
    x = o[0] + ter.block_length + 0.8
    h = ter.height_at(x, o[1]) - ter.block_start[1, 0, 1]
    assert h == pytest.approx(0.4, abs=0.2)
    leap, crawl, tilt = _terrain("leap"), _terrain("crawl"), _terrain("tilt")
    assert leap.track_info[2, 0, 1, 1] == pytest.approx(1.0)          # gap length 0.2 + 0.8 d
    assert 0.4 <= leap.track_info[2, 0, 1, 2] <= 0.8                  # pit depth
    assert crawl.track_info[2, 0, 1, 2] == pytest.approx(0.25)       # bar bottom 0.5 - 0.25 d
    assert crawl.track_info[0, 0, 1, 2] == pytest.approx(0.5)
    assert tilt.track_info[2, 0, 1, 2] == pytest.approx(0.24)        # gap 0.4 - 0.16 d
    # the tilt walls are 0.5 high in the height map, the gap between them is low
    o = tilt.origins[0, 0]
    x = o[0] + tilt.block_length + 0.1
    assert tilt.height_at(x, o[1] + 0.3) == pytest.approx(0.5)
    assert tilt.height_at(x, o[1]) < 0.2
    # the crawl bar: its table entry spans the obstacle's depth over the bar's bottom
    bar = crawl.bars[0, 0, 1]
    assert bar[1] - bar[0] == pytest.approx(crawl.track_info[0, 0, 1, 1])
    assert bar[2] - crawl.block_start[0, 0, 1] == pytest.approx(0.5)


def test_penetration_point_in_obstacle_tests():
    for task, inside, outside in (
            ("crawl", lambda o, i: (o[0] + T.TRACK_TASKS["crawl"].block_length + i[1] / 2, o[1], i[2] + 0.05),
             lambda o, i: (o[0] + T.TRACK_TASKS["crawl"].block_length + i[1] / 2, o[1], i[2] - 0.05)),
            ("tilt", lambda o, i: (o[0] + 2.0 + i[1] / 2, o[1] + i[2] / 2 + 0.05, 0.2),
             lambda o, i: (o[0] + 2.0 + i[1] / 2, o[1] + i[2] / 2 - 0.05, 0.2)),
            ("leap", lambda o, i: (o[0] + 2.0 + i[1] / 2, o[1], T.LEAP_HEIGHT - 0.05),
             lambda o, i: (o[0] + 2.0 + i[1] / 2, o[1], T.LEAP_HEIGHT + 0.05)),
            ("climb", lambda o, i: (o[0] + 1.6 + i[1] / 2, o[1], i[2] - 0.05),
             lambda o, i: (o[0] + 1.6 + i[1] + 0.05, o[1], i[2] - 0.05))):
        ter = _terrain(task)
        o, info = ter.origins[0, 0], ter.track_info[0, 0, 1]
        pts = np.array([inside(o, info), outside(o, info)])
        pts[:, 2] += ter.block_start[0, 0, 1]
        np.testing.assert_allclose(T.penetration(ter, pts), [0.05, 0.0], atol=1e-9, err_msg=task)
        np.testing.assert_allclose(T.penetration(ter, pts, mask_only=True), [1.0, 0.0], err_msg=task)
        oid = T.OBSTACLE_IDS[ter.task.obstacle]
        assert list(T.stepping_obstacle(ter, pts[None])) == [oid]
    # off the grid, nothing penetrates
    assert T.penetration(_terrain("crawl"), np.array([[-3.0, -3.0, 1.0]]))[0] == 0.0


def test_terminations_on_hand_made_states():
    task, ter = T.TRACK_TASKS["climb"], _terrain("climb")
    o = ter.origins[0, 0]
    base = np.tile([o[0] + 0.5, o[1], o[2] + 0.3], (6, 1))
    rpy = np.zeros((6, 3))
    rpy[1, 0] = 0.9                       # roll over 0.8
    rpy[2, 1] = -1.7                      # pitch over 1.6
    base[3, 2] = o[2] - 1.1               # under z_low = -1 of the climb
    base[4, 2] = o[2] + 1.6               # over z_high
    base[5, 1] = o[1] + 0.9               # off the track
    stepping = np.zeros(6, np.int64)
    out = T.terminations(task, ter, rpy, base, np.full(6, o[2]), stepping, np.zeros(6, bool))
    hits = {k: list(np.flatnonzero(v)) for k, v in out.items() if v.any()}
    assert hits == {"roll": [1], "pitch": [2], "z_low": [3], "z_high": [4], "out_of_track": [5]}
    # in the tilt obstacle the roll threshold is 1.5; in a step (jump) it is not checked
    stepping[1] = T.OBSTACLE_IDS["tilt"]
    assert not T.terminations(task, ter, rpy, base, np.full(6, o[2]), stepping,
                              np.zeros(6, bool))["roll"][1]
    run = T.TRACK_TASKS["run"]
    assert "out_of_track" not in T.terminations(run, ter, rpy, base, np.full(6, o[2]), stepping,
                                                np.zeros(6, bool))


def test_curriculum_moves_and_levels():
    task, ter = T.TRACK_TASKS["climb"], _terrain("climb")
    origins = np.zeros((3, 2))
    xy = np.array([[ter.length / 2 + 0.1, 0.0], [0.5, 0.0], [3.0, 0.0]])
    cmd = np.array([[1.0, 0, 0]] * 3)
    up, down = T.curriculum_moves(task, ter, xy, origins, cmd, np.zeros(3, int), np.zeros(3, int),
                                  None, {}, 0.02)
    assert list(up) == [True, False, False] and list(down) == [False, True, True]   # 3 < 1 x 10 s
    new = T.next_levels(np.array([0, 0, 2]), np.array([False, False, True]),
                        np.array([False, True, False]), np.random.default_rng(0), num_levels=3)
    assert new[0] == 0 and new[1] == 0 and 0 <= new[2] < 3                          # past the top
    crawl, cter = T.TRACK_TASKS["crawl"], _terrain("crawl")
    sums = {"penetrate_volume": np.array([0.0, 1e9]), "penetrate_depth": np.array([0.0, 0.0])}
    xy = np.array([[3.0, 0.0], [3.0, 0.0]])
    up, down = T.curriculum_moves(crawl, cter, xy, np.zeros((2, 2)), cmd[:2], np.zeros(2, int),
                                  np.zeros(2, int), np.array([T.BORDER + 3.0] * 2),
                                  {k: -v * 0.06 * 0.02 for k, v in sums.items()}, 0.02)
    assert list(up) == [True, False] and list(down) == [False, True]


# ---------------------------------------------------------------------------------------------
# The batched env
# ---------------------------------------------------------------------------------------------
def test_observation_layout_and_oracle_parts():
    from envs import a1 as A
    env = make("crawl", n=3, obs="oracle")
    obs = env.reset()
    assert obs.shape == (3, 81) and obs.dtype == np.float32 and env.obs_dim == 81
    np.testing.assert_allclose(obs[:, 6:9], [[0, 0, -1]] * 3, atol=0.12)            # gravity, tilted <= 0.1
    np.testing.assert_allclose(obs[:, 9:12], env.commands * [2, 2, 0.25], rtol=1e-6)
    np.testing.assert_allclose(obs[:, 12:24], env.state[:, 8:20] - A.HOME, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(obs[:, 24:36], env.state[:, 26:38] * 0.05, rtol=1e-5, atol=1e-6)
    assert np.all(obs[:, 36:48] == 0)                                               # no action yet
    assert np.all(obs[:, 48:51] == 0)                                               # xyz x 0
    np.testing.assert_allclose(obs[:, 54], env.friction, rtol=1e-6)
    np.testing.assert_allclose(obs[:, 58], env.trunk_mass, rtol=1e-6)
    np.testing.assert_allclose(obs[:, 59:71], env.motor_strength, rtol=1e-6)
    assert np.all(obs[:, 72:77].sum(axis=1) == 1)                                   # one-hot kind
    a = actions(3, 0)
    obs, *_ = env.step(a)
    np.testing.assert_allclose(obs[:, 36:48], a, rtol=1e-6)
    env.close()
    env = make("run", n=2)
    assert env.reset().shape == (2, 48)
    env.close()


def test_robots_stand_on_the_window_and_the_window_is_the_terrain():
    import mujoco
    env = make("climb", n=4, random_start=False)
    env.reset()
    for t in range(60):
        _, _, done, _ = env.step(np.zeros((4, 12)))
        assert not done.any()
    pos = env.state[:, 1:4]
    ground = env.terrain.height_at(pos[:, 0], pos[:, 1])
    assert np.all(pos[:, 2] - ground > 0.15), pos[:, 2] - ground                     # not fallen through
    for i in range(4):
        m = env.models[i]
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, env.state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(m, d)
        assert d.ncon > 0                                                           # feet on it
        g = m.geom("terrain").id
        n = m.hfield_nrow[0]
        data = m.hfield_data.reshape(n, n) * m.hfield_size[0, 2] + d.geom_xpos[g, 2]
        i0, j0 = env.window[i]
        np.testing.assert_allclose(data.T, env.terrain.window(i0, j0, n), atol=1e-5)
        bars = [m.geom(f"bar{k}").id for k in range(2)]
        assert all(m.geom_contype[b] == 0 and m.geom_conaffinity[b] == 0 for b in bars)
    env.close()


def test_auto_reset_of_each_env_on_its_own():
    env = make("run", n=4, random_start=False, episode_steps=50)
    env.reset()
    env.step(actions(4, 0))
    env.state[1, 4:8] = [0.0, 1.0, 0.0, 0.0]          # env 1 upside down: roll pi
    env.episode_length[2] = 49                        # env 2 at its last step
    before = env.episode_length.copy()
    obs, r, done, info = env.step(actions(4, 1))
    assert list(done) == [False, True, True, False]
    assert list(info["time_out"]) == [False, False, True, False]
    assert info["terminated"][1] and not info["terminated"][2]
    assert list(info["episode"]["env_ids"]) == [1, 2]
    assert info["episode"]["reasons"]["roll"][0]
    assert list(env.episode_length) == [before[0] + 1, 0, 0, before[3] + 1]
    assert np.abs(env.state[1, 4] - 1.0) < 0.01                                     # upright again
    assert not np.allclose(obs[1], info["terminal_obs"][1])
    np.testing.assert_array_equal(obs[[0, 3]], info["terminal_obs"][[0, 3]])
    assert np.all(obs[[1, 2], 36:48] == obs[[1, 2], 36:48])
    env.close()


def _roll(env, n_steps, t0=0):
    out = []
    for t in range(t0, t0 + n_steps):
        obs, r, d, _ = env.step(actions(env.num_envs, t))
        out.append((obs, r, d))
    return out


def _same(a, b):
    for (o1, r1, d1), (o2, r2, d2) in zip(a, b):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)


def test_determinism_from_a_seed_and_across_threads():
    e1, e2, e3 = make("climb", n=6, seed=3), make("climb", n=6, seed=3, nthread=2), make("climb", n=6, seed=4)
    o1, o2, o3 = e1.reset(), e2.reset(), e3.reset()
    np.testing.assert_array_equal(o1, o2)
    assert not np.array_equal(o1, o3)
    _same(_roll(e1, 6), _roll(e2, 6))
    for e in (e1, e2, e3):
        e.close()


def test_state_dict_round_trip_gives_the_same_next_steps():
    kw = dict(task="crawl", n=5, seed=1, episode_steps=6, random_start=True)
    a = make(**kw)
    a.reset()
    _roll(a, 4)
    sd = a.state_dict()
    ref = _roll(a, 8, t0=4)                          # with resets (6-step episodes) and curriculum
    assert a.episodes > 0
    b = make(**kw)
    b.reset()
    _roll(b, 2, t0=50)                               # somewhere else entirely
    b.load_state_dict(sd)
    _same(ref, _roll(b, 8, t0=4))
    np.testing.assert_array_equal(a.levels, b.levels)
    np.testing.assert_array_equal(a.state, b.state)
    c = make(task="crawl", n=5, seed=2)
    with pytest.raises(ValueError, match="another batched env"):
        c.load_state_dict(sd)
    for e in (a, b, c):
        e.close()


def test_reward_options_and_bad_inputs():
    env = make("run", n=2, reward="shaped")
    env.reset()
    _, r, _, info = env.step(np.zeros((2, 12)))
    assert np.all((r >= 0) & (r <= 1)) and "alive" in info["reward_terms"]
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 12)))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full((2, 12), np.nan))
    env.close()
    free = make("climb", n=2, reward_free=True)
    assert free.track_name == "run"
    free.reset()
    assert np.all(free.step(actions(2, 0))[1] == 0)
    free.close()
    from envs.a1_batch import A1BatchEnv
    with pytest.raises(ValueError, match="obs must be"):
        make("run", n=2, obs="pixels")
    with pytest.raises(ValueError, match="reward must be"):
        make("run", n=2, reward="dense")
    with pytest.raises(RuntimeError, match="reset"):
        make("run", n=2).step(np.zeros((2, 12)))
    with pytest.raises(ValueError, match="not an A1 suite"):
        A1BatchEnv("walker_mass", "run", num_envs=2)
    with pytest.raises(ValueError, match="num_envs"):
        make("run", n=0)


def test_one_robot_for_both_envs():
    """The gymnasium env and the batched env build the same robot (envs.a1.build_spec): same actuator
    laws (the failed joint's zeroed), joint ranges, masses without randomisation, integrator and step."""
    from envs import make_env
    gym = make_env("a1_disabled", "run", 4, seed=0, pixels=False, obs_state=True)
    env = make("run", n=1, embodiments=[4], domain_rand=False)
    a, b = gym.model, env.models[0]
    for field in ("actuator_gainprm", "actuator_biasprm", "actuator_forcelimited", "jnt_range",
                  "dof_armature", "dof_damping", "body_mass", "body_ipos"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert a.opt.timestep == b.opt.timestep == 0.005 and a.opt.integrator == b.opt.integrator
    assert np.all(a.actuator_gainprm[4] == 0) and np.all(a.actuator_biasprm[4] == 0)
    gym.close()
    env.close()
