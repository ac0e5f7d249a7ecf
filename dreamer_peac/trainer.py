"""The one training loop behind `train`, `pretrain` and `finetune`.

    env slots --(records)--> replay --(batches)--> agent.update
        ^                                             |
        +------------- agent.policy <-----------------+

One iteration: the policy acts on obs_t (its records go to replay), the updates due at the new frame
count run, then obs_t+1 is taken. With train.async_collect the vector-env workers step and render
during those updates (dreamer_peac/driver.py); the schedule and the data are the same either way.

Callbacks on the way: the logger (metrics.jsonl, TensorBoard, wandb), periodic evaluation,
snapshots at fixed frames, and checkpoints (every N minutes and at snapshot frames, written at
episode boundaries so that the replay and the counters agree).
"""
from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np
import torch

from .config import Config, ConfigError, to_dict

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

    def __call__(self, eid: int):
        import envs

        extra = {} if self.pixels else {"pixels": False}
        return envs.make_env(self.suite, self.task, eid, seed=self.seed, image_size=self.image_size,
                             action_repeat=self.action_repeat, episode_frames=self.episode_frames,
                             reward_free=self.reward_free, obs_state=self.obs_state,
                             shadowsize=self.shadowsize, **extra)


def env_factory(cfg: Config, reward_free: bool) -> EnvFactory:
    e = cfg.env
    return EnvFactory(e.suite, e.task, cfg.seed, e.image_size, e.action_repeat, e.episode_frames,
                      reward_free, e.obs_state or cfg.model.obs == "state", e.shadowsize,
                      pixels=cfg.model.obs == "pixels")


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
    import envs
    from envs.rendering import ensure_backend

    from .backbones import NonFiniteLossError, make_agent
    from .checkpoint import Checkpointer, capture_rng, load_snapshot, restore_rng
    from .evaluate import append_records, evaluate, summarize
    from .logger import Logger, Progress, summary_line
    from .replay import Replay
    from .rundir import truncate_jsonl

    run_dir = Path(run_dir)
    if cfg.train.async_collect and not cfg.env.parallel:
        raise ConfigError("train.async_collect=true steps the envs in worker processes while the learner "
                          "updates: set env.parallel=true as well")
    logger = Logger(run_dir, cfg.logger, to_dict(cfg))
    say = log or logger.log_text
    slots = None
    try:
        suite = envs.get_suite(cfg.env.suite)
        if cfg.phase == "pretrain" and cfg.env.task not in suite.tasks:
            cfg.env.task = suite.pretrain_task  # reward-free: the task only sets the initial state
        suite.check_task(cfg.env.task)
        train_ids = suite.resolve_ids(cfg.env.embodiments)
        eval_ids = suite.resolve_ids(cfg.env.eval_embodiments)
        backend = ensure_backend()
        say(f"render backend: MUJOCO_GL={backend}")
        device = resolve_device(cfg)
        if cfg.train.threads > 0:
            torch.set_num_threads(cfg.train.threads)
        seed_everything(cfg.seed)

        reward_free = cfg.phase == "pretrain"
        make_env = env_factory(cfg, reward_free)
        probe = make_env(train_ids[0])
        obs_spec = observation_spec(probe, cfg)
        act_dim = int(probe.action_space.shape[0])
        probe.close()

        snapshot = None
        if cfg.phase == "finetune" and not resumed:
            snapshot = load_snapshot(cfg.snapshot)
            check_snapshot_suite(snapshot, suite)

        agent = make_agent(cfg, obs_spec, act_dim, suite.num_train, device)
        spec = replay_spec(cfg, obs_spec, act_dim, agent)
        replay = Replay(run_dir / "replay", spec, capacity=cfg.train.replay_capacity, seed=cfg.seed)
        ckpt = Checkpointer(run_dir)
        slots_ids = [[i] for i in train_ids] if cfg.env.parallel else [list(train_ids)]
        counters = Counters(episodes=[0] * len(slots_ids))

        if resumed:
            state = ckpt.load_latest()
            if state is None:
                raise RunError(f"{run_dir} has no readable checkpoint to resume from")
            agent.load_state_dict(state["agent"])
            replay.load_state_dict(state["replay"])
            counters = Counters(**state["counters"])
            restore_rng(state["rng"])
            for name in ("metrics.jsonl", "eval.jsonl"):
                truncate_jsonl(run_dir / name, "step" if name == "metrics.jsonl" else "frame", counters.frames)
            if (run_dir / "eval.jsonl").exists():
                from .evaluate import write_csv
                write_csv(run_dir / "eval.jsonl", run_dir / "eval.csv")
            say(f"resumed from checkpoint at frame {counters.frames} ({counters.updates} updates, "
                f"replay {len(replay)} steps)")
        elif snapshot is not None:
            copied = agent.load_pretrained(snapshot["agent"])
            say(f"fine-tuning from {cfg.snapshot} (frame {snapshot.get('frame')}): copied {', '.join(copied)}")

        if counters.frames >= cfg.train.frames:
            say(f"{run_dir} is already complete ({counters.frames} frames); nothing to do")
            replay.close()
            return {}

        from .driver import Collector, EnvSlots

        native = {e.id: e.action_dim for e in suite.embodiments}
        slots = EnvSlots(make_env, slots_ids, seed=cfg.seed, parallel=cfg.env.parallel,
                         overlap=cfg.train.async_collect,
                         action_dims=native if any(n != act_dim for n in native.values()) else None)
        slots.episodes = list(counters.episodes)
        collector = Collector(slots, act_dim, device)
        collector.begin()
        meta = dict(method=cfg.method.name, suite=cfg.env.suite, task=cfg.env.task, seed=cfg.seed, phase=cfg.phase,
                    backbone=cfg.backbone)
        eval_env = env_factory(cfg, reward_free=False)

        t = cfg.train
        step_frames = slots.size * cfg.env.action_repeat
        if t.async_collect:
            say(f"asynchronous collection: {slots.size} env workers step while the learner updates "
                f"({step_frames / t.train_every:g} updates per {step_frames}-frame vector step)")
        progress = Progress(t.frames, counters.frames, cfg.logger.progress)
        metrics = MetricMean()
        dataset = None
        last_ckpt = time.time()
        last_log_frames, last_log_time = counters.frames, time.time()
        ckpt_due = False

        def run_eval():
            records = evaluate(agent, eval_env, eval_ids, t.eval_episodes, suite, counters.frames,
                               cfg.seed, meta, device)
            append_records(run_dir, records)
            metrics.add({k: torch.tensor(v) for k, v in summarize(records).items()})

        def save_snapshot(frame: int) -> None:
            ckpt.save_snapshot(dict(agent=agent.state_dict(), config=to_dict(cfg), frame=frame,
                                    suite=suite_signature(suite)), frame)
            counters.snapshots_done.append(frame)
            say(f"snapshot at frame {frame}: {run_dir / 'snapshots' / f'{frame}.pt'}")

        def save_checkpoint():
            replay.flush()  # commit the episodes that just ended (a new one starts with is_first)
            # a slot whose episode was only reset (nothing recorded yet) starts that same episode (same
            # seed, same embodiment) again on resume, as the run would have gone on without the stop
            episodes = [n - int(first) for n, first in zip(slots.episodes, collector.is_first)]
            state = dict(version=CKPT_VERSION, config=to_dict(cfg), agent=agent.state_dict(),
                         replay=replay.state_dict(), rng=capture_rng(),
                         counters=dict(vars(counters), episodes=episodes))
            ckpt.save(state, counters.frames)

        def add_records(records) -> None:
            for slot, rec in records:
                replay.add({k: rec[k] for k in spec}, worker=slot)

        if t.eval_every > 0 and t.eval_at_start and counters.frames == 0:
            run_eval()   # frame 0: the policy as it starts (a fresh run; a resume has its record already)
        seed_mode = seed_action_mode(cfg)
        while counters.frames < t.frames:
            mode = seed_mode if counters.frames < t.seed_frames else "explore"
            add_records(collector.act(lambda o, s: agent.policy(o, s, mode)))  # obs_t; the step is sent
            counters.frames += step_frames

            # the updates due at the new frame count (with async_collect the env steps meanwhile); they
            # see the replay committed so far, which the final obs of the step in flight cannot change
            if counters.frames >= t.seed_frames and (dataset is not None or agent.ready(replay)):
                if dataset is None:  # the backbone's sampler, from the update the run is at
                    dataset = agent.batches(replay, start=counters.updates, prefetch=t.prefetch)
                due = (counters.frames - t.seed_frames) // t.train_every + 1
                while counters.updates < due:
                    try:
                        metrics.add(agent.update(next(dataset)))
                    except NonFiniteLossError as exc:
                        raise RunError(f"stopped at frame {counters.frames}: {exc}. The last good checkpoint "
                                       f"in {run_dir / 'checkpoints'} is untouched.") from None
                    counters.updates += 1

            tic = time.perf_counter()
            records, finished = collector.observe()  # obs_t+1; finished slots are reset
            metrics.add({"time/env_wait_ms": torch.tensor(1000 * (time.perf_counter() - tic))})
            add_records(records)
            for ep in finished:
                counters.last_return = ep["ret"]
                if not reward_free:
                    metrics.add({"episode/return": torch.tensor(ep["ret"]),
                                 f"episode/return_e{ep['embodiment_id']}": torch.tensor(ep["ret"])})
                metrics.add({"episode/length": torch.tensor(float(ep["length"]))})

            for frame in t.snapshot_frames:
                if counters.frames >= frame and frame not in counters.snapshots_done:
                    save_snapshot(frame)
                    ckpt_due = True

            if t.eval_every > 0 and counters.frames // t.eval_every > counters.evals_done:
                counters.evals_done = counters.frames // t.eval_every
                run_eval()

            if counters.frames - last_log_frames >= t.log_every:
                now = time.time()
                out = metrics.result()
                out["fps"] = torch.tensor((counters.frames - last_log_frames) / max(now - last_log_time, 1e-9))
                out["replay_steps"] = torch.tensor(float(len(replay)))
                out["updates"] = torch.tensor(float(counters.updates))
                logger.log(counters.frames, out)
                progress.write(summary_line(counters.frames, out))
                last_log_frames, last_log_time = counters.frames, now
            progress.update(counters.frames, ret=counters.last_return)

            if time.time() - last_ckpt >= t.checkpoint_minutes * 60:
                ckpt_due = True
            if ckpt_due and collector.is_first.all():  # episode boundary: replay and counters agree
                save_checkpoint()
                last_ckpt, ckpt_due = time.time(), False

        # end of run: a final evaluation, snapshot and checkpoint
        if t.eval_every > 0 and (not (run_dir / "eval.jsonl").exists() or counters.frames % t.eval_every):
            run_eval()
        out = metrics.result()
        out["replay_steps"] = torch.tensor(float(len(replay)))
        if counters.frames != last_log_frames:   # one record per step (the last periodic log may be at it)
            logger.log(counters.frames, out)
        if cfg.phase == "pretrain" and counters.frames not in counters.snapshots_done:
            save_snapshot(counters.frames)
        save_checkpoint()
        progress.close()
        say(f"done: {counters.frames} frames, {counters.updates} updates; run folder {run_dir}")
        replay.close()
        return {k: float(v) for k, v in out.items() if torch.is_tensor(v) and v.ndim == 0}
    finally:
        if slots is not None:
            slots.close()  # also on an error: no worker is left behind (a step in flight is drained)
        logger.close()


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
