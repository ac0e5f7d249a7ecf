"""The vector env returns exactly what the single envs return."""
import functools

import numpy as np
import pytest

from envs import make_env
from envs.vector import VectorEnv, VectorEnvError

KW = dict(episode_frames=8)   # 4 agent steps


def _fns():
    return [functools.partial(make_env, "walker_mass", "walk", eid, **KW) for eid in (0, 6)]


@pytest.fixture(scope="module")
def vec():
    v = VectorEnv(_fns())
    yield v
    v.close()


def test_vector_matches_single_envs(vec):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (4, 2, 6)).astype(np.float32)
    obs, infos = vec.reset(seeds=[3, 4])
    assert obs["image"].shape == (2, 3, 64, 64) and obs["image"].dtype == np.uint8
    np.testing.assert_array_equal(obs["embodiment_id"], [0, 6])
    assert [i["embodiment_id"] for i in infos] == [0, 6]
    seq = [(obs["image"].copy(), None, None, None)]
    for a in actions:
        o, r, te, tr, inf = vec.step(a)
        seq.append((o["image"], r, tr, inf))
    assert seq[-1][2].all() and not seq[-2][2].any()
    for k, fn in enumerate(_fns()):
        env = fn()
        o, _ = env.reset(seed=[3, 4][k])
        np.testing.assert_array_equal(o["image"], seq[0][0][k])
        for t, a in enumerate(actions):
            o, r, te, tr, inf = env.step(a[k])
            np.testing.assert_array_equal(o["image"], seq[t + 1][0][k])
            assert r == seq[t + 1][1][k] and tr == seq[t + 1][2][k]
            assert inf == seq[t + 1][3][k]
        env.close()


def test_partial_reset_and_errors(vec):
    vec.reset(seeds=[0, 1])
    for _ in range(4):
        _, _, _, trunc, _ = vec.step(np.zeros((2, 6)))
    assert trunc.all()
    with pytest.raises(VectorEnvError, match=r"(?s)worker 0.*call reset"):
        vec.step(np.zeros((2, 6)))               # no auto-reset: the caller must reset
    before = vec.reset(seeds=[None, None], mask=[False, True])[0]["image"].copy()
    obs0, info0 = vec.reset_one(0, seed=5)
    assert info0["embodiment_id"] == 0 and obs0["image"].shape == (3, 64, 64)
    single = make_env("walker_mass", "walk", 0, **KW)
    np.testing.assert_array_equal(single.reset(seed=5)[0]["image"], obs0["image"])
    single.close()
    o, r, te, tr, _ = vec.step(np.zeros((2, 6)))
    assert not tr.any() and o["image"].shape == (2, 3, 64, 64)
    assert not np.shares_memory(o["image"], before)      # copy=True: fresh arrays


def test_worker_construction_error_is_reported():
    bad = [functools.partial(make_env, "walker_mass", "walk", 42)]
    with pytest.raises(VectorEnvError, match="unknown embodiment id 42"):
        VectorEnv(bad)
