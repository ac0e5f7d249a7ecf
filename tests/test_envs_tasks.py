"""Task rewards equal the URLB / dm_control formulas on hand-set physics states."""
import numpy as np
import pytest

from envs import make_env
from envs import tasks
from dm_control.suite import quadruped as dm_quadruped
from dm_control.suite import walker as dm_walker
from dm_control.utils.rewards import tolerance as tol

INF = float("inf")


@pytest.fixture(scope="module")
def walker_physics():
    env = make_env("walker_mass", "stand", 2)        # mass 1.0; no frame is rendered
    yield env.physics
    env.close()


@pytest.fixture(scope="module")
def quadruped_physics():
    env = make_env("quadruped_mass", "walk", 2)
    yield env.physics
    env.close()


def _set_walker(physics, z=0.0, pitch=0.0, vx=0.0, wy=0.0, joints=None):
    with physics.reset_context():
        physics.named.data.qpos["rootz"] = z
        physics.named.data.qpos["rooty"] = pitch
        physics.named.data.qvel["rootx"] = vx
        physics.named.data.qvel["rooty"] = wy
        if joints is not None:
            physics.data.qpos[3:] = joints


def _walker_formula(physics, task):
    m, d = physics.model, physics.data
    torso = m.name2id("torso", "body")
    height = d.xpos[torso, 2]
    upright = d.xmat[torso, 8]                       # zz entry of the row-major 3x3
    stand = (3 * tol(height, (1.2, INF), margin=0.6) + (1 + upright) / 2) / 4
    if task == "stand":
        return stand
    if task == "flip":
        spin = tol(d.subtree_angmom[torso, 1], (5, INF), margin=5, value_at_margin=0,
                   sigmoid="linear")
        return stand * (5 * spin + 1) / 6
    v = {"walk": 1.0, "run": 8.0}[task]
    adr = m.sensor_adr[m.name2id("torso_subtreelinvel", "sensor")]
    move = tol(d.sensordata[adr], (v, INF), margin=v / 2, value_at_margin=0.5, sigmoid="linear")
    return stand * (5 * move + 1) / 6


SMALL_SPIN = dict(z=-0.1, vx=0.4, wy=0.45)      # 0 < L_y < 5: inside the flip term's margin
WALKER_STATES = [dict(), dict(z=-0.4, pitch=0.5, vx=0.7), dict(z=-0.9, pitch=2.0, vx=6.0, wy=-4.0),
                 dict(z=0.1, vx=9.0, wy=8.0), SMALL_SPIN,
                 dict(z=-0.2, pitch=-0.3, vx=1.2, wy=2.5, joints=[0.3, -0.5, 0.2, -0.4, -1.0, 0.1])]


@pytest.mark.parametrize("task", ["stand", "walk", "run", "flip"])
def test_walker_rewards_match_formula_and_dm_control(walker_physics, task):
    fn = {"stand": tasks.walker_stand_reward, "walk": tasks.walker_walk_reward,
          "run": tasks.walker_run_reward, "flip": tasks.walker_flip_reward}[task]
    values = []
    for st in WALKER_STATES:
        _set_walker(walker_physics, **st)
        ours = fn(walker_physics)
        assert ours == pytest.approx(_walker_formula(walker_physics, task), abs=1e-12)
        if task != "flip":   # flip is URLB's; the others are the suite's own tasks
            speed = {"stand": 0, "walk": 1, "run": 8}[task]
            ref = dm_walker.PlanarWalker(move_speed=speed, random=0).get_reward(walker_physics)
            assert ours == pytest.approx(ref, abs=1e-12)
        values.append(ours)
    assert len(set(np.round(values, 9))) > 2          # the states really differ in reward
    if task == "flip":   # some state is inside the margin of the spin term (0 < L_y < 5)
        _set_walker(walker_physics, **SMALL_SPIN)
        assert 0 < tasks.walker_angular_momentum(walker_physics) < 5


def test_walker_known_values(walker_physics):
    # upright at the initial height 1.3 (>= 1.2), at rest: stand 1, move 0 -> walk 1/6
    _set_walker(walker_physics)
    assert tasks.walker_stand_reward(walker_physics) == pytest.approx(1.0)
    assert tasks.walker_walk_reward(walker_physics) == pytest.approx(1 / 6)
    assert tasks.walker_flip_reward(walker_physics) == pytest.approx(1 / 6)
    # com moving at exactly the run speed: move 1
    _set_walker(walker_physics, vx=8.0)
    assert tasks.walker_com_velocity(walker_physics) == pytest.approx(8.0, rel=1e-6)
    assert tasks.walker_run_reward(walker_physics) == pytest.approx(1.0, abs=1e-6)
    # upside down (pitch pi): upright term 0
    _set_walker(walker_physics, pitch=np.pi)
    assert tasks.walker_torso_upright(walker_physics) == pytest.approx(-1.0)


def _set_quadruped(physics, quat=(1, 0, 0, 0), z=0.6, vx=0.0):
    with physics.reset_context():
        physics.named.data.qpos["root"][:3] = (0, 0, z)
        physics.named.data.qpos["root"][3:] = np.asarray(quat, float) / np.linalg.norm(quat)
        physics.named.data.qvel["root"][0] = vx


def _quadruped_formula(physics, task):
    m, d = physics.model, physics.data
    torso = m.name2id("torso", "body")
    upright = tol(d.xmat[torso, 8], (1, INF), margin=2, value_at_margin=0, sigmoid="linear")
    if task == "stand":
        return upright
    if task == "jump":
        return upright * tol(d.subtree_com[torso, 2], (1.0, INF), margin=1.0, value_at_margin=0.5,
                             sigmoid="linear")
    v = {"walk": 0.5, "run": 5.0}[task]
    adr = m.sensor_adr[m.name2id("velocimeter", "sensor")]
    return upright * tol(d.sensordata[adr], (v, INF), margin=v, value_at_margin=0.5,
                         sigmoid="linear")


QUAD_STATES = [dict(), dict(quat=(0.9, 0.3, 0.1, 0), z=1.2, vx=0.3),
               dict(quat=(0.5, 0.5, 0.5, 0.5), z=1.6, vx=4.0), dict(quat=(0, 1, 0, 0), z=0.8),
               dict(quat=(0.95, 0, 0.2, 0.1), z=0.9, vx=6.0)]


@pytest.mark.parametrize("task", ["stand", "jump", "walk", "run"])
def test_quadruped_rewards_match_formula_and_dm_control(quadruped_physics, task):
    fn = {"stand": tasks.quadruped_stand_reward, "jump": tasks.quadruped_jump_reward,
          "walk": tasks.quadruped_walk_reward, "run": tasks.quadruped_run_reward}[task]
    values = []
    for st in QUAD_STATES:
        _set_quadruped(quadruped_physics, **st)
        ours = fn(quadruped_physics)
        assert ours == pytest.approx(_quadruped_formula(quadruped_physics, task), abs=1e-12)
        if task in ("walk", "run"):
            speed = {"walk": 0.5, "run": 5.0}[task]
            ref = dm_quadruped.Move(desired_speed=speed, random=0).get_reward(quadruped_physics)
            assert ours == pytest.approx(ref, abs=1e-12)
        if task == "stand":
            assert ours == pytest.approx(dm_quadruped._upright_reward(quadruped_physics))
        values.append(ours)
    assert len(set(np.round(values, 9))) > 2


def test_quadruped_known_values(quadruped_physics):
    _set_quadruped(quadruped_physics)                         # upright
    assert tasks.quadruped_stand_reward(quadruped_physics) == pytest.approx(1.0)
    s = np.sqrt(0.5)
    _set_quadruped(quadruped_physics, quat=(s, s, 0, 0))      # on its side: upright 0.5
    assert tasks.quadruped_stand_reward(quadruped_physics) == pytest.approx(0.5, abs=1e-9)
    _set_quadruped(quadruped_physics, quat=(0, 1, 0, 0))      # upside down
    assert tasks.quadruped_stand_reward(quadruped_physics) == pytest.approx(0.0, abs=1e-9)
    _set_quadruped(quadruped_physics, vx=0.25)                # half the walk speed: 0.75
    assert tasks.quadruped_walk_reward(quadruped_physics) == pytest.approx(0.75, abs=1e-6)
    _set_quadruped(quadruped_physics, z=2.0)                  # com high above 1.0: jump 1
    assert tasks.quadruped_jump_reward(quadruped_physics) == pytest.approx(1.0)


@pytest.mark.parametrize("suite,task,fn", [
    ("walker_mass", "walk", tasks.walker_walk_reward),
    ("walker_mass", "flip", tasks.walker_flip_reward),
    ("quadruped_damping", "jump", tasks.quadruped_jump_reward),
])
def test_env_reward_is_the_task_reward_summed_over_repeats(suite, task, fn):
    env = make_env(suite, task, 1, action_repeat=1, episode_frames=10)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        _, r, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert r == pytest.approx(fn(env.physics), abs=1e-12)
    env.close()


@pytest.mark.parametrize("suite,eid,task,domain,dm_task", [
    ("walker_mass", 2, "walk", "walker", "walk"),                       # scale 1.0
    ("quadruped_mass", 2, "run", "quadruped", "run"),                   # ctrlrange is not [-1, 1]
    ("walker_cheetah", 5, "walker_stand+cheetah_run", "cheetah", "run"),  # cheetah of mass 1.0
    ("walker_humanoid", 1, "walker_stand+humanoid_walk", "humanoid", "walk"),
])
def test_initial_states_and_steps_are_dm_controls(suite, eid, task, domain, dm_task):
    """Same seed, same actions: our env and dm_control's own task, with URLB's action scaling
    (``action_scale.Wrapper(-1, 1)``), agree on states and rewards."""
    from dm_control import suite as dm_suite
    from dm_control.suite.wrappers import action_scale
    env = make_env(suite, task, eid, pixels=False, obs_state=True, action_repeat=1)
    ref = action_scale.Wrapper(dm_suite.load(domain, dm_task, task_kwargs={"random": 11}),
                               minimum=-1.0, maximum=1.0)
    for _ in range(2):                                                  # two episodes in a row
        ref.reset()
        env.reset(seed=11) if _ == 0 else env.reset()
        np.testing.assert_allclose(env.physics.data.qpos, ref.physics.data.qpos, atol=1e-12)
        np.testing.assert_allclose(env.physics.data.qvel, ref.physics.data.qvel, atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(3):       # same actions: same physics and the suite's own reward
        a = rng.uniform(-1, 1, env.action_space.shape)
        _, r, *_ = env.step(a)
        ts = ref.step(a[:env.projector.native_dim])
        assert r == pytest.approx(ts.reward, abs=1e-12)
        np.testing.assert_allclose(env.physics.data.qpos, ref.physics.data.qpos, atol=1e-12)
    env.close()


# ---------------------------------------------------------------------------------------------
# Cheetah (dm_control run, URLB run_backward / flip / flip_backward) and humanoid (dm_control)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cheetah_physics():
    env = make_env("walker_cheetah", "walker_stand+cheetah_run", 5)     # cheetah of mass 1.0
    yield env.physics
    env.close()


@pytest.fixture(scope="module")
def humanoid_physics():
    env = make_env("walker_humanoid", "walker_stand+humanoid_stand", 1)
    yield env.physics
    env.close()


def _set_cheetah(physics, z=0.0, pitch=0.0, vx=0.0, wy=0.0):
    with physics.reset_context():
        physics.named.data.qpos["rootz"] = z
        physics.named.data.qpos["rooty"] = pitch
        physics.named.data.qvel["rootx"] = vx
        physics.named.data.qvel["rooty"] = wy


def _cheetah_formula(physics, task):
    m, d = physics.model, physics.data
    if task.startswith("flip"):
        value, target = d.subtree_angmom[m.name2id("torso", "body"), 1], 5.0
    else:
        value, target = d.sensordata[m.sensor_adr[m.name2id("torso_subtreelinvel", "sensor")]], 10.0
    if task.endswith("backward"):
        value = -value
    return tol(value, (target, INF), margin=target, value_at_margin=0, sigmoid="linear")


CHEETAH_FNS = {"run": tasks.cheetah_run_reward, "run_backward": tasks.cheetah_run_backward_reward,
               "flip": tasks.cheetah_flip_reward, "flip_backward": tasks.cheetah_flip_backward_reward}
CHEETAH_STATES = [dict(), dict(vx=4.0), dict(vx=12.0), dict(vx=-6.0, wy=1.0), dict(wy=3.0),
                  dict(wy=-0.8, pitch=0.5), dict(vx=-15.0, wy=-9.0), dict(vx=7.0, wy=6.0)]


@pytest.mark.parametrize("task", sorted(CHEETAH_FNS))
def test_cheetah_rewards_match_formula_and_dm_control(cheetah_physics, task):
    from dm_control.suite import cheetah as dm_cheetah
    values = []
    for st in CHEETAH_STATES:
        _set_cheetah(cheetah_physics, **st)
        ours = CHEETAH_FNS[task](cheetah_physics)
        assert ours == pytest.approx(_cheetah_formula(cheetah_physics, task), abs=1e-12)
        if task == "run":
            assert ours == pytest.approx(dm_cheetah.Cheetah(random=0).get_reward(cheetah_physics),
                                         abs=1e-12)
        values.append(ours)
    assert len(set(np.round(values, 9))) > 2          # the states really differ in reward


def test_cheetah_known_values(cheetah_physics):
    _set_cheetah(cheetah_physics)                                         # at rest: 0 everywhere
    assert all(fn(cheetah_physics) == pytest.approx(0.0, abs=1e-9) for fn in CHEETAH_FNS.values())
    _set_cheetah(cheetah_physics, vx=5.0)                                 # half the run speed
    assert tasks.cheetah_com_velocity(cheetah_physics) == pytest.approx(5.0, rel=1e-6)
    assert tasks.cheetah_run_reward(cheetah_physics) == pytest.approx(0.5, abs=1e-6)
    assert tasks.cheetah_run_backward_reward(cheetah_physics) == pytest.approx(0.0, abs=1e-9)
    _set_cheetah(cheetah_physics, vx=-10.0)
    assert tasks.cheetah_run_backward_reward(cheetah_physics) == pytest.approx(1.0, abs=1e-6)
    _set_cheetah(cheetah_physics, wy=-1.0)                                # spinning backwards
    L = tasks.cheetah_angular_momentum(cheetah_physics)
    assert -5 < L < 0
    assert tasks.cheetah_flip_backward_reward(cheetah_physics) == pytest.approx(-L / 5, abs=1e-9)
    assert tasks.cheetah_flip_reward(cheetah_physics) == pytest.approx(0.0, abs=1e-9)


def _set_humanoid(physics, z=1.5, quat=(1, 0, 0, 0), vx=0.0, vy=0.0, ctrl=0.0):
    with physics.reset_context():
        physics.named.data.qpos["root"][:3] = (0, 0, z)
        physics.named.data.qpos["root"][3:] = np.asarray(quat, float) / np.linalg.norm(quat)
        physics.named.data.qvel["root"][:2] = (vx, vy)
    physics.data.ctrl[:] = ctrl


HUMANOID_STATES = [dict(), dict(z=1.3, vx=0.5, ctrl=0.3), dict(z=0.6, quat=(0.7, 0.7, 0, 0)),
                   dict(vx=3.0, vy=4.0, ctrl=-0.8), dict(z=1.4, quat=(0.95, 0, 0.3, 0), vx=1.2),
                   dict(z=1.7, vx=12.0, ctrl=np.linspace(-1, 1, 21))]


@pytest.mark.parametrize("task,speed", [("stand", 0), ("walk", 1), ("run", 10)])
def test_humanoid_rewards_match_dm_control(humanoid_physics, task, speed):
    from dm_control.suite import humanoid as dm_humanoid
    fn = {"stand": tasks.humanoid_stand_reward, "walk": tasks.humanoid_walk_reward,
          "run": tasks.humanoid_run_reward}[task]
    ref = dm_humanoid.Humanoid(move_speed=speed, pure_state=False, random=0)
    values = []
    for st in HUMANOID_STATES:
        _set_humanoid(humanoid_physics, **st)
        ours = fn(humanoid_physics)
        assert ours == pytest.approx(ref.get_reward(humanoid_physics), abs=1e-12)
        values.append(ours)
    assert len(set(np.round(values, 9))) > 2


def test_humanoid_known_values(humanoid_physics):
    _set_humanoid(humanoid_physics, z=1.5)                # upright, head above 1.4, still, no control
    assert tasks.humanoid_head_height(humanoid_physics) > 1.4
    assert tasks.humanoid_stand_reward(humanoid_physics) == pytest.approx(1.0)
    assert tasks.humanoid_walk_reward(humanoid_physics) == pytest.approx(1 / 6)
    _set_humanoid(humanoid_physics, z=1.5, ctrl=1.0)      # full control: small_control = 4/5
    assert tasks.humanoid_stand_reward(humanoid_physics) == pytest.approx(0.8)
