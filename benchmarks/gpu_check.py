"""One go on a CUDA GPU: the CUDA-only tests, update speed per precision, EGL collection, a pre-training slice.

    python benchmarks/gpu_check.py                 # on a CUDA machine: about 8 minutes, one table
    python benchmarks/gpu_check.py --smoke         # CPU, tiny sizes, seconds: the same code paths
    python benchmarks/gpu_check.py --out gpu.json  # also write the rows as JSON

Sections (each row is measured, or says why not: "skipped: ..." / "error: ..."; one failing row never
stops the others):

1. tests    pytest on the tests that need CUDA: those marked `cuda`, and those with a skipif whose
            reason names CUDA (selected by a small collection plugin, so no list to keep in sync).
2. update   Agent.update at the paper preset, batch 50x50, method peac_lbs, phase pretrain, random
            uint8 frames, for fp32 / bf16 / fp16 (+GradScaler) x torch.compile off / on:
              full_update_ms = median wall ms of `agent.update` (after warm-up),
              wm_share       = wm_ms / full_update_ms, wm_ms = the median of the world-model part alone
                               (loss + method world-model losses, backward into the world-model group,
                               clip, Adam step), timed separately,
              peak_mem_mb    = torch.cuda.max_memory_allocated over that configuration.
3. collect  frames/s of envs.vector.VectorEnv with 1, 4, 8, 16 workers (walker mass 1.0, 64x64,
            action repeat 2, random actions), rendering with MUJOCO_GL=egl; a frame = one control step.
4. slice    `dreamer-peac pretrain method=peac_lbs preset=paper` for 20k frames (the one training loop;
            one worker process per embodiment, env.parallel=true): frames/s and updates/s after the seed
            frames (from metrics.jsonl), and the projected wall-clock of 2M frames = 2M / that frames/s
            (the issue's goal: <= 2 h on one H100).

--smoke: the small preset, batch 4x8, 2 timed reps, fp32/bf16 only (fp16 needs CUDA), no compile,
1 and 2 workers, a 160-frame slice with 40-frame episodes, the tests of tests/test_replay.py only.
It checks that the script works, not speed.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

Row = Dict[str, object]


def row(section: str, case: str, **values) -> Row:
    return dict(section=section, case=case, **values)


def guarded(section: str, case: str, fn: Callable[[], Dict[str, object]]) -> Row:
    """Run one measurement; an exception becomes an "error: ..." row instead of ending the check."""
    t0 = time.time()
    try:
        out = row(section, case, **fn())
    except Exception as exc:  # noqa: BLE001 (reported in the table)
        msg = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        out = row(section, case, status="error: " + msg[:300])
    out["row_s"] = round(time.time() - t0, 1)
    return out


# ----------------------------------------------------------------------------------------------
# 1. CUDA-only tests
# ----------------------------------------------------------------------------------------------
PLUGIN = '''
import pytest

def _needs_cuda(item):
    if item.get_closest_marker("cuda") is not None:
        return True
    for m in item.iter_markers("skipif"):
        if "cuda" in str(m.kwargs.get("reason", "")).lower():
            return True
    return False

def pytest_collection_modifyitems(config, items):
    keep = [i for i in items if _needs_cuda(i)]
    config.hook.pytest_deselected(items=[i for i in items if i not in keep])
    items[:] = keep
'''


def cuda_tests(paths: List[str], timeout: int) -> Row:
    """pytest on the CUDA-only tests under `paths`; -> counts parsed from pytest's summary line."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "cuda_only_plugin.py").write_text(PLUGIN)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([tmp, str(ROOT), os.environ.get("PYTHONPATH", "")]))
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "cuda_only_plugin", "-m", "not slow", "-rs",
               "-p", "no:cacheprovider", *paths]
        t0 = time.time()
        out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    lines = [l for l in out.stdout.splitlines() if l.strip()]
    summary = lines[-1] if lines else out.stderr.strip()[-200:]
    counts = {}
    for n, word in re.findall(r"(\d+) (passed|failed|skipped|errors?|deselected)", summary):
        counts[word.rstrip("s") if word.startswith("error") else word] = int(n)
    status = "ok" if out.returncode in (0, 5) and not counts.get("failed") and not counts.get("error") else "FAILED"
    if out.returncode == 5:
        summary = "no CUDA-only tests collected"
    return dict(status=status, passed=counts.get("passed", 0), failed=counts.get("failed", 0),
                skipped=counts.get("skipped", 0), seconds=round(time.time() - t0, 1), detail=summary[:200])


# ----------------------------------------------------------------------------------------------
# 2. Update speed
# ----------------------------------------------------------------------------------------------
def wm_step(agent, batch) -> None:
    """The world-model part of an update alone: losses, backward into the "wm" group, clip, Adam."""
    import torch

    with agent._autocast():
        post_loss, post, _ = agent.wm.loss(batch, agent.method.grad_heads())
        extra, _ = agent.method.wm_losses(post, batch)
        loss = post_loss + sum(extra.values()) if extra else post_loss
    params, opt = agent.groups["wm"][0], agent.optims["wm"]
    opt.zero_grad(set_to_none=True)
    agent.scaler.scale(loss).backward(inputs=params)
    agent.scaler.unscale_(opt)
    torch.nn.utils.clip_grad_norm_(params, agent.cfg.model.grad_clip, foreach=True)
    agent.scaler.step(opt)
    agent.scaler.update()


def timed_ms(fn, reps: int, device) -> float:
    import torch

    times = []
    for _ in range(reps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append((time.perf_counter() - t) * 1000)
    return statistics.median(times)


def update_speed(preset: str, batch: int, length: int, precision: str, compile_: bool, reps: int, warmup: int,
                 device_name: str) -> Dict[str, object]:
    import numpy as np
    import torch

    from dreamer_peac.agent import Agent
    from dreamer_peac.config import load_config

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from update_throughput import make_batch

    device = torch.device(device_name)
    cfg = load_config([f"preset={preset}", "method=peac_lbs", "phase=pretrain", f"train.precision={precision}",
                       f"train.compile={str(compile_).lower()}"])
    A, N = 6, 5
    agent = Agent(cfg, {"image": ((3, 64, 64), np.uint8)}, A, N, device)
    b = make_batch(batch, length, A, N, "pixels", 24, device, reward=False)
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    for _ in range(warmup):
        agent.update(b)
        wm_step(agent, b)
    warm_s = time.perf_counter() - t0
    full = timed_ms(lambda: agent.update(b), reps, device)
    wm = timed_ms(lambda: wm_step(agent, b), reps, device)
    out = dict(status="ok", full_update_ms=round(full, 1), wm_ms=round(wm, 1), wm_share=round(wm / full, 2),
               warmup_s=round(warm_s, 1))
    if device.type == "cuda":
        out["peak_mem_mb"] = round(torch.cuda.max_memory_allocated() / 2**20)
    del agent, b
    if device.type == "cuda":
        torch.cuda.empty_cache()
    return out


# ----------------------------------------------------------------------------------------------
# 3. Collection with the vector env
# ----------------------------------------------------------------------------------------------
def collect_fps(workers: int, steps: int, episode_frames: int) -> Dict[str, object]:
    import functools

    import numpy as np

    import envs
    from envs.rendering import ensure_backend
    from envs.vector import VectorEnv

    backend = ensure_backend()
    eid = envs.get_suite("walker_mass").embodiment_by_scale(1.0).id
    fns = [functools.partial(envs.make_env, "walker_mass", "stand", eid, seed=i, image_size=64, action_repeat=2,
                             episode_frames=episode_frames) for i in range(workers)]
    vec = VectorEnv(fns, copy=False)
    try:
        rng = np.random.default_rng(0)
        vec.reset(seeds=list(range(workers)))
        vec.step(rng.uniform(-1, 1, (workers,) + vec.action_space.shape))  # warm-up
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = vec.step(rng.uniform(-1, 1, (workers,) + vec.action_space.shape))
            done = term | trunc
            if done.any():
                vec.reset(seeds=[None] * workers, mask=done)
        dt = time.perf_counter() - t0
    finally:
        vec.close()
    return dict(status="ok", frames_per_s=round(steps * 2 * workers / dt, 1), backend=backend)


# ----------------------------------------------------------------------------------------------
# 4. Pre-training slice through the CLI
# ----------------------------------------------------------------------------------------------
def pretrain_slice(words: List[str], frames: int, seed_frames: int, log_every: int) -> Dict[str, object]:
    from dreamer_peac.cli import main as cli_main

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "slice"
        t0 = time.time()
        rc = cli_main(["pretrain", "method=peac_lbs", *words, f"train.frames={frames}",
                       f"train.seed_frames={seed_frames}", f"train.log_every={log_every}",
                       "train.snapshot_frames=[]", "logger.progress=false", "logger.tensorboard=false",
                       f"run_dir={run}"])
        wall = time.time() - t0
        if rc != 0:
            raise RuntimeError(f"pretrain exited with status {rc}")
        recs = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines() if l.strip()]
    steady = [r for r in recs if "fps" in r and r["step"] > seed_frames + log_every]
    if not steady:
        steady = [r for r in recs if "fps" in r]
    fps = statistics.mean(r["fps"] for r in steady)
    first, last = steady[0], recs[-1]
    upd = [r for r in recs if "updates" in r]
    updates = upd[-1]["updates"] if upd else float("nan")
    # updates/s in the steady part: the update count per frame there times the frame rate
    ratio = (upd[-1]["updates"] - first.get("updates", 0)) / max(upd[-1]["step"] - first["step"], 1) if upd else 0
    return dict(status="ok", frames_per_s=round(fps, 1), updates_per_s=round(fps * ratio, 2),
                projected_2M_h=round(2_000_000 / fps / 3600, 2), wall_s=round(wall, 1), updates=updates,
                frames=last["step"])


# ----------------------------------------------------------------------------------------------
def print_table(rows: List[Row], header: str) -> None:
    """One markdown table: section | case | status | the row's measurements as key=value."""
    print(header)
    print("| section | case | status | result |")
    print("|---|---|---|---|")
    for r in rows:
        rest = ", ".join(f"{k}={v}" for k, v in r.items() if k not in ("section", "case", "status"))
        print(f"| {r['section']} | {r['case']} | {r.get('status', '')} | {rest} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--smoke", action="store_true", help="CPU, tiny sizes, seconds: checks the script works")
    p.add_argument("--out", type=Path, help="also write the rows as JSON here")
    p.add_argument("--sections", default="tests,update,collect,slice",
                   help="comma-separated subset of tests,update,collect,slice")
    args = p.parse_args(argv)
    import torch

    cuda = torch.cuda.is_available()
    if not cuda and not args.smoke:
        print("no CUDA device: run with --smoke on a CPU (tiny sizes) or on a CUDA machine", file=sys.stderr)
        return 2
    os.environ.setdefault("MUJOCO_GL", "egl")
    sections = set(args.sections.split(","))
    unknown = sections - {"tests", "update", "collect", "slice"}
    if unknown:
        p.error(f"unknown sections {sorted(unknown)}; choose from tests,update,collect,slice")
    device = "cuda" if cuda and not args.smoke else "cpu"
    t_start = time.time()
    rows: List[Row] = []

    if "tests" in sections:
        paths = ["tests/test_replay.py"] if args.smoke else ["tests"]
        rows.append(guarded("tests", "CUDA-only tests" + (" (smoke: test_replay.py)" if args.smoke else ""),
                            lambda: cuda_tests(paths, timeout=300)))

    if "update" in sections:
        if args.smoke:
            preset, B, T, reps, warm, precisions, compiles = "small", 4, 8, 2, 1, ["fp32", "bf16", "fp16"], [False]
        else:
            preset, B, T, reps, warm, precisions, compiles = "paper", 50, 50, 10, 3, ["fp32", "bf16", "fp16"], [False, True]
        for compile_ in compiles:
            for prec in precisions:
                case = f"{preset} {B}x{T} {prec}{' +GradScaler' if prec == 'fp16' else ''} compile={compile_}"
                if prec == "fp16" and device == "cpu":
                    rows.append(row("update", case, status="skipped: fp16 needs CUDA"))
                    continue
                rows.append(guarded("update", case, lambda: update_speed(preset, B, T, prec, compile_, reps, warm, device)))
                print(f"[gpu_check] {rows[-1]}", flush=True)

    if "collect" in sections:
        for w in ([1, 2] if args.smoke else [1, 4, 8, 16]):
            rows.append(guarded("collect", f"VectorEnv {w} worker{'s' if w > 1 else ''}",
                                lambda: collect_fps(w, steps=5 if args.smoke else 150,
                                                    episode_frames=40 if args.smoke else 1000)))
            print(f"[gpu_check] {rows[-1]}", flush=True)

    if "slice" in sections:
        if args.smoke:
            words = ["preset=small", "train.batch_size=4", "train.batch_length=8", "train.train_every=40",
                     "env.episode_frames=40", "model.horizon=3", "train.device=cpu"]
            frames, seed_frames, log_every = 160, 80, 40
        else:
            words = ["preset=paper", "env.parallel=true", "train.device=cuda"]
            frames, seed_frames, log_every = 20_000, 4_000, 2_000
        rows.append(guarded("slice", f"pretrain peac_lbs {'small (smoke)' if args.smoke else 'paper'} {frames} frames",
                            lambda: pretrain_slice(words, frames, seed_frames, log_every)))

    name = torch.cuda.get_device_name(0) if device == "cuda" else "CPU (smoke: not a speed measurement)"
    header = (f"gpu_check on {name}; torch {torch.__version__}; MUJOCO_GL={os.environ.get('MUJOCO_GL')}; "
              f"total {time.time() - t_start:.0f} s")
    print_table(rows, header)
    if args.out:
        args.out.write_text(json.dumps(dict(device=name, torch=torch.__version__, rows=rows), indent=1))
    bad = [r for r in rows if str(r.get("status", "")).startswith(("error", "FAILED"))]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
