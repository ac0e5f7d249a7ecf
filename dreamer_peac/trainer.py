"""The one training loop behind `train`, `pretrain` and `finetune`, for every backbone.

    env slots --(records)--> replay --(batches)--> agent.update
        ^                                             |
        +------------- agent.policy <-----------------+

One iteration at agent step t (the env steps taken so far, as the official loops count global_step):
the policy acts on obs_t (its records go to replay), the updates due at step t run (`Cadence`), then
obs_t+1 is taken. With train.async_collect the vector-env workers step and render during those updates
(dreamer_peac/driver.py); the schedule and the data are the same either way.

Callbacks on the way: the logger (metrics.jsonl, TensorBoard, wandb), periodic evaluation,
snapshots at fixed frames, and checkpoints (every N minutes and at snapshot frames, written at
episode boundaries so that the replay and the counters agree).
"""
from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
import torch

from .config import Config, ConfigError, to_dict
from .schedule import Cadence, make_cadence  # noqa: F401  (Cadence: the loop's schedule)

CKPT_VERSION = 1


class RunError(RuntimeError):
    """A run stopped with a message for the user (e.g. a non-finite loss)."""


# ----------------------------------------------------------------------------------------------
# Pieces the loop is built from
# ----------------------------------------------------------------------------------------------
@dataclass
class EnvFactory:
    """Picklable: embodiment id -> env, with the run's env settings."""
    suite: str
    task: str
    seed: int
    image_size: int
    action_repeat: int
    episode_frames: int
    reward_free: bool
    obs_state: bool
    shadowsize: int
    pixels: bool = True   # False: a state-only agent, so the env skips rendering
    robosuite: Tuple[Tuple[str, str], ...] = ()   # robosuite-only keywords (osc_frame, two_arm_layout)

    def __call__(self, eid: int):
        import envs

        extra = {} if self.pixels else {"pixels": False}
        if self.robosuite and envs.get_suite(self.suite).kind == "robosuite":
            extra.update(dict(self.robosuite))
        return envs.make_env(self.suite, self.task, eid, seed=self.seed, image_size=self.image_size,
                             action_repeat=self.action_repeat, episode_frames=self.episode_frames,
                             reward_free=self.reward_free, obs_state=self.obs_state,
                             shadowsize=self.shadowsize, **extra)


def env_factory(cfg: Config, reward_free: bool) -> EnvFactory:
    e = cfg.env
    return EnvFactory(e.suite, e.task, cfg.seed, e.image_size, e.action_repeat, e.episode_frames,
                      reward_free, e.obs_state or cfg.model.obs == "state", e.shadowsize,
                      pixels=cfg.model.obs == "pixels",
                      robosuite=(("osc_frame", e.osc_frame), ("two_arm_layout", e.two_arm_layout)))


def resolve_device(cfg: Config) -> torch.device:
    if cfg.train.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device=cuda but no CUDA device is available")
    if cfg.train.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(cfg.train.device)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def observation_spec(env, cfg: Config) -> Dict[str, tuple]:
    """The agent's inputs: the image (or the state vector) with shape and dtype."""
    space = env.observation_space
    key = "state" if cfg.model.obs == "state" else "image"
    if key not in space.spaces:
        raise ConfigError(f"model.obs={cfg.model.obs} needs obs key {key!r}; the env gives {list(space.spaces)}")
    return {key: (tuple(space[key].shape), np.dtype(space[key].dtype))}


def replay_spec(cfg: Config, obs_spec: Dict[str, tuple], act_dim: int, agent) -> Dict[str, tuple]:
    spec = dict(obs_spec)
    spec["action"] = ((act_dim,), np.dtype(np.float32))
    spec["is_first"] = ((), np.dtype(bool))
    spec["is_terminal"] = ((), np.dtype(bool))   # terminated (a fall), not truncated: the discount head's target
    spec["embodiment_id"] = ((), np.dtype(np.int64))
    if cfg.phase != "pretrain":  # pre-training data holds no reward at all
        spec["reward"] = ((), np.dtype(np.float32))
    for k, (shape, dtype) in agent.replay_spec.items():
        spec[k] = (tuple(shape), np.dtype(dtype))
    return spec


class MetricMean:
    """Averages scalar metric tensors over a log interval without syncing the device."""

    def __init__(self):
        self.sums: Dict[str, torch.Tensor] = {}
        self.counts: Dict[str, int] = {}
        self.last: Dict[str, torch.Tensor] = {}

    def add(self, metrics: Dict[str, torch.Tensor]) -> None:
        for k, v in metrics.items():
            v = v.detach() if torch.is_tensor(v) else torch.as_tensor(v)
            if v.ndim == 0:
                self.sums[k] = self.sums[k] + v.float() if k in self.sums else v.float()
                self.counts[k] = self.counts.get(k, 0) + 1
            else:
                self.last[k] = v

    def result(self) -> Dict[str, torch.Tensor]:
        out = {k: s / self.counts[k] for k, s in self.sums.items()}
        out.update(self.last)
        self.__init__()
        return out


def cadence(cfg: Config) -> Cadence:
    """The run's `Cadence`: agent steps on a backbone whose registry row has step_schedule (the model-free
    ones), frames on the Dreamer (schedule.py)."""
    from .backbones import registry

    return make_cadence(cfg, registry.get(cfg.backbone).step_schedule)


@dataclass
class Counters:
    frames: int = 0
    updates: int = 0
    episodes: List[int] = field(default_factory=list)   # per slot
    snapshots_done: List[int] = field(default_factory=list)
    evals_done: int = 0                                 # eval_every intervals evaluated
    last_return: float = float("nan")


# ----------------------------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------------------------
def train(cfg: Config, run_dir: Path, resumed: bool, log: Optional[Callable[[str], None]] = None) -> Dict[str, float]:
    """Train one run (any backbone: the agent contract of dreamer_peac/backbones/contract.py) to cfg.train.frames.
    -> the final metrics (scalars)."""
    from .logger import Logger

    run_dir = Path(run_dir)
    if cfg.train.async_collect and not cfg.env.parallel:
        raise ConfigError("train.async_collect=true steps the envs in worker processes while the learner "
                          "updates: set env.parallel=true as well")
    logger = Logger(run_dir, cfg.logger, to_dict(cfg))
    run = None
    try:
        run = run_class(cfg)(cfg, run_dir, resumed, log or logger.log_text, logger)
        if run.counters.frames >= cfg.train.frames:
            run.say(f"{run_dir} is already complete ({run.counters.frames} frames); nothing to do")
            return {}
        run.start()
        while run.counters.frames < cfg.train.frames:
            run.act()        # obs_t: the policy acts, the step is sent
            run.learn()      # the updates due at the new frame count (async: while the envs step)
            run.observe()    # obs_t+1: finished episodes are reset
            run.callbacks()  # snapshots, evaluation, logging, checkpoints
        return run.finish()
    finally:
        if run is not None:
            run.close()   # also on an error: no env worker is left behind (a step in flight is drained)
        logger.close()


class Run:
    """One run's pieces (envs, agent, replay, checkpoints, counters) and the steps `train` drives."""

    def __init__(self, cfg: Config, run_dir: Path, resumed: bool, say: Callable[[str], None], logger):
        import envs
        from envs.rendering import ensure_backend

        from . import allocator
        from .backbones.registry import make_agent
        from .checkpoint import Checkpointer, load_snapshot
        from .replay import Replay

        self.cfg, self.run_dir, self.say, self.logger = cfg, run_dir, say, logger
        self.slots = self.replay = None
        suite = self.suite = envs.get_suite(cfg.env.suite)
        if cfg.phase == "pretrain" and cfg.env.task not in suite.tasks:
            cfg.env.task = suite.pretrain_task  # reward-free: the task only sets the initial state
        suite.check_task(cfg.env.task)
        self.train_ids = suite.resolve_ids(cfg.env.embodiments)
        self.eval_ids = suite.resolve_ids(cfg.env.eval_embodiments)
        say(f"render backend: MUJOCO_GL={ensure_backend()}")
        say(allocator.apply(cfg.train.allocator))
        self.device = resolve_device(cfg)
        if cfg.train.threads > 0:
            torch.set_num_threads(cfg.train.threads)
        seed_everything(cfg.seed)

        self.reward_free = cfg.phase == "pretrain"
        self.make_env = env_factory(cfg, self.reward_free)
        probe = self.make_env(self.train_ids[0])
        obs_spec = observation_spec(probe, cfg)
        self.act_dim = int(probe.action_space.shape[0])
        probe.close()
        snapshot = None
        if cfg.phase == "finetune" and not resumed:
            snapshot = load_snapshot(cfg.snapshot)
            check_snapshot_suite(snapshot, suite)

        self.agent = make_agent(cfg, obs_spec, self.act_dim, suite.num_train, self.device)
        self.spec = replay_spec(cfg, obs_spec, self.act_dim, self.agent)
        self.replay = Replay(run_dir / "replay", self.spec, capacity=cfg.train.replay_capacity, seed=cfg.seed)
        self.ckpt = Checkpointer(run_dir)
        self.slot_ids = [[i] for i in self.train_ids] if cfg.env.parallel else [list(self.train_ids)]
        self.counters = Counters(episodes=[0] * len(self.slot_ids))
        self._begin(resumed, snapshot)

    def _begin(self, resumed: bool, snapshot: Optional[dict]) -> None:
        """Resume from the latest checkpoint, or hand a snapshot's modules over for fine-tuning."""
        if resumed:
            self._resume()
        elif snapshot is not None:
            copied = self.agent.load_pretrained(snapshot["agent"])
            self.say(f"fine-tuning from {self.cfg.snapshot} (frame {snapshot.get('frame')}): copied "
                     f"{', '.join(copied)}")

    def _resume(self) -> None:
        from .checkpoint import restore_rng
        from .evaluate import write_csv
        from .rundir import truncate_jsonl

        state = self.ckpt.load_latest()
        if state is None:
            raise RunError(f"{self.run_dir} has no readable checkpoint to resume from")
        self.agent.load_state_dict(state["agent"])
        position = self._restore_data(state)
        self.counters = Counters(**state["counters"])
        restore_rng(state["rng"])
        for name, key in (("metrics.jsonl", "step"), ("eval.jsonl", "frame")):
            truncate_jsonl(self.run_dir / name, key, self.counters.frames)
        if (self.run_dir / "eval.jsonl").exists():
            write_csv(self.run_dir / "eval.jsonl", self.run_dir / "eval.csv")
        self.say(f"resumed from checkpoint at frame {self.counters.frames} ({self.counters.updates} updates, "
                 f"{position})")

    def _restore_data(self, state: dict) -> str:
        """Load the checkpoint's data (the replay) -> where the run is in it, for the resume message."""
        self.replay.load_state_dict(state["replay"])
        return f"replay {len(self.replay)} steps"

    # ---- the steps of the loop --------------------------------------------------------------------
    def start(self) -> None:
        from .driver import Collector, EnvSlots
        from .logger import Progress

        cfg, t = self.cfg, self.cfg.train
        native = {e.id: e.action_dim for e in self.suite.embodiments}
        self.slots = EnvSlots(self.make_env, self.slot_ids, seed=cfg.seed, parallel=cfg.env.parallel,
                              overlap=t.async_collect,
                              action_dims=native if any(n != self.act_dim for n in native.values()) else None)
        self.slots.episodes = list(self.counters.episodes)
        self.collector = Collector(self.slots, self.act_dim, self.device)
        self.collector.begin()
        self.meta = dict(method=cfg.method.name, suite=cfg.env.suite, task=cfg.env.task, seed=cfg.seed,
                         phase=cfg.phase, backbone=cfg.backbone)
        self.eval_env = env_factory(cfg, reward_free=False)
        self.step_frames = self.slots.size * cfg.env.action_repeat
        self.cadence = cadence(cfg)
        if t.async_collect:
            per = self.slots.size / t.train_every if self.cadence.in_steps else self.step_frames / t.train_every
            self.say(f"asynchronous collection: {self.slots.size} env workers step while the learner updates "
                     f"({per:g} updates per {self.step_frames}-frame vector step)")
        self.progress = Progress(t.frames, self.counters.frames, cfg.logger.progress)
        self.metrics = MetricMean()
        self.dataset = None
        self.last_ckpt = time.time()
        self.last_log_frames, self.last_log_time = self.counters.frames, time.time()
        self.ckpt_due = False
        self.seed_mode = seed_action_mode(cfg)
        if t.eval_every > 0 and t.eval_at_start and self.counters.frames == 0:
            self.evaluate()   # frame 0: the policy as it starts (a fresh run; a resume has its record already)

    def _add(self, records) -> None:
        for slot, rec in records:
            self.replay.add({k: rec[k] for k in self.spec}, worker=slot)

    def step(self) -> int:
        """The agent step t of the iteration in progress: the env steps taken before the step in flight."""
        return (self.counters.frames - self.step_frames) // self.cfg.env.action_repeat

    def act(self) -> None:
        mode = self.cadence.mode(self.counters.frames // self.cfg.env.action_repeat, self.seed_mode)
        self._add(self.collector.act(lambda o, s: self.agent.policy(o, s, mode)))
        self.counters.frames += self.step_frames

    def learn(self) -> None:
        """The updates due at the step in flight (`Cadence.updates_due`), a catch-up where the replay was not
        yet ready for one. They see the replay committed so far: every episode that ended before this step
        (committed by the reset record `act` added), never the step in flight."""
        from .backbones.contract import NonFiniteLossError

        t, c = self.cfg.train, self.counters
        due = self.cadence.updates_due(self.step())
        if c.updates >= due or (self.dataset is None and not self.agent.ready(self.replay)):
            return
        if self.dataset is None:  # the backbone's sampler, from the update the run is at
            self.dataset = self.agent.batches(self.replay, start=c.updates, prefetch=t.prefetch)
        while c.updates < due:
            try:
                self.metrics.add(self.agent.update(next(self.dataset)))
            except NonFiniteLossError as exc:
                raise RunError(f"stopped at frame {c.frames}: {exc}. The last good checkpoint "
                               f"in {self.run_dir / 'checkpoints'} is untouched.") from None
            c.updates += 1

    def observe(self) -> None:
        tic = time.perf_counter()
        records, finished = self.collector.observe()
        self.metrics.add({"time/env_wait_ms": torch.tensor(1000 * (time.perf_counter() - tic))})
        self._add(records)
        for ep in finished:
            self.counters.last_return = ep["ret"]
            if not self.reward_free:
                self.metrics.add({"episode/return": torch.tensor(ep["ret"]),
                                  f"episode/return_e{ep['embodiment_id']}": torch.tensor(ep["ret"])})
            self.metrics.add({"episode/length": torch.tensor(float(ep["length"]))})

    def callbacks(self) -> None:
        t, c = self.cfg.train, self.counters
        for frame in t.snapshot_frames:
            if c.frames >= frame and frame not in c.snapshots_done:
                self.save_snapshot(frame)
                self.ckpt_due = True
        if t.eval_every > 0 and c.frames // t.eval_every > c.evals_done:
            c.evals_done = c.frames // t.eval_every
            self.evaluate()
        if c.frames - self.last_log_frames >= t.log_every:
            self.log()
        self.progress.update(c.frames, ret=c.last_return)
        if time.time() - self.last_ckpt >= t.checkpoint_minutes * 60:
            self.ckpt_due = True
        if self.ckpt_due and self.at_boundary():  # episode boundary: replay and counters agree
            self.save_checkpoint()
            self.last_ckpt, self.ckpt_due = time.time(), False

    def at_boundary(self) -> bool:
        """Whether a checkpoint may be written now: every slot at an episode boundary."""
        return bool(self.collector.is_first.all())

    def stored_steps(self) -> int:
        """The steps the learner holds (the replay's)."""
        return len(self.replay)

    def final_eval_due(self) -> bool:
        """Whether the run ends with an evaluation of its own: only where the last periodic one is not at the
        end. The official loops evaluate at frames 0 (state-based), eval_every, 2 eval_every, ... below
        num_train_frames and nowhere else; their budgets end a few frames past the last one (fine-tuning
        100010 with eval_every 10000: the last at 100000) only so that the loop reaches it. So the last
        periodic evaluation counts as the end when less than one episode (env.episode_frames) of training
        followed it; a run that evaluated nothing, or trained an episode or more after its last evaluation,
        evaluates once more at its final frame."""
        c, t = self.counters, self.cfg.train
        if t.eval_every <= 0:
            return False
        if c.evals_done == 0 and not t.eval_at_start:
            return True
        return c.frames - c.evals_done * t.eval_every >= self.cfg.env.episode_frames

    def finish(self) -> Dict[str, float]:
        """End of run: a final evaluation where due (`final_eval_due`), snapshot and checkpoint. -> the last
        metrics."""
        c, t = self.counters, self.cfg.train
        if self.final_eval_due():
            self.evaluate()
        out = self.metrics.result()
        out["replay_steps"] = torch.tensor(float(self.stored_steps()))
        if c.frames != self.last_log_frames:   # one record per step (the last periodic log may be at it)
            self.logger.log(c.frames, out)
        if self.cfg.phase == "pretrain" and c.frames not in c.snapshots_done:
            self.save_snapshot(c.frames)
        self.save_checkpoint()
        self.progress.close()
        self.say(f"done: {c.frames} frames, {c.updates} updates; run folder {self.run_dir}")
        return {k: float(v) for k, v in out.items() if torch.is_tensor(v) and v.ndim == 0}

    def close(self) -> None:
        if self.slots is not None:
            self.slots.close()
        if self.replay is not None:
            self.replay.close()

    # ---- callbacks ----------------------------------------------------------------------------------
    def evaluate(self) -> None:
        from .evaluate import append_records, evaluate, summarize

        records = evaluate(self.agent, self.eval_env, self.eval_ids, self.cfg.train.eval_episodes, self.suite,
                           self.counters.frames, self.cfg.seed, self.meta, self.device)
        append_records(self.run_dir, records)
        self.metrics.add({k: torch.tensor(v) for k, v in summarize(records).items()})

    def log(self) -> None:
        from .logger import summary_line

        now, c = time.time(), self.counters
        out = self.metrics.result()
        out["fps"] = torch.tensor((c.frames - self.last_log_frames) / max(now - self.last_log_time, 1e-9))
        out["replay_steps"] = torch.tensor(float(self.stored_steps()))
        out["updates"] = torch.tensor(float(c.updates))
        self.logger.log(c.frames, out)
        self.progress.write(summary_line(c.frames, out))
        self.last_log_frames, self.last_log_time = c.frames, now

    def save_snapshot(self, frame: int) -> None:
        self.ckpt.save_snapshot(dict(agent=self.agent.state_dict(), config=to_dict(self.cfg), frame=frame,
                                     suite=suite_signature(self.suite)), frame)
        self.counters.snapshots_done.append(frame)
        self.say(f"snapshot at frame {frame}: {self.run_dir / 'snapshots' / f'{frame}.pt'}")

    def save_checkpoint(self) -> None:
        from .checkpoint import capture_rng

        self.replay.flush()  # commit the episodes that just ended (a new one starts with is_first)
        # a slot whose episode was only reset (nothing recorded yet) starts that same episode (same
        # seed, same embodiment) again on resume, as the run would have gone on without the stop
        episodes = [n - int(first) for n, first in zip(self.slots.episodes, self.collector.is_first)]
        state = dict(version=CKPT_VERSION, config=to_dict(self.cfg), agent=self.agent.state_dict(),
                     replay=self.replay.state_dict(), rng=capture_rng(),
                     counters=dict(vars(self.counters), episodes=episodes))
        self.ckpt.save(state, self.counters.frames)


def seed_action_mode(cfg: Config) -> str:
    """The policy mode during the seed frames (no updates yet): "explore" (the agent's own policy) when
    train.seed_actions=policy, or auto outside pre-training: official dreamer_finetune.py acts with
    agent.act from step 0 and only holds back updates (:384-396), with the pre-trained agent when
    fine-tuning and with the freshly initialised one when it runs without a snapshot (phase=train,
    :126-129). "random" (uniform in [-1, 1]) under seed_actions=random, or auto in pre-training
    (dreamer_pretrain.py:241-242)."""
    choice = cfg.train.seed_actions
    if choice == "auto":
        choice = "random" if cfg.phase == "pretrain" else "policy"
    return "explore" if choice == "policy" else "random"


def suite_signature(suite) -> List[dict]:
    """The training embodiments, in id order: fine-tuning checks it against its own suite."""
    return [dict(id=e.id, name=e.name) for e in suite.embodiments if e.train]


def check_snapshot_suite(snapshot: dict, suite) -> None:
    theirs = snapshot.get("suite")
    ours = suite_signature(suite)
    if theirs is not None and theirs != ours:
        raise ConfigError(
            f"the snapshot was pre-trained on embodiments {[e['name'] for e in theirs]}, but suite "
            f"{suite.name} trains on {[e['name'] for e in ours]}; the number and order must match")


# ----------------------------------------------------------------------------------------------
# An on-policy backbone with its own batched env
# ----------------------------------------------------------------------------------------------
def run_class(cfg: Config):
    """Run, or OnPolicyRun for a backbone whose registry row brings its own vector env (vector_env)."""
    from .backbones import registry

    return OnPolicyRun if registry.get(cfg.backbone).vector_env is not None else Run


def _numpy_tree(obj):
    """A checkpoint's tensors back as numpy arrays (a vector env's state dict holds numpy)."""
    if torch.is_tensor(obj):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: _numpy_tree(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_numpy_tree(v) for v in obj]
    return obj


class OnPolicyRun(Run):
    """The loop of `train` for an on-policy backbone over N batched envs (backbones/ppo): the registry row's
    vector_env replaces the env slots and the replay. One iteration of `train` is one control step of all
    N envs (N frames): `act` steps them and hands the step to the agent (`agent.record`), `learn` runs the
    agent's update once its rollout is full (`agent.ready`; its batch is that rollout), `observe` logs the
    episodes that ended. Evaluation runs the policy's eval mode on a second batched env of
    len(eval ids) x train.eval_episodes envs (evaluate.evaluate_vector). A checkpoint may be written at
    any step: it holds the agent (with the rollout recorded so far and its position), the env's state
    (physics, RNG, curriculum levels, commands, counters) and the obs the envs go on from."""

    def __init__(self, cfg: Config, run_dir: Path, resumed: bool, say: Callable[[str], None], logger):
        import envs

        from . import allocator
        from .backbones import registry
        from .checkpoint import Checkpointer, load_snapshot

        self.cfg, self.run_dir, self.say, self.logger = cfg, run_dir, say, logger
        self.slots = self.replay = self.env = self.eval_vec = None
        suite = self.suite = envs.get_suite(cfg.env.suite)
        if cfg.phase == "pretrain" and cfg.env.task not in suite.tasks:
            cfg.env.task = suite.pretrain_task
        suite.check_task(cfg.env.task)
        self.train_ids = suite.resolve_ids(cfg.env.embodiments)
        self.eval_ids = suite.resolve_ids(cfg.env.eval_embodiments)
        say(allocator.apply(cfg.train.allocator))
        self.device = resolve_device(cfg)
        if cfg.train.threads > 0:
            torch.set_num_threads(cfg.train.threads)
        seed_everything(cfg.seed)
        self.reward_free = cfg.phase == "pretrain"
        self.row = registry.get(cfg.backbone)
        obs_spec, self.act_dim = self.row.env_spec(cfg)
        snapshot = None
        if cfg.phase == "finetune" and not resumed:
            snapshot = load_snapshot(cfg.snapshot)
            check_snapshot_suite(snapshot, suite)
        self.agent = registry.make_agent(cfg, obs_spec, self.act_dim, suite.num_train, self.device)
        self.ckpt = Checkpointer(run_dir)
        self.counters = Counters(episodes=[0])
        self.env = self.row.vector_env(cfg, self.train_ids, self.reward_free, cfg.seed)
        self.obs = torch.from_numpy(self.env.reset())
        self.embodiment_ids = torch.from_numpy(np.asarray(self.env.embodiment_ids, np.int64))
        say(f"{self.env.num_envs} batched envs ({type(self.env).__name__}) on {cfg.env.suite}/{cfg.env.task}, "
            f"embodiments {sorted(set(self.train_ids))}")
        self._begin(resumed, snapshot)

    def _restore_data(self, state: dict) -> str:
        """Load the envs' state and the observation they are at -> the rollout position."""
        self.env.load_state_dict(_numpy_tree(state["env"]))
        self.obs = state["obs"].clone()
        return f"rollout step {self.stored_steps()}"

    def start(self) -> None:
        from .logger import Progress

        cfg, t = self.cfg, self.cfg.train
        self.meta = dict(method=cfg.method.name, suite=cfg.env.suite, task=cfg.env.task, seed=cfg.seed,
                         phase=cfg.phase, backbone=cfg.backbone)
        self.step_frames = self.env.num_envs
        self.progress = Progress(t.frames, self.counters.frames, cfg.logger.progress)
        self.metrics = MetricMean()
        self.dataset = None
        self.last_ckpt = time.time()
        self.last_log_frames, self.last_log_time = self.counters.frames, time.time()
        self.ckpt_due = False
        self.episode_info = None
        if t.eval_every > 0 and t.eval_at_start and self.counters.frames == 0:
            self.evaluate()

    def act(self) -> None:
        tic = time.perf_counter()
        out, _ = self.agent.policy({"state": self.obs}, None, "explore")
        toc = time.perf_counter()
        obs, reward, done, info = self.env.step(out["action"].float().cpu().numpy())
        self.metrics.add({"time/policy_ms": torch.tensor(1000 * (toc - tic)),
                          "time/env_ms": torch.tensor(1000 * (time.perf_counter() - toc))})
        nxt = torch.from_numpy(obs)
        self.agent.record(self.obs, out, torch.from_numpy(reward), torch.from_numpy(done),
                          torch.from_numpy(np.asarray(info["time_out"])),
                          torch.from_numpy(np.asarray(info["terminal_obs"], np.float32)), nxt, self.embodiment_ids)
        self.obs = nxt
        self.episode_info = info.get("episode")
        self.counters.frames += self.step_frames

    def learn(self) -> None:
        from .backbones.contract import NonFiniteLossError

        c = self.counters
        if not self.agent.ready(None):
            return
        if self.dataset is None:
            self.dataset = self.agent.batches(None, start=c.updates, prefetch=0)
        tic = time.perf_counter()
        try:
            self.metrics.add(self.agent.update(next(self.dataset)))
        except NonFiniteLossError as exc:
            raise RunError(f"stopped at frame {c.frames}: {exc}. The last good checkpoint "
                           f"in {self.run_dir / 'checkpoints'} is untouched.") from None
        self.metrics.add({"time/update_ms": torch.tensor(1000 * (time.perf_counter() - tic))})
        c.updates += 1

    def observe(self) -> None:
        ep, self.episode_info = self.episode_info, None
        if ep is None:
            return
        ids = np.asarray(ep["env_ids"])
        rets = np.asarray(ep["return"], np.float64)
        self.counters.last_return = float(rets.mean())
        if not self.reward_free:
            self.metrics.add({"episode/return": torch.tensor(float(rets.mean()))})
            eids = self.embodiment_ids.numpy()[ids]
            for e in np.unique(eids):
                self.metrics.add({f"episode/return_e{int(e)}": torch.tensor(float(rets[eids == e].mean()))})
        self.metrics.add({"episode/length": torch.tensor(float(np.mean(ep["length"]))),
                          "episode/level": torch.tensor(float(np.mean(ep["level"]))),
                          "episode/x": torch.tensor(float(np.mean(ep["x"])))})

    def at_boundary(self) -> bool:
        return True     # the rollout so far is part of the agent's state

    def stored_steps(self) -> int:
        return int(self.agent.ppo.storage.step) if getattr(self.agent, "ppo", None) is not None else 0

    def close(self) -> None:
        for env in (self.env, self.eval_vec):
            if env is not None:
                env.close()

    def evaluate(self) -> None:
        from .evaluate import append_records, evaluate_vector, summarize

        cfg = self.cfg
        episodes = max(1, cfg.train.eval_episodes)
        if self.eval_vec is None:   # built once; every evaluation starts from its state after the first reset
            ids = [e for e in self.eval_ids for _ in range(episodes)]
            self.eval_vec = self.row.vector_env(cfg, ids, False, cfg.seed + 10_000, num_envs=len(ids),
                                                random_start=False)
            self.eval_obs0 = self.eval_vec.reset()
            self.eval_state0 = self.eval_vec.state_dict()
        steps = cfg.ppo.eval_steps or cfg.env.episode_frames
        records = evaluate_vector(self.agent, self.eval_vec, self.eval_state0, self.eval_obs0, self.eval_ids,
                                  episodes, steps, self.suite, self.counters.frames, self.meta, self.device)
        append_records(self.run_dir, records)
        out = summarize(records)
        out["eval/x_mean"] = float(np.nanmean([r["x_mean"] for r in records]))
        self.metrics.add({k: torch.tensor(v) for k, v in out.items()})

    def save_checkpoint(self) -> None:
        from .checkpoint import capture_rng

        state = dict(version=CKPT_VERSION, config=to_dict(self.cfg), agent=self.agent.state_dict(),
                     env=self.env.state_dict(), obs=self.obs.clone(), rng=capture_rng(),
                     counters=dict(vars(self.counters)))
        self.ckpt.save(state, self.counters.frames)
