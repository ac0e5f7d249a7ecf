"""Learning checks (slow marker): run with `python -m pytest -q -m slow`.

Small model, CPU budgets of a few minutes. They check that learning happens, not final scores.
"""
import json
from pathlib import Path

import numpy as np
import pytest

from dreamer_peac.cli import main

pytestmark = pytest.mark.slow

COMMON = ["preset=small", "logger.progress=false", "logger.tensorboard=false", "train.snapshot_frames=[]",
          "train.replay_capacity=100000"]


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def first_last(metrics, key, n=2):
    vals = [m[key] for m in metrics if key in m]
    assert len(vals) >= 2 * n, f"too few {key} values: {vals}"
    return float(np.mean(vals[:n])), float(np.mean(vals[-n:]))


HALF_LOG_2PI = 0.5 * np.log(2 * np.pi)  # the floor of a unit-variance Normal NLL, per dimension


def random_return(suite, task, episode_frames, episodes=3):
    import envs

    env = envs.make_env(suite, task, 2, episode_frames=episode_frames, obs_state=True, pixels=False)
    rng = np.random.default_rng(0)
    rets = []
    for k in range(episodes):
        env.reset(seed=100 + k)
        done, total = False, 0.0
        while not done:
            _, r, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
            total += r
            done = term or trunc
        rets.append(total)
    env.close()
    return float(np.mean(rets))


def test_dreamer_learns_walker_stand_from_states(tmp_path):
    """States, not pixels: pixels are too slow for this budget on 2 cores (issue 3 allows it).

    Entropy scale 1e-3 instead of the paper's 1e-4: at 1e-4 the actor's entropy collapses to the
    minimum std within ~10k frames and the 20k-frame eval return swung between 84 and 265 across
    checkpoints of one run (random: ~135); at 1e-3 it was 265 / 210 / 258 at 10k / 15k / 20k frames."""
    run = tmp_path / "stand"
    assert main(["train", *COMMON, "suite=walker_mass", "task=stand", "embodiments=2", "env.eval_embodiments=2",
                 "model.obs=state", "env.episode_frames=1000", "train.frames=20000", "train.seed_frames=5000",
                 "train.batch_size=16", "train.batch_length=50", "train.log_every=5000", "train.eval_every=20000",
                 "train.eval_episodes=2", "model.actor_ent=1e-3", f"run_dir={run}"]) == 0
    metrics = read_jsonl(run / "metrics.jsonl")
    # compare the NLLs above their floor (the Normal's constant): reward 1 dim, state 24 dims (walker)
    r0, r1 = (v - HALF_LOG_2PI for v in first_last(metrics, "reward_nll", n=1))
    s0, s1 = (v - 24 * HALF_LOG_2PI for v in first_last(metrics, "image_nll", n=1))
    assert r1 < 0.5 * r0, (r0, r1)
    assert s1 < 0.5 * s0, (s0, s1)
    evals = read_jsonl(run / "eval.jsonl")
    learned = evals[-1]["return_mean"]
    assert learned > 1.3 * random_return("walker_mass", "stand", 1000), learned


def test_peac_discriminator_beats_chance(tmp_path):
    run = tmp_path / "peac"
    assert main(["pretrain", *COMMON, "method=peac", "suite=walker_mass", "model.obs=state",
                 "env.episode_frames=200", "train.frames=12000", "train.seed_frames=2000",
                 "train.batch_size=16", "train.batch_length=32", "train.log_every=2000", f"run_dir={run}"]) == 0
    metrics = read_jsonl(run / "metrics.jsonl")
    acc = [m["disc_acc"] for m in metrics if "disc_acc" in m]
    # 5 training embodiments: chance is 0.2. Measured here: 0.12 at the first log, 0.37 at 12k frames.
    assert acc[-1] > 0.3 and acc[-1] > acc[0] + 0.1, acc
