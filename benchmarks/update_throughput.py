"""Throughput of the world-model update and of the full update (WM + imagination + actor + critic).

    python benchmarks/update_throughput.py --preset paper --batch 16 --length 50 --precision bf16 --reps 3

Prints updates/s and ms/update for both, the peak memory, and last `full_update_ms=<median ms>`.
Random uint8 frames; method `dreamer`, phase `train` (WM with reward head) unless --method/--phase say otherwise.
"""
from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np
import torch

from dreamer_peac.agent import Agent
from dreamer_peac.config import load_config


def make_batch(B, T, A, N, obs, state_dim, device, reward=True):
    g = torch.Generator().manual_seed(0)
    b = dict(action=torch.rand(B, T, A, generator=g) * 2 - 1,
             is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.randint(0, N, (B, T), generator=g))
    b["is_first"][:, 0] = True
    if obs == "pixels":
        b["image"] = torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g)
    else:
        b["state"] = torch.randn(B, T, state_dim, generator=g)
    if reward:
        b["reward"] = torch.rand(B, T, generator=g)
    return {k: v.to(device) for k, v in b.items()}


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, reps, device):
    """-> (median wall ms, median process CPU ms). CPU time / threads approximates the wall time on an
    idle machine when the cores are shared with other jobs."""
    times, cpu = [], []
    for _ in range(reps):
        sync(device)
        t, c = time.perf_counter(), time.process_time()
        fn()
        sync(device)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    timed.last_min = min(times) * 1000
    return statistics.median(times) * 1000, statistics.median(cpu) * 1000


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="paper", choices=["paper", "small"])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=50)
    p.add_argument("--precision", default="fp32", choices=["auto", "fp32", "bf16", "fp16"])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--method", default="dreamer")
    p.add_argument("--phase", default="train", choices=["train", "pretrain", "finetune"])
    p.add_argument("--obs", default="pixels", choices=["pixels", "state"])
    p.add_argument("--compile", action="store_true")
    p.add_argument("--threads", type=int, default=0)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    over = [f"preset={args.preset}", f"method={args.method}", f"phase={args.phase}",
            f"train.precision={args.precision}", f"model.obs={args.obs}", f"train.compile={args.compile}"]
    if args.phase == "finetune":
        over.append("snapshot=none")
    cfg = load_config(over)
    device = torch.device(args.device)
    A, N, state_dim = 6, 4, 24
    obs_space = {"image": ((3, 64, 64), np.uint8)} if args.obs == "pixels" else {"state": ((state_dim,), np.float32)}
    agent = Agent(cfg, obs_space, A, N, device)
    batch = make_batch(args.batch, args.length, A, N, args.obs, state_dim, device, reward=args.phase != "pretrain")
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()

    def wm_only():
        with agent._autocast():
            loss, post, _ = agent.wm.loss(batch, agent.method.grad_heads())
        opt = agent.optims["wm"]
        opt.zero_grad(set_to_none=True)
        agent.scaler.scale(loss).backward()
        agent.scaler.unscale_(opt)
        torch.nn.utils.clip_grad_norm_(agent.groups["wm"][0], cfg.model.grad_clip, foreach=True)
        agent.scaler.step(opt)
        agent.scaler.update()

    for _ in range(args.warmup):
        wm_only()
        agent.update(batch)
    wm_ms, wm_cpu = timed(wm_only, args.reps, device)
    wm_min = timed.last_min
    full_ms, full_cpu = timed(lambda: agent.update(batch), args.reps, device)
    full_min = timed.last_min
    print(f"device={device} precision={agent.precision} preset={args.preset} batch={args.batch}x{args.length} "
          f"threads={torch.get_num_threads()} method={args.method} phase={args.phase}")
    print(f"world model : {1000 / wm_ms:7.3f} updates/s  {wm_ms:9.1f} ms/update  (process CPU {wm_cpu:9.1f} ms, min wall {wm_min:.1f} ms)")
    print(f"full update : {1000 / full_ms:7.3f} updates/s  {full_ms:9.1f} ms/update  (process CPU {full_cpu:9.1f} ms, min wall {full_min:.1f} ms)")
    print(f"load average: {' '.join(open('/proc/loadavg').read().split()[:3])} (other jobs share these cores)")
    if device.type == "cuda":
        print(f"peak_cuda_memory_mb={torch.cuda.max_memory_allocated() / 2**20:.0f}")
    print(f"peak_rss_mb={resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f}")
    print(f"full_update_ms={full_ms:.1f}")


if __name__ == "__main__":
    main()
