"""walker_length / cheetah_torso_length: MJCF edits, measured in the compiled model, run once."""
import numpy as np
import pytest

from envs import dmc, get_suite, make_env, morph

FAST = dict(pixels=False, obs_state=True, episode_frames=8)


def _model(suite, eid):
    spec = get_suite(suite)
    env = make_env(suite, spec.pretrain_task, eid, **FAST)
    return env


@pytest.fixture(scope="module")
def standard():
    """dm_control's unedited walker and cheetah (mass 1.0 embodiments of walker_cheetah)."""
    envs_ = {"walker": make_env("walker_cheetah", "walker_stand+cheetah_run", 4, **FAST),
             "cheetah": make_env("walker_cheetah", "walker_stand+cheetah_run", 5, **FAST)}
    yield {k: e.physics for k, e in envs_.items()}
    for e in envs_.values():
        e.close()


def test_registry_lengths_span_half_to_double():
    s = get_suite("walker_length")
    assert s.param == "foot_length" and s.tasks == ("stand", "walk", "run", "flip")
    vals = [e.params["foot_length"] for e in s.embodiments]
    assert min(vals) == 0.5 and max(vals) == 2.0 and 1.0 in vals and s.num_train == 5
    c = get_suite("cheetah_torso_length")
    assert c.param == "torso_length" and c.tasks == ("run", "run_backward", "flip", "flip_backward")
    assert c.camera == 0 and c.action_dim == 6 and len(c.unseen_ids) == 4
    with pytest.raises(ValueError, match=r"unknown foot_length 0\.3.*valid values.*0\.5"):
        s.embodiment_by_scale(0.3)


@pytest.mark.parametrize("eid", range(9))
def test_walker_foot_sole_is_edited_in_the_compiled_model(standard, eid):
    spec = get_suite("walker_length")
    f = spec.embodiment(eid).params["foot_length"]
    env = _model("walker_length", eid)
    m, m0 = env.physics.named.model, standard["walker"].named.model
    # capsule (radius, half-length): the half-length scales, the radius does not
    np.testing.assert_allclose(m.geom_size["left_foot"][:2], [0.05, 0.1 * f], atol=1e-12)
    np.testing.assert_allclose(m.geom_size["right_foot"], m0.geom_size["right_foot"])
    # the heel stays: centre at -0.1 + 0.1 f along the foot's x axis
    np.testing.assert_allclose(m.geom_pos["left_foot"], [-0.1 + 0.1 * f, 0, 0], atol=1e-12)
    # mass follows the capsule volume (density 1000): pi r^2 (2h) + 4/3 pi r^3
    r, h = 0.05, 0.1 * f
    assert m.body_mass["left_foot"] == pytest.approx(1000 * np.pi * r * r * (2 * h + 4 * r / 3),
                                                     rel=1e-9)
    others = [b for b in range(env.physics.model.nbody)
              if env.physics.model.id2name(b, "body") != "left_foot"]
    np.testing.assert_allclose(env.physics.model.body_mass[others],
                               standard["walker"].model.body_mass[others])
    if f != 1.0:
        assert m.body_inertia["left_foot"][1] != pytest.approx(m0.body_inertia["left_foot"][1])
    env.close()


@pytest.mark.parametrize("eid", range(9))
def test_cheetah_torso_is_edited_in_the_compiled_model(standard, eid):
    spec = get_suite("cheetah_torso_length")
    L = spec.embodiment(eid).params["torso_length"]
    env = _model("cheetah_torso_length", eid)
    m, m0 = env.physics.named.model, standard["cheetah"].named.model
    np.testing.assert_allclose(m.geom_size["torso"][:2], [0.046, 0.5 * L], atol=1e-12)
    np.testing.assert_allclose(m.body_pos["bthigh"], [-0.5 * L, 0, 0], atol=1e-12)
    np.testing.assert_allclose(m.body_pos["fthigh"], [0.5 * L, 0, 0], atol=1e-12)
    # the head keeps its 0.1 offset in front of the torso's front end
    np.testing.assert_allclose(m.geom_pos["head"][[0, 2]], [0.5 * L + 0.1, 0.1], atol=1e-12)
    # legs unchanged; the torso body's mass follows its length (uniform density, 14 kg at L = 1)
    for leg in ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"):
        assert m.body_mass[leg] == pytest.approx(m0.body_mass[leg], rel=1e-9)
    torso_mass = m.body_mass["torso"]
    if L == 1.0:
        np.testing.assert_allclose(env.physics.model.body_mass, standard["cheetah"].model.body_mass,
                                   rtol=1e-12)
        np.testing.assert_allclose(env.physics.model.body_inertia,
                                   standard["cheetah"].model.body_inertia, rtol=1e-9)
    else:
        assert (torso_mass > m0.body_mass["torso"]) == (L > 1.0)
    env.close()


def test_a_longer_cheetah_moves_differently():
    """Same seed and actions: the edit changes the dynamics (and an embodiment keeps its own)."""
    out = {}
    for eid in (0, 2, 4):
        env = _model("cheetah_torso_length", eid)
        env.reset(seed=3)
        for _ in range(3):
            env.step(np.full(6, 0.5))
        out[eid] = env.physics.data.qpos.copy()
        env.close()
    assert not np.allclose(out[0], out[2]) and not np.allclose(out[4], out[2])


def test_mjcf_edit_runs_once_per_embodiment(monkeypatch):
    calls = []
    real = morph.XML_EDITORS["foot_length"]

    def counting(xml, value):
        calls.append(value)
        return real(xml, value)
    monkeypatch.setitem(dmc.XML_EDITORS, "foot_length", counting)
    dmc._model_xml.cache_clear()
    try:
        for _ in range(2):                                   # two builds, three resets each
            env = _model("walker_length", 3)
            for seed in range(3):
                env.reset(seed=seed)
            env.close()
        assert calls == [1.5]
        env = _model("walker_length", 4)                     # another embodiment: its own edit
        env.close()
        assert calls == [1.5, 2.0]
    finally:
        dmc._model_xml.cache_clear()                         # no counting editor left in the cache


@pytest.mark.parametrize("editor,bad", [("foot_length", 0.0), ("torso_length", 9.0)])
def test_bad_length_factor_is_refused(editor, bad):
    from dm_control.suite import common
    xml = common.read_model("walker.xml" if editor == "foot_length" else "cheetah.xml")
    with pytest.raises(ValueError, match=rf"{editor} factor .* outside \[0\.1, 5\.0\]"):
        morph.XML_EDITORS[editor](xml, bad)
