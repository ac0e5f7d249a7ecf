"""The registry is the paper's table; bad input fails early with the valid choices."""
import numpy as np
import pytest

import envs
from envs import dmc as dmc_module
from envs import get_suite, list_suites, make_env
from envs.actions import ActionProjector

TABLE = {   # PEAC appendix table
    "walker_mass": ("mass", [0.2, 0.6, 1.0, 1.4, 1.8], [0.4, 0.8, 1.2, 1.6]),
    "quadruped_mass": ("mass", [0.4, 0.8, 1.0, 1.4], [0.6, 1.2]),
    "quadruped_damping": ("damping", [0.2, 0.6, 1.0, 1.4, 1.8], [0.4, 0.8, 1.2, 1.6]),
}


@pytest.mark.parametrize("name", sorted(TABLE))
def test_dmc_suites_match_the_paper_table(name):
    param, train, unseen = TABLE[name]
    s = get_suite(name)
    assert s.kind == "dmc" and s.param == param
    assert s.num_train == len(train)
    assert s.train_ids == list(range(len(train)))
    assert s.unseen_ids == list(range(len(train), len(train) + len(unseen)))   # unseen follow
    assert [s.embodiment(i).params[param] for i in s.train_ids] == train
    assert [s.embodiment(i).params[param] for i in s.unseen_ids] == unseen
    assert all(s.embodiment(i).train for i in s.train_ids)
    assert not any(s.embodiment(i).train for i in s.unseen_ids)
    assert s.embodiment_by_scale(unseen[0]).id == len(train)
    assert s.resolve_ids("train") == s.train_ids and s.resolve_ids("unseen") == s.unseen_ids
    assert s.resolve_ids("all") == s.train_ids + s.unseen_ids
    assert s.resolve_ids("0,2") == [0, 2] and s.resolve_ids([1]) == [1]


def test_tasks_cameras_and_robosuite_entries():
    assert get_suite("walker_mass").tasks == ("stand", "walk", "run", "flip")
    assert get_suite("quadruped_mass").tasks == ("stand", "walk", "run", "jump")
    assert get_suite("walker_mass").camera == 0 and get_suite("quadruped_damping").camera == 2
    assert get_suite("walker_mass").action_dim == 6 and get_suite("quadruped_mass").action_dim == 12
    for name, task, dim in [("robosuite_door", "door", 7), ("robosuite_lift", "lift", 7),
                            ("robosuite_peg_in_hole", "peg_in_hole", 12)]:
        s = get_suite(name)
        assert s.kind == "robosuite" and s.tasks == (task,) and s.action_dim == dim
        assert [s.embodiment(i).robot for i in s.train_ids] == ["Panda", "IIWA", "Kinova3"]
        assert [s.embodiment(i).robot for i in s.unseen_ids] == ["Jaco"]
        assert s.unseen_ids == [3]
    dmc = set(TABLE) | {"walker_length", "cheetah_torso_length", "walker_cheetah",
                        "walker_humanoid"}
    assert dmc <= set(list_suites("dmc"))          # other kinds (A1, ...) may add suites of their own
    assert {"robosuite_door", "robosuite_lift", "robosuite_peg_in_hole"} <= set(list_suites())


def test_action_projector_two_sizes():
    p = ActionProjector(native_dim=4, unified_dim=7)
    u = np.arange(7, dtype=np.float32)
    np.testing.assert_array_equal(p.to_native(u), [0, 1, 2, 3])
    np.testing.assert_array_equal(p.to_unified(np.array([1., 2, 3, 4])), [1, 2, 3, 4, 0, 0, 0])
    batch = np.ones((5, 7))
    assert p.to_native(batch).shape == (5, 4)
    assert p.to_unified(np.ones((2, 3, 4))).shape == (2, 3, 7)
    np.testing.assert_array_equal(p.to_native(p.to_unified(np.array([.5, -.5, .1, .2]))),
                                  [.5, -.5, .1, .2])
    q = ActionProjector(7, 7)
    assert q.identity and q.to_native(u) is not None and q.to_native(u).shape == (7,)
    with pytest.raises(ValueError, match="exceeds"):
        ActionProjector(8, 7)
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        p.to_native(np.zeros(4))


@pytest.fixture
def no_simulation(monkeypatch):
    """Fails the test if a model is built or a physics step runs."""
    def fail(*a, **k):
        raise AssertionError("a model was built before the input was validated")
    import dataclasses
    for name, dom in list(dmc_module.DOMAINS.items()):
        monkeypatch.setitem(dmc_module.DOMAINS, name, dataclasses.replace(dom, xml=fail))
    monkeypatch.setattr(dmc_module, "_model_xml", fail)     # the cached MJCF text, too


@pytest.mark.parametrize("args,kw,pattern", [
    (("walker_masss", "walk", 0), {}, r"unknown suite 'walker_masss'.*walker_mass"),
    (("walker_mass", "jump", 0), {}, r"unknown task 'jump'.*\['stand', 'walk', 'run', 'flip'\]"),
    (("walker_mass", "walk", 9), {}, r"unknown embodiment id 9.*0\.\.8.*unseen \[5, 6, 7, 8\]"),
    (("walker_mass", "walk", -1), {}, r"unknown embodiment id -1"),
    (("quadruped_mass", "walk", 6), {}, r"unknown embodiment id 6.*0\.\.5"),
    (("walker_mass", "walk", 0), {"image_size": 0}, r"image_size.*got 0"),
    (("walker_mass", "walk", 0), {"image_size": 64.0}, r"image_size.*got 64\.0"),
    (("walker_mass", "walk", 0), {"camera": "side"}, r"camera.*'side'"),
    (("walker_mass", "walk", 0), {"episode_frames": 999}, r"episode_frames.*multiple.*999"),
    (("walker_mass", "walk", 0), {"action_repeat": 0}, r"action_repeat.*0"),
    (("walker_mass", "walk", 0), {"shadowsize": -1}, r"shadowsize.*-1"),
    (("walker_length", "jump", 0), {}, r"unknown task 'jump'.*'flip'"),
    (("cheetah_torso_length", "stand", 0), {}, r"unknown task 'stand'.*'run_backward'"),
    (("walker_cheetah", "walker_stand+humanoid_run", 0), {}, r"names no robot.*\['walker', 'cheetah'\]"),
    (("walker_humanoid", "walker_stand+humanoid_flip", 1), {}, r"unknown humanoid task 'flip'"),
    (("walker_humanoid", "walker_stand+humanoid_stand", 2), {}, r"unknown embodiment id 2.*0\.\.1"),
])
def test_bad_input_raises_before_simulation(no_simulation, args, kw, pattern):
    with pytest.raises(ValueError, match=pattern):
        make_env(*args, **kw)


def test_bad_scale_and_selection():
    s = get_suite("walker_mass")
    with pytest.raises(ValueError, match=r"unknown mass 0\.5.*\[0\.2, 0\.6"):
        s.embodiment_by_scale(0.5)
    with pytest.raises(ValueError, match="cannot read embodiment selection 'foo'"):
        s.resolve_ids("foo")
    with pytest.raises(ValueError, match="unknown embodiment id 12"):
        s.resolve_ids("0,12")


def test_bad_camera_and_size_need_the_model_but_no_step():
    with pytest.raises(ValueError, match=r"camera 2 does not exist.*0\.\.1"):
        make_env("walker_mass", "walk", 0, camera=2)
    with pytest.raises(ValueError, match=r"image_size 4096.*1\.\.\d+"):
        make_env("walker_mass", "walk", 0, image_size=4096)


def test_robosuite_dispatch_is_lazy(monkeypatch):
    import sys
    import types
    calls = {}
    fake = types.ModuleType("envs.robosuite_env")

    def make_robosuite_env(suite_spec, embodiment_spec, task, **kw):
        calls.update(suite=suite_spec.name, emb=embodiment_spec.robot, task=task, **kw)
        return "env"
    fake.make_robosuite_env = make_robosuite_env
    monkeypatch.setitem(sys.modules, "envs.robosuite_env", fake)
    assert make_env("robosuite_lift", "lift", 3, seed=5, reward_free=True) == "env"
    assert calls["suite"] == "robosuite_lift" and calls["emb"] == "Jaco" and calls["task"] == "lift"
    assert calls["seed"] == 5 and calls["reward_free"] is True and calls["image_size"] == 64
    assert "action_repeat" not in calls and "episode_frames" not in calls   # the module's defaults
    make_env("robosuite_door", "door", 0, action_repeat=3, episode_frames=300)
    assert calls["action_repeat"] == 3 and calls["episode_frames"] == 300
    with pytest.raises(ValueError, match="unknown task 'door'"):
        make_env("robosuite_lift", "door", 0)
