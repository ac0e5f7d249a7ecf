"""Collection throughput: synchronous against asynchronous collection (train.async_collect), one run.

    python benchmarks/async_collect.py                        # small preset, pixels, walker_mass, 5 workers
    python benchmarks/async_collect.py --rounds 3 --frames 6000 --seed-frames 1000 --method peac_lbs

Each side is a real reward-free pre-training (`dreamer-peac pretrain`, env.parallel=true: one vector-env
worker per training embodiment) with the same settings and seed; only train.async_collect differs.
The runs are INTERLEAVED (sync, async, then async, sync, ...) so that a machine that drifts (other jobs
on shared cores) slows both sides alike.

Measured on the learning part of each run only (after the seed frames, so that the startup, the worker
spawn and the random-action phase do not count): frames/s = frames / wall-clock, from the trainer's
per-interval `fps` records in metrics.jsonl; updates/s from its `updates` counter; `env wait`
is the mean time per vector step that the learner spent waiting for the envs after its updates
(synchronous: the whole env step; asynchronous: what the updates did not hide). Each side's figure is
its best round (the least disturbed); the median is printed too. The last lines are machine-readable:
`fps[sync]=...`, `fps[async]=...`, `speedup=...`.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import harness  # noqa: F401  (the repository on sys.path)
from harness.timing import rounds


def run_once(args, asynchronous: bool, root: Path, tag: str) -> dict:
    from dreamer_peac.cli import main

    run = root / tag
    overrides = [f"preset={args.preset}", f"method={args.method}", f"env.suite={args.suite}",
                 f"env.embodiments={args.embodiments}", "env.parallel=true",
                 f"train.async_collect={str(asynchronous).lower()}", f"model.obs={args.obs}",
                 f"train.frames={args.seed_frames + args.frames}", f"train.seed_frames={args.seed_frames}",
                 f"train.train_every={args.train_every}", f"train.log_every={args.log_every}",
                 f"env.episode_frames={args.episode_frames}", "train.snapshot_frames=[]",
                 "train.checkpoint_minutes=1000", "logger.progress=false", "logger.tensorboard=false",
                 f"seed={args.seed}", f"run_dir={run}", *args.override]
    load = os.getloadavg()[0]  # other jobs on the machine: printed with each round
    t0 = time.perf_counter()
    if main(["pretrain", *overrides]) != 0:
        raise SystemExit(f"the {tag} run failed; see {run / 'run.log'}")
    wall = time.perf_counter() - t0
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines() if l.strip()]
    rows = [r for r in rows if "fps" in r]
    # intervals that lie wholly in the learning part (the first one after the seed frames starts at it)
    learn, prev = [], None
    for r in rows:
        if prev is not None and prev["step"] >= args.seed_frames:
            learn.append((r["step"] - prev["step"], r["updates"] - prev["updates"], r["fps"],
                          r.get("time/env_wait_ms", float("nan"))))
        prev = r
    if not learn:
        raise SystemExit("no log interval lies after the seed frames: raise --frames or lower --log-every")
    frames = sum(f for f, _, _, _ in learn)
    updates = sum(u for _, u, _, _ in learn)
    if updates == 0:
        raise SystemExit("no update ran in the measured frames: episodes must end (env.episode_frames x "
                         "workers) before the seed frames do; lower --episode-frames")
    seconds = sum(f / fps for f, _, fps, _ in learn)
    wait = sum(f * w for f, _, _, w in learn) / frames
    return dict(frames=frames, updates=updates, seconds=seconds, fps=frames / seconds, ups=updates / seconds,
                wait_ms=wait, wall=wall, load=load)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--method", default="peac_lbs")
    p.add_argument("--suite", default="walker_mass")
    p.add_argument("--embodiments", default="train", help="one worker each (walker_mass train: 5)")
    p.add_argument("--obs", default="pixels", choices=["pixels", "state"])
    p.add_argument("--frames", type=int, default=2000, help="measured frames after the seed frames")
    p.add_argument("--seed-frames", type=int, default=1000)
    p.add_argument("--train-every", type=int, default=10, help="frames per update (the paper's 10)")
    p.add_argument("--log-every", type=int, default=500)
    p.add_argument("--episode-frames", type=int, default=200,
                   help="short episodes, so that replay holds whole ones when the seed frames end")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--override", nargs="*", default=[], help="more key=value config overrides for both sides")
    args = p.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

    results = {"sync": [], "async": []}
    with tempfile.TemporaryDirectory(prefix="async_collect_") as tmp:
        for r, order in rounds(("sync", "async"), args.rounds):
            for side in order:
                res = run_once(args, side == "async", Path(tmp), f"{side}-{r}")
                results[side].append(res)
                print(f"round {r} {side:5s}: {res['fps']:7.1f} frames/s  {res['ups']:5.2f} updates/s  "
                      f"env wait {res['wait_ms']:6.1f} ms/step  ({res['frames']} frames, {res['updates']} "
                      f"updates in {res['seconds']:.1f} s; "
                      f"run {res['wall']:.1f} s; load average {res['load']:.1f})", flush=True)

    import torch

    print()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch "
          f"{torch.__version__}, threads {torch.get_num_threads()}; {args.preset} preset, {args.obs}, "
          f"{args.method} on {args.suite} ({args.embodiments}), 1 update per {args.train_every} frames, "
          f"{args.frames} measured frames after {args.seed_frames} seed frames, {args.rounds} interleaved rounds")
    print()
    print("| collection | frames/s (best) | frames/s (median) | updates/s (best) | env wait ms/step (best round) |")
    print("|---|---|---|---|---|")
    best = {}
    for side in ("sync", "async"):
        rs = results[side]
        b = max(rs, key=lambda x: x["fps"])
        best[side] = b["fps"]
        print(f"| {side} | {b['fps']:.1f} | {statistics.median(x['fps'] for x in rs):.1f} | {b['ups']:.2f} | "
              f"{b['wait_ms']:.1f} |")
    print()
    print(f"fps[sync]={best['sync']:.2f}")
    print(f"fps[async]={best['async']:.2f}")
    print(f"speedup={best['async'] / best['sync']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
