"""Evaluation episodes on chosen embodiments, written as one record per (embodiment, frame)."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional, Sequence

import numpy as np
import torch

from .driver import acting_threads, episode_seed, obs_to_torch

EVAL_FIELDS = ["frame", "embodiment_id", "embodiment_name", "split", "return_mean", "return_std",
               "episodes", "returns", "method", "suite", "task", "seed", "phase", "backbone"]


@torch.no_grad()
def run_episode(agent, env, seed: int, device: torch.device, mode: str = "eval",
                on_step: Optional[Callable[[object], None]] = None) -> float:
    """One episode of the agent's policy (`mode`) from `env.reset(seed)`; -> its return. `on_step(env)`, when
    given, is called after every env step (to read the simulator's state, e.g. benchmarks/walker_posture.py)."""
    obs, _ = env.reset(seed=seed)
    state, total, first, done = None, 0.0, True, False
    while not done:
        batch = {k: np.asarray(v)[None] for k, v in obs.items()}
        out, state = agent.policy(obs_to_torch(batch, np.array([first]), device), state, mode)
        obs, reward, terminated, truncated, _ = env.step(out["action"][0].float().cpu().numpy())
        total += float(reward)
        if on_step is not None:
            on_step(env)
        first, done = False, terminated or truncated
    return total


def evaluate(agent, make_env: Callable[[int], object], embodiment_ids: Sequence[int], episodes: int,
             suite, frame: int, seed: int, meta: Dict[str, object], device: torch.device) -> List[dict]:
    """`episodes` episodes per embodiment with the policy's eval mode; returns the records."""
    records = []
    for eid in embodiment_ids:
        env = make_env(eid)
        try:
            with acting_threads(device):
                returns = [run_episode(agent, env, episode_seed(seed + 10_000, eid, k), device)
                           for k in range(episodes)]
        finally:
            env.close()
        emb = suite.embodiment(eid)
        records.append(dict(
            frame=int(frame), embodiment_id=int(eid), embodiment_name=emb.name,
            split="train" if eid < suite.num_train else "unseen",
            return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
            episodes=len(returns), returns=[float(r) for r in returns], **meta))
    return records


def append_records(run_dir: Path, records: Iterable[dict], stem: str = "eval") -> None:
    """Append to <stem>.jsonl and rewrite <stem>.csv from it (both hold every record so far)."""
    run_dir = Path(run_dir)
    jsonl = run_dir / f"{stem}.jsonl"
    with jsonl.open("a") as f:
        for rec in records:
            f.write(json.dumps(rec) + "\n")
    write_csv(jsonl, run_dir / f"{stem}.csv")


def write_csv(jsonl: Path, out: Path) -> None:
    rows = [json.loads(line) for line in jsonl.read_text().splitlines() if line.strip()]
    tmp = out.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=EVAL_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            row = dict(row)
            row["returns"] = " ".join(f"{r:.3f}" for r in row.get("returns", []))
            writer.writerow(row)
    tmp.replace(out)


def summarize(records: List[dict]) -> Dict[str, float]:
    """Mean eval return over the train and unseen splits, for the console and metrics.jsonl."""
    out = {}
    for split in ("train", "unseen"):
        vals = [r["return_mean"] for r in records if r["split"] == split]
        if vals:
            out[f"eval/{split}_return"] = float(np.mean(vals))
    return out


@torch.no_grad()
def evaluate_vector(agent, env, start_state: dict, start_obs, embodiment_ids: Sequence[int], episodes: int,
                    steps: int, suite, frame: int, meta: Dict[str, object], device: torch.device) -> List[dict]:
    """Evaluation on an on-policy backbone's batched env (registry row vector_env): `env` holds
    len(embodiment_ids) x episodes envs (env i runs embodiment embodiment_ids[i % len]), loaded from
    `start_state` (its state right after its first reset, so that every evaluation starts from the same
    states) and stepped with the policy's eval mode for at most `steps` control steps; each env's return is
    that of its first episode (cut at `steps` when it has not ended by then). One record per embodiment, as
    `evaluate` writes them, with the mean forward distance of the episodes (`x_mean`, m)."""
    env.load_state_dict(start_state)
    obs = torch.as_tensor(start_obs)
    n = env.num_envs
    ret, dist = np.zeros(n), np.zeros(n)
    live = np.ones(n, bool)
    for _ in range(int(steps)):
        out, _ = agent.policy({"state": obs.to(device)}, None, "eval")
        obs_np, reward, done, info = env.step(out["action"].float().cpu().numpy())
        ret[live] += reward[live]
        ep = info.get("episode")
        if ep is not None:
            ended = ep["env_ids"][live[ep["env_ids"]]]
            dist[ended] = np.asarray(ep["x"])[live[ep["env_ids"]]]
            live[ended] = False
        obs = torch.from_numpy(obs_np)
        if not live.any():
            break
    if live.any():   # cut at `steps`: the distance so far (A1BatchEnv: qpos x is state[:, 1], after the time)
        dist[live] = (np.asarray(env.state)[live, 1] - np.asarray(env.origins)[live, 0]
                      if hasattr(env, "origins") else np.nan)
    records = []
    ids = np.asarray(env.embodiment_ids)
    for eid in dict.fromkeys(int(e) for e in embodiment_ids):
        sel = ids == eid
        emb = suite.embodiment(eid)
        returns = ret[sel]
        records.append(dict(
            frame=int(frame), embodiment_id=eid, embodiment_name=emb.name,
            split="train" if eid < suite.num_train else "unseen",
            return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
            episodes=int(sel.sum()), returns=[float(r) for r in returns],
            x_mean=float(np.nanmean(dist[sel])) if np.isfinite(dist[sel]).any() else float("nan"), **meta))
    return records
