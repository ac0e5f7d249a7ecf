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
