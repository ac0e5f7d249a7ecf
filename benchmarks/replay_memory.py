"""Replay memory benchmark: process memory and disk bytes per stored 64x64x3 frame.

    python benchmarks/replay_memory.py                          # 200k steps, capacity 200k
    python benchmarks/replay_memory.py --steps 50000 --capacity 2000000

Fills a Replay with `--steps` frames (episodes of `--episode` steps, several interleaved workers),
samples `--batches` batches of (batch x length) windows, and prints the process memory from
/proc/self/status: VmRSS = RssAnon (private heap: Python, numpy, torch, buffers) + RssFile (pages of
mapped files that this process touched; they belong to the kernel page cache, are shared and are
dropped under memory pressure) + RssShmem. Frames live in the memmap files, so they show up in RssFile
(only while resident) and not in RssAnon; the capacity (the sparse file size) costs neither.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

import harness  # noqa: F401  (the repository on sys.path)
from dreamer_peac.replay import Replay  # noqa: E402

FRAME = (3, 64, 64)
FRAME_BYTES = int(np.prod(FRAME))          # 12,288


def mem() -> dict:
    out = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssFile", "RssShmem", "VmSize"):
            out[key] = int(value.split()[0]) * 1024
    return out


def gib(n: float) -> str:
    return f"{n / 2**30:.3f} GiB"


def report(label: str, stored_frames: int) -> dict:
    m = mem()
    need = stored_frames * FRAME_BYTES
    ratio = f"{m['VmRSS'] / need:.3f}x" if need else "n/a"
    print(f"[{label}] VmRSS {gib(m['VmRSS'])} (RssAnon {gib(m['RssAnon'])}, RssFile {gib(m['RssFile'])}, "
          f"RssShmem {gib(m['RssShmem'])}), VmSize {gib(m['VmSize'])}; stored frames {stored_frames:,} "
          f"= {gib(need)} of raw frames; VmRSS / frame bytes = {ratio}", flush=True)
    return m


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=200_000, help="frames to write")
    p.add_argument("--capacity", type=int, default=None, help="replay capacity in steps (default: --steps)")
    p.add_argument("--episode", type=int, default=500, help="steps per episode")
    p.add_argument("--workers", type=int, default=4, help="interleaved worker streams")
    p.add_argument("--batch", type=int, default=50)
    p.add_argument("--length", type=int, default=50)
    p.add_argument("--batches", type=int, default=50, help="batches to sample")
    p.add_argument("--dir", default=None, help="storage folder (default: a temporary one, removed)")
    p.add_argument("--no-durable", action="store_true", help="skip the msync at each commit")
    p.add_argument("--torch", action="store_true", help="also time the prefetching torch iterator")
    args = p.parse_args()
    capacity = args.capacity or args.steps

    folder = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="replay-bench-"))
    spec = {"image": (FRAME, np.uint8), "action": ((6,), np.float32), "reward": ((), np.float32),
            "embodiment_id": ((), np.int64)}
    print(f"storage {folder}; capacity {capacity:,} steps; writing {args.steps:,} frames "
          f"({args.workers} workers, episodes of {args.episode})", flush=True)
    baseline = report("start", 0)
    replay = Replay(folder, spec, capacity=capacity, seed=0, durable=not args.no_durable)
    try:
        apparent = sum(f.stat().st_size for f in folder.glob("*.bin"))
        report("created", 0)
        print(f"preallocated files: {gib(apparent)} apparent size (sparse)", flush=True)

        rng = np.random.default_rng(0)
        bases = [rng.integers(0, 256, FRAME, dtype=np.uint8) for _ in range(args.workers)]
        action = np.zeros(6, np.float32)
        t0 = time.time()
        for i in range(args.steps):
            w = i % args.workers
            t = (i // args.workers) % args.episode
            frame = bases[w] + np.uint8(t % 256)
            replay.add({"image": frame, "action": action, "reward": 0.0, "embodiment_id": w,
                        "is_first": t == 0}, worker=w)
        replay.flush()
        fill_s = time.time() - t0
        stored = len(replay)
        print(f"filled {args.steps:,} steps in {fill_s:.1f} s ({args.steps / fill_s:,.0f} steps/s); "
              f"{stored:,} committed in {replay.num_episodes} episodes", flush=True)
        after_fill = report("after fill", stored)

        disk = sum(f.stat().st_blocks * 512 for f in folder.glob("*.bin"))
        image_disk = (folder / "image.bin").stat().st_blocks * 512
        print(f"disk: {gib(disk)} allocated for all keys = {disk / stored:,.0f} bytes per stored step "
              f"(image file alone {image_disk / stored:,.0f} bytes per frame; raw frame {FRAME_BYTES:,})",
              flush=True)

        t0 = time.time()
        for _ in range(args.batches):
            batch = replay.sample(args.batch, args.length)
        sample_s = (time.time() - t0) / args.batches
        batch_bytes = sum(v.nbytes for v in batch.values())
        print(f"sampled {args.batches} batches of {args.batch}x{args.length}: {sample_s * 1e3:.1f} ms per "
              f"batch ({batch_bytes / 2**20:.1f} MiB each)", flush=True)
        after_sample = report("after sampling", stored)

        if args.torch:
            import torch  # noqa: F401  (counted in RssAnon from here on)
            ds = replay.dataset(args.batch, args.length, "cpu", prefetch=2)
            next(ds)
            t0 = time.time()
            for _ in range(args.batches):
                next(ds)
            print(f"prefetch iterator: {(time.time() - t0) / args.batches * 1e3:.1f} ms per batch", flush=True)
            report("after torch iterator", stored)

        need = stored * FRAME_BYTES
        live = 2 * batch_bytes                 # the batch being built and the previous one
        live += replay.buffered_bytes          # the workers' RAM episode buffers
        start = baseline["RssAnon"]
        print("\nsummary:")
        print(f"  raw frame bytes stored           {gib(need)} ({FRAME_BYTES:,} bytes x {stored:,})")
        print(f"  VmRSS after sampling             {gib(after_sample['VmRSS'])} = "
              f"{after_sample['VmRSS'] / need:.3f}x the stored frame bytes, "
              f"{after_sample['VmRSS'] / (need + live):.3f}x stored + in-RAM frames (goal <= 1.1x)")
        print(f"  RssAnon (private heap)           {gib(after_sample['RssAnon'])}: interpreter+numpy "
              f"{gib(start)}, replay {gib(after_sample['RssAnon'] - start)} "
              f"(2 live batches {gib(2 * batch_bytes)}, worker episode buffers {gib(replay.buffered_bytes)}); "
              f"does not grow with capacity or stored frames")
        print(f"  RssFile (mapped page cache)      {gib(after_sample['RssFile'])} = "
              f"{after_sample['RssFile'] / stored:,.0f} bytes per stored frame "
              f"(shared libraries {gib(baseline['RssFile'])} included)")
        print(f"  capacity {capacity:,} steps = {gib(apparent)} of sparse files, "
              f"{gib(disk)} actually on disk")
    finally:
        replay.close()
        if not args.dir:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
