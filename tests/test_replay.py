"""Replay: windows stay inside committed episodes, eviction, restart, state rollback, prefetch."""
import threading

import numpy as np
import pytest
import torch

from dreamer_peac.replay import Replay, ReplayError

# Every step records who wrote it, so a window can be checked against the truth.
SPEC = {
    "image": ((3, 4, 4), np.uint8),
    "action": ((2,), np.float32),
    "reward": ((), np.float32),
    "embodiment_id": ((), np.int64),
    "ep": ((), np.int64),       # global episode number
    "t": ((), np.int64),        # step index inside the episode
    "worker": ((), np.int64),
}


def pixel(ep, t):
    return (ep * 31 + t * 7) % 251


def make_step(ep, t, worker):
    return {"image": np.full((3, 4, 4), pixel(ep, t), np.uint8),
            "action": np.array([ep, t], np.float32), "reward": np.float32(t * 0.5),
            "embodiment_id": np.int64(worker % 2), "ep": ep, "t": t, "worker": worker,
            "is_first": t == 0}


def add_episode(replay, ep, length, worker=0):
    for t in range(length):
        replay.add(make_step(ep, t, worker), worker=worker)


def check_windows(batch, length):
    """Each window: one episode, consecutive steps, data that was written for exactly those steps."""
    ep, t, w = batch["ep"], batch["t"], batch["worker"]
    assert ep.shape == t.shape == (len(ep), length)
    assert (ep == ep[:, :1]).all(), "a window crosses an episode boundary"
    assert (w == w[:, :1]).all(), "a window mixes workers"
    assert (np.diff(t, axis=1) == 1).all(), "a window is not contiguous"
    first = t == 0
    first[:, 0] = True                      # every window starts a sequence (official replay)
    np.testing.assert_array_equal(batch["is_first"], first)
    np.testing.assert_array_equal(batch["image"][:, :, 0, 0, 0], pixel(ep, t))
    np.testing.assert_array_equal(batch["action"][..., 0], ep)
    np.testing.assert_array_equal(batch["embodiment_id"], w % 2)


def test_interleaved_workers_windows_are_coherent(tmp_path):
    rng = np.random.default_rng(0)
    replay = Replay(tmp_path, SPEC, capacity=500, seed=1)
    # 3 workers, random episode lengths, steps interleaved at random; the ring wraps several times
    lengths = {w: list(rng.integers(5, 60, size=15)) for w in range(3)}
    cursor = {w: [0, 0] for w in range(3)}      # (episode slot, step)
    ep_ids = {}
    active = [0, 1, 2]
    while active:
        w = int(rng.choice(active))
        slot, t = cursor[w]
        ep = ep_ids.setdefault((w, slot), len(ep_ids))
        replay.add(make_step(ep, t, w), worker=w)
        t += 1
        if t == lengths[w][slot]:
            slot, t = slot + 1, 0
            if slot == len(lengths[w]):
                active.remove(w)
        cursor[w] = [slot, t]
        if len(replay) and rng.random() < 0.02:
            for length in (1, 5, 20):
                if replay.ready(length):
                    check_windows(replay.sample(16, length), length)
    replay.flush()
    assert replay.total_steps == sum(int(x) for v in lengths.values() for x in v)
    assert len(replay) <= 500
    for length in (1, 5, 20, 50):
        if replay.ready(length):
            check_windows(replay.sample(64, length), length)
    replay.close()


def test_window_from_episode_start_has_is_first_only_at_zero(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=100, seed=0)
    add_episode(replay, 0, 10)
    replay.flush()
    batch = replay.sample(50, 10)          # the only window: the whole episode
    assert batch["is_first"][:, 0].all() and not batch["is_first"][:, 1:].any()
    np.testing.assert_array_equal(batch["t"], np.tile(np.arange(10), (50, 1)))


def test_every_window_starts_with_is_first(tmp_path):
    """Official dreamer_replay.py:139-140: a sampled chunk is a sequence start (the RSSM resets and the
    action that led into the window is masked), also where the window starts mid-episode."""
    replay = Replay(tmp_path, SPEC, capacity=100, seed=0)
    add_episode(replay, 0, 30)
    replay.flush()
    batch = replay.sample(64, 5)
    assert (batch["t"][:, 0] > 0).any()                      # some windows start mid-episode
    assert batch["is_first"][:, 0].all() and not batch["is_first"][:, 1:].any()


def test_not_ready_and_short_episodes_are_never_sampled(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=100, seed=0)
    assert not replay.ready(1)
    add_episode(replay, 0, 8)              # still in the RAM buffer: not committed
    assert len(replay) == 0 and not replay.ready(1)
    with pytest.raises(ReplayError, match="no committed episode"):
        replay.sample(2, 5)
    add_episode(replay, 1, 20)             # commits episode 0
    assert len(replay) == 8 and replay.ready(8) and not replay.ready(9)
    replay.flush()
    batch = replay.sample(200, 10)
    assert (batch["ep"] == 1).all()         # episode 0 (8 steps) holds no 10-step window
    with pytest.raises(ReplayError):
        replay.sample(2, 21)


def test_uniform_over_windows(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=1000, seed=0)
    add_episode(replay, 0, 10)             # 1 window of 10
    add_episode(replay, 1, 19)             # 10 windows of 10
    replay.flush()
    share = (replay.sample(20000, 10)["ep"][:, 0] == 0).mean()
    assert abs(share - 1 / 11) < 0.01


def test_eviction_by_capacity_oldest_first(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=100, seed=0)
    for ep in range(5):
        add_episode(replay, ep, 30)
    replay.flush()
    # [0,30) [30,60) [60,90); ep3 does not fit before the end: goes to 0 and evicts ep0; ep4 evicts ep1
    assert len(replay) == 90 and replay.num_episodes == 3 and replay.total_steps == 150
    batch = replay.sample(500, 30)
    assert set(np.unique(batch["ep"])) == {2, 3, 4}
    check_windows(batch, 30)


def test_episode_longer_than_buffer_is_committed_in_fragments(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=100, seed=0, max_buffer=16)
    add_episode(replay, 0, 40)
    replay.flush()
    assert len(replay) == 40 and replay.num_episodes == 3        # 16 + 16 + 8
    batch = replay.sample(100, 16)
    assert (np.diff(batch["t"], axis=1) == 1).all()
    # fragments are not episode starts: is_first only where every window starts (column 0)
    assert batch["is_first"][:, 0].all() and not batch["is_first"][:, 1:].any()


def test_reopen_after_restart_gives_same_state_and_samples(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=300, seed=3)
    for ep in range(12):
        add_episode(replay, ep, 25 + ep, worker=ep % 2)
    replay.flush()
    sd = replay.state_dict()
    assert len(str(sd)) < 10_000            # no frame data in it
    expected = replay.sample(8, 20)
    n, steps = len(replay), replay.total_steps
    replay.close()

    reopened = Replay(tmp_path, SPEC, capacity=300, seed=99)
    assert len(reopened) == n and reopened.total_steps == steps    # the index on disk
    reopened.load_state_dict(sd)
    got = reopened.sample(8, 20)
    for k in expected:
        np.testing.assert_array_equal(got[k], expected[k])
    check_windows(got, 20)


def test_commits_after_state_dict_are_discarded_on_load(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=200, seed=0)
    for ep in range(6):
        add_episode(replay, ep, 30)
    replay.flush()
    sd = replay.state_dict()
    before = {"len": len(replay), "total": replay.total_steps}
    # after the "checkpoint": more episodes, which wrap the ring and overwrite the oldest ones
    for ep in range(100, 104):
        add_episode(replay, ep, 30)
    replay.flush()
    replay.close()

    resumed = Replay(tmp_path, SPEC, capacity=200, seed=0)
    info = resumed.load_state_dict(sd)
    # ep100..103 wrapped to the start of the ring and overwrote ep0..3: only ep4, ep5 survive
    assert info == {"discarded_newer": 4, "lost_overwritten": 4}
    assert resumed.num_episodes == 2
    assert resumed.total_steps == before["total"]
    eps = np.unique(resumed.sample(1000, 30)["ep"])
    assert eps.max() < 100, "data committed after the checkpoint leaked into the resumed run"
    check_windows(resumed.sample(200, 30), 30)
    assert len(resumed) == before["len"] - 30 * info["lost_overwritten"]
    # new data after the resume goes on from the checkpoint's write position, still coherent
    for ep in range(200, 204):
        add_episode(resumed, ep, 30)
    resumed.flush()
    check_windows(resumed.sample(300, 30), 30)
    assert not (np.unique(resumed.sample(1000, 1)["ep"]) // 100 == 1).any()
    resumed.close()
    # the rollback is on disk too
    again = Replay(tmp_path, SPEC, capacity=200, seed=0)
    assert not (np.unique(again.sample(1000, 1)["ep"]) // 100 == 1).any()


def test_load_state_dict_drops_buffered_steps(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=200, seed=0)
    add_episode(replay, 0, 30)
    replay.flush()
    sd = replay.state_dict()
    add_episode(replay, 1, 30)             # buffered only
    replay.load_state_dict(sd)
    replay.flush()
    assert len(replay) == 30 and set(np.unique(replay.sample(100, 1)["ep"])) == {0}


def test_crash_during_commit_never_exposes_overwritten_data(tmp_path, monkeypatch):
    replay = Replay(tmp_path, SPEC, capacity=100, seed=0)
    for ep in range(3):
        add_episode(replay, ep, 30)
    replay.flush()

    def crash(*_):
        raise OSError("simulated crash while writing")

    monkeypatch.setattr(replay, "_sync_range", crash)
    add_episode(replay, 3, 30)
    with pytest.raises(OSError):
        replay.flush()                      # ep3 goes to [0, 30): ep0 is evicted, then the crash
    reopened = Replay(tmp_path, SPEC, capacity=100, seed=0)
    eps = set(np.unique(reopened.sample(500, 30)["ep"]))
    assert eps == {1, 2}                     # neither the evicted ep0 nor the unfinished ep3
    check_windows(reopened.sample(100, 30), 30)


def test_load_state_from_another_storage_is_refused(tmp_path):
    a = Replay(tmp_path / "a", SPEC, capacity=100, seed=0)
    b = Replay(tmp_path / "b", SPEC, capacity=100, seed=0)
    with pytest.raises(ReplayError, match="another storage"):
        b.load_state_dict(a.state_dict())


def test_reopen_with_other_spec_or_capacity_raises(tmp_path):
    Replay(tmp_path, SPEC, capacity=100).close()
    with pytest.raises(ReplayError, match="capacity"):
        Replay(tmp_path, SPEC, capacity=200)
    other = dict(SPEC, action=((3,), np.float32))
    with pytest.raises(ReplayError, match="'action'"):
        Replay(tmp_path, other, capacity=100)
    with pytest.raises(ReplayError, match="'skill'"):
        Replay(tmp_path, dict(SPEC, skill=((50,), np.float32)), capacity=100)


def test_bad_steps_raise_clear_errors(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=100)
    step = make_step(0, 0, 0)
    with pytest.raises(KeyError, match="reward"):
        replay.add({k: v for k, v in step.items() if k != "reward"})
    with pytest.raises(ValueError, match="shape"):
        replay.add(dict(step, action=np.zeros(3, np.float32)))
    with pytest.raises(TypeError, match="image"):
        replay.add(dict(step, image=np.zeros((3, 4, 4), np.float32)))   # float frames into uint8


def test_add_copies_the_callers_arrays(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=100)
    frame = np.zeros((3, 4, 4), np.uint8)
    for t in range(5):
        frame[:] = t                         # an env that reuses its observation buffer
        replay.add(dict(make_step(0, t, 0), image=frame, reward=t))   # python int reward is fine
    replay.flush()
    np.testing.assert_array_equal(replay.sample(1, 5)["image"][0, :, 0, 0, 0], np.arange(5))


def test_two_million_step_capacity_is_sparse(tmp_path):
    spec = {"image": ((3, 64, 64), np.uint8), "action": ((6,), np.float32)}
    replay = Replay(tmp_path, spec, capacity=2_000_000)
    path = tmp_path / "image.bin"
    assert path.stat().st_size == 2_000_000 * 12288          # 24.6 GB apparent size
    assert path.stat().st_blocks * 512 < 64 * 2**20           # almost nothing on disk
    for t in range(100):
        replay.add({"image": np.full((3, 64, 64), t, np.uint8), "action": np.zeros(6, np.float32),
                    "is_first": t == 0})
    replay.flush()
    batch = replay.sample(4, 50)
    assert (np.diff(batch["image"][:, :, 0, 0, 0].astype(int), axis=1) == 1).all()
    replay.close()


def test_prefetch_iterator_yields_tensors_during_concurrent_adds(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=400, seed=0)
    ds = replay.dataset(batch=6, length=12, device="cpu", prefetch=2)
    with pytest.raises(ReplayError):
        next(ds)                             # nothing committed yet
    for ep in range(4):
        add_episode(replay, ep, 20)
    replay.flush()
    ds = replay.dataset(batch=6, length=12, device="cpu", prefetch=2)
    stop = threading.Event()

    def writer():                            # commits (with ring wrap and eviction) while sampling
        ep = 10
        while not stop.is_set() and ep < 200:
            add_episode(replay, ep, int(12 + ep % 9), worker=1)
            ep += 1

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        for _ in range(40):
            batch = next(ds)
            assert set(batch) == set(SPEC) | {"is_first"}
            assert all(isinstance(v, torch.Tensor) for v in batch.values())
            assert batch["image"].shape == (6, 12, 3, 4, 4) and batch["image"].dtype == torch.uint8
            assert batch["is_first"].dtype == torch.bool
            assert batch["action"].dtype == torch.float32 and batch["action"].shape == (6, 12, 2)
            check_windows({k: v.numpy() for k, v in batch.items()}, 12)
    finally:
        stop.set()
        thread.join()
    replay.close()
    assert not ds._thread.is_alive()


def test_sampling_rng_is_seeded(tmp_path):
    out = []
    for name in ("a", "b"):
        replay = Replay(tmp_path / name, SPEC, capacity=200, seed=7)
        for ep in range(4):
            add_episode(replay, ep, 30)
        replay.flush()
        out.append(replay.sample(16, 10)["ep"])
    np.testing.assert_array_equal(out[0], out[1])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_prefetch_to_cuda_uses_pinned_memory(tmp_path):
    replay = Replay(tmp_path, SPEC, capacity=200, seed=0)
    for ep in range(3):
        add_episode(replay, ep, 30)
    replay.flush()
    ds = replay.dataset(4, 10, device="cuda", prefetch=2)
    batch = next(ds)
    assert all(v.is_cuda for v in batch.values())
    check_windows({k: v.cpu().numpy() for k, v in batch.items()}, 10)
    replay.close()
