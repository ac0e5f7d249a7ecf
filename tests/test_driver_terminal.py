"""Terminations reach replay: a terminated episode's final record has is_terminal=True, a time limit
(truncated) does not, so a discount head (model.discount_head) learns falls and not time limits."""
import gymnasium as gym
import numpy as np
import torch

from dreamer_peac.driver import Collector, EnvSlots


class Toy(gym.Env):
    """Episodes end after 3 steps: terminated when the embodiment id is 0, truncated when it is 1."""

    def __init__(self, eid):
        self.eid = eid
        self.observation_space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (2,), np.float32)})
        self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, seed=None, options=None):
        self.t = 0
        return {"state": np.zeros(2, np.float32)}, {}

    def step(self, action):
        self.t += 1
        end = self.t == 3
        return {"state": np.full(2, self.t, np.float32)}, 1.0, end and self.eid == 0, end and self.eid == 1, {}


def policy(obs, state):
    return {"action": torch.zeros(obs["state"].shape[0], 1)}, state


def test_final_record_marks_termination_not_truncation():
    slots = EnvSlots(Toy, [[0], [1]], seed=0)
    col = Collector(slots, 1, torch.device("cpu"))
    col.begin()
    records = []
    for _ in range(3):
        recs, finished = col.step(policy)
        records += recs
    assert len(finished) == 2
    by_slot = {s: [r for i, r in records if i == s] for s in (0, 1)}
    assert [bool(r["is_terminal"]) for r in by_slot[0]] == [False, False, False, True]
    assert not any(bool(r["is_terminal"]) for r in by_slot[1])
    slots.close()


def test_unused_action_dims_are_stored_as_zeros():
    """Mixed-robot suites: a robot with n native dims gets zeros in the rest of the stored action, as the
    official replay (CEURL dreamer_pretrain.py:250-251)."""
    slots = EnvSlots(Toy, [[0], [1]], seed=0, action_dims={0: 1, 1: 0})
    col = Collector(slots, 1, torch.device("cpu"))
    col.begin()
    ones = lambda obs, state: ({"action": torch.ones(obs["state"].shape[0], 1)}, state)
    records = []
    for _ in range(3):
        recs, _ = col.step(ones)
        records += recs
    for slot, rec in records:
        if not rec["is_first"]:
            assert rec["action"][0] == (1.0 if slot == 0 else 0.0)
    slots.close()
