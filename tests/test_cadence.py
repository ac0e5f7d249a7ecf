"""The training loop's cadence against the official loops: which agent steps update, how many steps act at
random, what the first update sees, and at which frames fine-tuning evaluates.

The official loops (RL-ViGen train.py, CEURL DMC_state pretrain.py / finetune.py, DMC_image
dreamer_*.py) count `global_step` t up by one after each env step. At step t they act (uniformly at random
while t < num_expl_steps), then update if t >= num_seed_frames // action_repeat and t % every == 0, then
step the env; a finished episode reaches the replay at the next step's reset. `official_schedule` restates
that rule; the tests run the real `train()` loop (scripted envs, tiny nets, `agent.update` replaced by a
recorder) and compare, step by step.
"""
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from dreamer_peac import trainer
from dreamer_peac.cli import main
from dreamer_peac.config import load_config
from dreamer_peac.phases import PHASE_DEFAULTS

QUIET = ["logger.progress=false", "logger.tensorboard=false", "train.snapshot_frames=[]"]


class ScriptedEnv:
    """A fixed-length episode of constant observations (an image or a state vector); counts its steps."""

    def __init__(self, pixels: bool, image_size: int, act_dim: int, length: int, clock: dict, eid: int):
        key = "image" if pixels else "state"
        shape, dtype = ((3, image_size, image_size), np.uint8) if pixels else ((5,), np.float32)
        self.observation_space = gym.spaces.Dict({key: gym.spaces.Box(0, 255, shape, dtype),
                                                  "embodiment_id": gym.spaces.Box(0, 100, (), np.int64)})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
        self.obs = {key: np.zeros(shape, dtype), "embodiment_id": np.int64(eid)}
        self.length, self.clock, self.t = length, clock, 0

    def reset(self, seed=None):
        self.t = 0
        return dict(self.obs), {}

    def step(self, action):
        assert action.shape == self.action_space.shape
        self.t += 1
        self.clock["steps"] += 1
        return dict(self.obs), 0.0, False, self.t >= self.length, {}

    def close(self):
        pass


@pytest.fixture
def scripted(monkeypatch):
    """envs.make_env -> ScriptedEnv (episode_frames / action_repeat agent steps). -> the shared step clock."""
    import envs

    clock = {"steps": 0}

    def make_env(suite, task, embodiment_id, seed=0, image_size=64, action_repeat=None, episode_frames=None,
                 reward_free=False, obs_state=False, shadowsize=0, **kw):
        act_dim = envs.get_suite(suite).embodiment(embodiment_id).action_dim
        return ScriptedEnv(kw.get("pixels", True), image_size, act_dim, episode_frames // action_repeat, clock,
                           embodiment_id)

    monkeypatch.setattr(envs, "make_env", make_env)
    return clock


@pytest.fixture
def recorder(monkeypatch, scripted):
    """Every training update records (env steps taken, finished episodes in replay); every training
    action records its policy mode. The update itself is skipped (nothing here depends on its maths)."""
    seen = {"updates": [], "modes": []}
    start = trainer.Run.start

    def recording_start(self):
        start(self)
        policy = self.agent.policy

        def update(batch, *args, **kwargs):
            seen["updates"].append((scripted["steps"], self.replay.num_episodes))
            return {}

        def act(obs, state=None, mode="explore"):
            if mode != "eval":
                seen["modes"].append(mode)
            return policy(obs, state, mode)

        self.agent.update, self.agent.policy = update, act

    monkeypatch.setattr(trainer.Run, "start", recording_start)
    return seen


def official_schedule(steps: int, action_repeat: int, seed_frames: int, every: int, expl_steps: int,
                      episode_steps: int):
    """The official loop's (update step, episodes stored) pairs and its count of random steps."""
    seed_steps = seed_frames // action_repeat          # utils.Until(num_seed_frames, action_repeat)
    updates, random_steps, stored = [], 0, 0
    for t in range(steps):
        if t > 0 and t % episode_steps == 0:
            stored += 1                                # the episode that just ended, stored at its reset
        random_steps += t < expl_steps                 # agent.act: uniform while step < num_expl_steps
        if t >= seed_steps and t % every == 0:         # `not seed_until_step(t)`, update(): step % every
            updates.append((t, stored))
    return updates, random_steps


def run_loop(tmp_path, words, name):
    assert main(["train", *words, *QUIET, "train.eval_every=0", "train.log_every=100000",
                 f"run_dir={tmp_path / name}"]) == 0


MODEL_FREE = {
    # backbone: (tiny words, official expl steps at action repeat r, episode frames)
    "drq": (["backbone=drq", "preset=tiny", "env.suite=robosuite_lift", "env.image_size=16",
             "train.seed_frames=4000", "train.random_frames=2000"], lambda r: 2000, 500),   # drq_config.yaml:48, 12
    "ddpg": (["backbone=ddpg", "env.suite=walker_mass", "task=stand", "ddpg.hidden=16", "train.batch_size=8",
              "ddpg.history=0"], lambda r: 4000 // r, 1000),                  # pretrain.py:85 num_expl_steps
}


def test_model_free_presets_carry_the_official_numbers():
    for backbone, seed, rnd, every in (("drq", 4000, 2000, 2), ("ddpg", 4000, 0, 2)):
        t = load_config([f"backbone={backbone}"]).train
        assert (t.seed_frames, t.random_frames, t.train_every) == (seed, rnd, every), backbone


@pytest.mark.parametrize("backbone", ["drq", "ddpg"])
@pytest.mark.parametrize("action_repeat", [1, 2])
def test_model_free_updates_at_the_official_steps(tmp_path, recorder, backbone, action_repeat):
    words, expl, episode_frames = MODEL_FREE[backbone]
    steps = 10_000
    run_loop(tmp_path, [*words, f"env.action_repeat={action_repeat}", f"env.episode_frames={episode_frames}",
                        f"train.frames={steps * action_repeat}"], "run")
    episode_steps = episode_frames // action_repeat
    want, want_random = official_schedule(steps, action_repeat, 4000, 2, expl(action_repeat), episode_steps)
    got = recorder["updates"]
    assert got[0] == want[0], (got[:3], want[:3])       # the first update: its step and its episodes
    assert [s for s, _ in got] == [s for s, _ in want]
    assert got == want
    assert recorder["modes"].count("random") == want_random
    assert len(recorder["modes"]) == steps
    if action_repeat == 1:
        assert want[0] == (4000, 4000 // episode_steps) and len(want) == 3000
    else:   # seed 2000 steps, one update every 2 steps, and (DrQ) 2000 random steps whatever the repeat
        assert want[0][0] == 2000 and len(want) == 4000 and want_random == 2000


def test_dreamer_updates_at_the_official_steps(tmp_path, recorder):
    """DMC_image: one update at every t >= 4000 // 2 with t % (train_every_actions 10 // 2) == 0."""
    steps = 2600
    run_loop(tmp_path, ["preset=small", "model.obs=state", "env.suite=walker_mass", "train.batch_size=2",
                        "train.batch_length=8", "train.seed_frames=4000", "train.train_every=10",
                        "method=dreamer", "task=stand", f"train.frames={2 * steps}"], "dreamer")
    want, _ = official_schedule(steps, 2, 4000, 5, 0, 500)
    assert [s for s, _ in recorder["updates"]] == [s for s, _ in want]
    assert recorder["updates"][0] == (2000, 4)


# ---- evaluation frames --------------------------------------------------------------------------
def eval_rows(run: Path):
    return [json.loads(line) for line in (run / "eval.jsonl").read_text().splitlines() if line.strip()]


def frames_per_embodiment(rows):
    out = {}
    for r in rows:
        out.setdefault((r["split"], r["embodiment_id"]), []).append(r["frame"])
    return out


STATE_FT = ["backbone=ddpg", "env.suite=walker_mass", "ddpg.hidden=16", "train.batch_size=8", "ddpg.history=2",
            "env.episode_frames=50", "train.log_every=500", *QUIET]


def tiny_snapshot(tmp_path) -> Path:
    pre = tmp_path / "pre"
    assert main(["pretrain", "method=peac", *STATE_FT, "train.frames=200", "train.seed_frames=100",
                 "train.snapshot_frames=[200]", f"run_dir={pre}"]) == 0
    return pre / "snapshots" / "200.pt"


def finetune_words(snap, run, scale):
    """Fine-tuning at 1 / scale of the official budget: frames = 10 * eval_every + 10, as 100010 / 10000."""
    defaults = dict(w.split("=", 1) for w in PHASE_DEFAULTS["finetune"])
    frames, every = int(defaults["train.frames"]), int(defaults["train.eval_every"])
    assert (frames, every) == (100010, 10000)
    small_every = every // scale
    small_frames = (frames // every) * small_every + frames % every
    return ["finetune", f"snapshot={snap}", "task=walk", *STATE_FT, f"train.frames={small_frames}",
            f"train.eval_every={small_every}", "train.eval_episodes=1", "train.seed_frames=200",
            "train.checkpoint_minutes=0", f"run_dir={run}"], small_every


def test_finetune_evaluates_at_the_eleven_official_frames(tmp_path, scripted):
    snap = tiny_snapshot(tmp_path)
    words, every = finetune_words(snap, tmp_path / "ft", 100)      # 1010 frames, every 100
    assert main(words) == 0
    rows = eval_rows(tmp_path / "ft")
    per = frames_per_embodiment(rows)
    assert {split for split, _ in per} == {"train", "unseen"}
    for key, frames in per.items():
        assert frames == [every * k for k in range(11)], key     # 0, 100, ..., 1000: no row at 1010


def test_finetune_eval_frames_survive_a_kill_and_resume(tmp_path, scripted, monkeypatch):
    from dreamer_peac.backbones.ddpg.agent import DDPGAgent

    snap = tiny_snapshot(tmp_path)
    words, every = finetune_words(snap, tmp_path / "cut", 100)
    real, calls = DDPGAgent.update, {"n": 0}

    def dying(self, batch, noise=None):
        calls["n"] += 1
        if calls["n"] == 250:          # mid-run, past a few evaluations
            raise KeyboardInterrupt
        return real(self, batch, noise)

    monkeypatch.setattr(DDPGAgent, "update", dying)
    with pytest.raises(KeyboardInterrupt):
        main(words)
    monkeypatch.setattr(DDPGAgent, "update", real)
    assert main(words) == 0
    log = (tmp_path / "cut" / "run.log").read_text()
    assert "resumed from checkpoint at frame" in log
    for key, frames in frames_per_embodiment(eval_rows(tmp_path / "cut")).items():
        assert frames == [every * k for k in range(11)], key
