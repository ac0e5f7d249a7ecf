"""One go on a CUDA GPU: the CUDA-only tests, update speed per precision, EGL collection, a pre-training
slice, and the CUDA code paths that nothing else runs; bounded to about 8 minutes.

    python benchmarks/gpu_check.py                 # on a CUDA machine: at most --budget-s (480 s), one table
    python benchmarks/gpu_check.py --smoke         # CPU, tiny sizes: the same code paths (a minute or two)
    python benchmarks/gpu_check.py --out gpu.json  # also write the rows as JSON

Each row is measured, or says why not ("skipped: ..." / "error: ..."); one failing row never stops the
others. Every row but the first runs in a child process of its own with a time limit (ROW_LIMIT_S, cut
to what is left of --budget-s): a CUDA error that sticks to a context (a device-side assert, an illegal
address) or a hang ends that row only ("error: timed out after N s"), and the next row starts on a
fresh context. The limits add up to the budget, so the check ends within it whatever happens.

Sections:
1. tests    pytest on the tests that need CUDA: those marked `cuda`, and those with a skipif whose
            reason names CUDA (selected by a small collection plugin, so no list to keep in sync).
2. update   Agent.update at the paper preset, batch 50x50, method peac_lbs, phase pretrain, random
            uint8 frames: fp32 with TF32 off (IEEE fp32, what the parity harness compares), fp32 with
            TF32 on (matmuls and convolutions in TF32, what a user wants on Ampere and later), bf16,
            fp16 (+GradScaler), then bf16 with train.compile=true, which also times the compiled policy
            at the acting batch sizes (1 and 5 observations, walker_mass's env count):
              full_update_ms = median wall ms of `agent.update` (after warm-up),
              wm_share       = wm_ms / full_update_ms, wm_ms = the median of the world-model part alone,
              peak_mem_mb    = torch.cuda.max_memory_allocated over that configuration,
              warmup_s       = the warm-up updates (with compile: the compilation),
              acting_ms_bN   = median ms of agent.policy on N observations (compile row).
3. collect  frames/s of envs.vector.VectorEnv with 1, 4, 8 workers (walker mass 1.0, 64x64, action repeat
            2, random actions); a frame = one control step. `gl_renderer` / `gl_vendor` are the GL
            strings of the context the workers render in (MUJOCO_GL=egl is preset, which skips the
            backend probe: where a container lacks NVIDIA's graphics capability EGL falls back to Mesa's
            software renderer, "llvmpipe", and the row says so in its status); `egl_device` is the
            MUJOCO_EGL_DEVICE_ID the run chose (envs/rendering.py assign_egl_device).
4. slice    `dreamer-peac pretrain method=peac_lbs preset=paper` for 6k frames (1k seed frames, so 500
            updates; one worker process per embodiment, env.parallel=true): frames/s and updates/s after
            the seed frames (from metrics.jsonl), and the projected wall-clock of 2M frames = 2M / that
            frames/s (the goal: <= 2 h on one H100). Short enough for the budget; the first logged
            interval after the seed frames is left out of the mean.
5. paths    the CUDA code paths that no mode above runs, each through the command line on a tiny run
            (small preset, pixels, walker_mass embodiments 0 and 1): fp16 in the training loop with its GradScaler written
            into a checkpoint and loaded on resume, and the CUDA branch of restore_rng (through a file,
            as on resume: the CUDA random stream repeats); a fine-tuning step from that run's snapshot
            with evaluate() on CUDA; the asynchronous collector (env.parallel=true
            train.async_collect=true) beside a CUDA learner.

--smoke: the small preset, batch 4x8, 2 timed reps, no TF32 / fp16 rows (CUDA settings), no compile, 1 and
2 workers, a 160-frame slice with 40-frame episodes, the paths in fp32 on the CPU (the CUDA RNG branch
reports "no CUDA"), the tests of tests/test_replay.py only. It checks that the script works, not speed.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

Row = Dict[str, object]

# seconds per row on a CUDA machine; they add up to DEFAULT_BUDGET_S (8 minutes)
ROW_LIMIT_S = {"tests": 75, "update": 25, "update_compile": 70, "collect": 20, "slice": 75,
               "paths_fp16_resume": 40, "paths_finetune": 30, "paths_async": 30}
DEFAULT_BUDGET_S = 480
SMOKE_ROW_LIMIT_S = 300   # a loaded CPU; the smoke run has no budget
SOFTWARE_GL = ("llvmpipe", "softpipe", "swrast", "software")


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
# Rows in child processes
# ----------------------------------------------------------------------------------------------
def in_child(fn: str, limit: float, **kwargs) -> Dict[str, object]:
    """Run CHILD_FUNCS[fn](**kwargs) in a child process (its own CUDA context) for at most `limit` s;
    -> its result, or an "error: ..." status (timed out and killed, or the child died)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(dict(fn=fn, kwargs=kwargs))]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)   # its own group: env workers are killed with it
    try:
        out, err = proc.communicate(timeout=max(1.0, limit))
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return dict(status=f"error: timed out after {limit:.0f} s (row limit; the child was killed)")
    results = [l[4:] for l in out.splitlines() if l.startswith("ROW ")]
    if results:
        return json.loads(results[-1])
    tail = [l for l in err.strip().splitlines() if l.strip()][-1:] or [f"exit status {proc.returncode}"]
    return dict(status=f"error: the child died (exit status {proc.returncode}): {tail[0][:250]}")


def child_main(spec: str) -> int:
    data = json.loads(spec)
    try:
        out = CHILD_FUNCS[data["fn"]](**data["kwargs"])
    except Exception as exc:  # noqa: BLE001 (reported in the table)
        out = dict(status="error: " + f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300])
    print("ROW " + json.dumps(out, default=str), flush=True)
    return 0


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


def cuda_tests(paths: List[str], timeout: float) -> Row:
    """pytest on the CUDA-only tests under `paths`; -> counts parsed from pytest's summary line."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "cuda_only_plugin.py").write_text(PLUGIN)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([tmp, str(ROOT), os.environ.get("PYTHONPATH", "")]))
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "cuda_only_plugin", "-m", "not slow", "-rs",
               "-p", "no:cacheprovider", *paths]
        t0 = time.time()
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        try:
            stdout, stderr = proc.communicate(timeout=max(1.0, timeout))
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            return dict(status=f"error: timed out after {timeout:.0f} s (row limit; pytest was killed)")
    lines = [l for l in stdout.splitlines() if l.strip()]
    summary = lines[-1] if lines else stderr.strip()[-200:]
    counts = {}
    for n, word in re.findall(r"(\d+) (passed|failed|skipped|errors?|deselected)", summary):
        counts[word.rstrip("s") if word.startswith("error") else word] = int(n)
    status = "ok" if proc.returncode in (0, 5) and not counts.get("failed") and not counts.get("error") else "FAILED"
    if proc.returncode == 5:
        summary = "no CUDA-only tests collected"
    return dict(status=status, passed=counts.get("passed", 0), failed=counts.get("failed", 0),
                skipped=counts.get("skipped", 0), seconds=round(time.time() - t0, 1), detail=summary[:200])


# ----------------------------------------------------------------------------------------------
# 2. Update speed
# ----------------------------------------------------------------------------------------------
def set_tf32(on: bool) -> str:
    """TF32 for fp32 matmuls and convolutions on CUDA (torch's fp32_precision API; its legacy allow_tf32
    flags where that API is missing). -> the setting as torch reports it."""
    import torch

    mode = "tf32" if on else "ieee"
    if hasattr(torch.backends.cuda.matmul, "fp32_precision"):
        torch.backends.cuda.matmul.fp32_precision = mode
        torch.backends.cudnn.conv.fp32_precision = mode
        return f"matmul={torch.backends.cuda.matmul.fp32_precision} conv={torch.backends.cudnn.conv.fp32_precision}"
    torch.backends.cuda.matmul.allow_tf32 = on
    torch.backends.cudnn.allow_tf32 = on
    return f"allow_tf32={on}"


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


def image_batch(B: int, T: int, A: int, N: int, device):
    import torch

    g = torch.Generator().manual_seed(0)
    b = dict(image=torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g),
             action=torch.rand(B, T, A, generator=g) * 2 - 1, is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.randint(0, N, (B, 1), generator=g).expand(B, T).clone(),
             is_terminal=torch.zeros(B, T, dtype=torch.bool))
    b["is_first"][:, 0] = True
    return {k: v.to(device) for k, v in b.items()}


def update_speed(preset: str, batch: int, length: int, precision: str, compile_: bool, reps: int, warmup: int,
                 device_name: str, tf32: Optional[bool] = None, acting: List[int] = ()) -> Dict[str, object]:
    import numpy as np
    import torch

    from dreamer_peac.backbones.dreamer.agent import Agent
    from dreamer_peac.config import load_config

    device = torch.device(device_name)
    out: Dict[str, object] = {"status": "ok"}
    if tf32 is not None:
        out["tf32"] = set_tf32(tf32)
    cfg = load_config([f"preset={preset}", "method=peac_lbs", "phase=pretrain", f"train.precision={precision}",
                       f"train.compile={str(compile_).lower()}", f"train.device={device.type}"])
    A, N = 6, 5
    agent = Agent(cfg, {"image": ((3, 64, 64), np.uint8)}, A, N, device)
    b = image_batch(batch, length, A, N, device)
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
    out.update(full_update_ms=round(full, 1), wm_ms=round(wm, 1), wm_share=round(wm / full, 2),
               warmup_s=round(warm_s, 1))
    for n in acting:   # the policy as the collector calls it, on n observations
        obs = dict(image=torch.randint(0, 256, (n, 3, 64, 64), dtype=torch.uint8, device=device),
                   is_first=torch.zeros(n, dtype=torch.bool, device=device),
                   embodiment_id=torch.zeros(n, dtype=torch.long, device=device))
        state = {"s": None}

        def act():
            _, state["s"] = agent.policy(obs, state["s"], "explore")

        t0 = time.perf_counter()
        act()
        out[f"acting_first_s_b{n}"] = round(time.perf_counter() - t0, 1)   # with compile: its compilation
        out[f"acting_ms_b{n}"] = round(timed_ms(act, max(reps, 5), device), 2)
    if device.type == "cuda":
        out["peak_mem_mb"] = round(torch.cuda.max_memory_allocated() / 2**20)
    return out


# ----------------------------------------------------------------------------------------------
# 3. Collection with the vector env
# ----------------------------------------------------------------------------------------------
def gl_strings() -> Dict[str, str]:
    """GL_RENDERER / GL_VENDOR of a context made as the env workers make theirs (MUJOCO_GL, and with EGL
    MUJOCO_EGL_DEVICE_ID)."""
    import mujoco
    from OpenGL import GL

    ctx = mujoco.GLContext(16, 16)
    ctx.make_current()
    try:
        return dict(gl_renderer=GL.glGetString(GL.GL_RENDERER).decode(), gl_vendor=GL.glGetString(GL.GL_VENDOR).decode())
    finally:
        try:
            ctx.free()
        except Exception:  # noqa: BLE001 - freeing a probe context; the strings are read
            pass


def collect_fps(workers: int, steps: int, episode_frames: int) -> Dict[str, object]:
    import functools

    import numpy as np

    import envs
    from envs.rendering import ensure_backend
    from envs.vector import VectorEnv

    backend = ensure_backend()
    strings = gl_strings()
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
    software = any(s in strings["gl_renderer"].lower() for s in SOFTWARE_GL)
    status = f"ok (software GL: {strings['gl_renderer']})" if software else "ok"
    return dict(status=status, frames_per_s=round(steps * 2 * workers / dt, 1), backend=backend,
                egl_device=os.environ.get("MUJOCO_EGL_DEVICE_ID"), **strings)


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
# 5. CUDA code paths on tiny runs
# ----------------------------------------------------------------------------------------------
TINY_RUN = ["preset=small", "env.suite=walker_mass", "env.embodiments=0,1", "env.episode_frames=40",
            "train.batch_size=4", "train.batch_length=8", "train.seed_frames=40", "train.train_every=20",
            "train.log_every=80", "env.eval_embodiments=0",
            "train.replay_capacity=10000", "model.horizon=3", "logger.tensorboard=false", "logger.progress=false",
            "train.checkpoint_minutes=0", "train.snapshot_frames=[]"]


def _cli(words: List[str]) -> None:
    from dreamer_peac.cli import main as cli_main

    rc = cli_main(words)
    if rc != 0:
        raise RuntimeError(f"dreamer-peac {words[0]} exited with status {rc}")


def _latest(run: Path) -> dict:
    import torch

    ckpt = sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1]
    return torch.load(ckpt, map_location="cpu", weights_only=True)


def path_fp16_resume(run_dir: str, device: str, precision: str) -> Dict[str, object]:
    """fp16 training loop, GradScaler into the checkpoint and back on resume; CUDA restore_rng."""
    import torch

    from dreamer_peac.checkpoint import Checkpointer, capture_rng, restore_rng

    run = Path(run_dir)
    words = ["pretrain", "method=peac_lbs", *TINY_RUN, f"train.device={device}", f"train.precision={precision}",
             f"run_dir={run}"]
    _cli(words + ["train.frames=80"])
    first = _latest(run)
    _cli(words + ["train.frames=160"])          # the same command again: resumes
    at = first["counters"]["frames"]
    resumed = f"resumed from checkpoint at frame {at}" in (run / "run.log").read_text()
    last = _latest(run)
    scaler = last["agent"]["scaler"]
    out = dict(status="ok", resumed=resumed, updates=last["counters"]["updates"],
               scaler_saved=first["agent"]["scaler"], scaler_after_resume=scaler)
    if precision == "fp16" and not ("scale" in first["agent"]["scaler"] and "scale" in scaler):
        out["status"] = "FAILED: no GradScaler state in the fp16 checkpoints"
    if not resumed:
        out["status"] = f"FAILED: the second run did not resume from the checkpoint at frame {at}"
    # the CUDA branch of restore_rng, through a file as on resume
    if torch.cuda.is_available():
        ck = Checkpointer(run / "rng_check")
        ck.save({"config": {}, "rng": capture_rng()}, 1)
        a = torch.rand(4, device="cuda")
        restore_rng(ck.load_latest()["rng"])
        b = torch.rand(4, device="cuda")
        out["cuda_rng_repeats"] = bool(torch.equal(a, b))
        if not out["cuda_rng_repeats"]:
            out["status"] = "FAILED: the CUDA random stream did not repeat after restore_rng"
    else:
        out["cuda_rng_repeats"] = "no CUDA"
    return out


def path_finetune(run_dir: str, snapshot_run: str, device: str, precision: str) -> Dict[str, object]:
    """A fine-tuning step from the fp16 run's snapshot, with evaluate() on the device."""
    run = Path(run_dir)
    snaps = sorted((Path(snapshot_run) / "snapshots").glob("*.pt"))
    if not snaps:
        return dict(status="skipped: the fp16 resume row wrote no snapshot")
    _cli(["finetune", f"snapshot={snaps[-1]}", "task=stand", *TINY_RUN, f"train.device={device}",
          f"train.precision={precision}", "train.frames=80", "train.eval_every=80", "train.eval_episodes=1",
          f"run_dir={run}"])
    evals = [json.loads(l) for l in (run / "eval.jsonl").read_text().splitlines() if l.strip()]
    last = _latest(run)
    return dict(status="ok" if evals and last["counters"]["updates"] > 0 else "FAILED: no update or no evaluation",
                updates=last["counters"]["updates"], eval_return=evals[-1]["return_mean"] if evals else None)


def path_async(run_dir: str, device: str, precision: str) -> Dict[str, object]:
    """The asynchronous collector (env workers step while the learner updates) beside the device."""
    run = Path(run_dir)
    _cli(["pretrain", "method=peac_lbs", *TINY_RUN, "env.parallel=true", "train.async_collect=true",
          f"train.device={device}", f"train.precision={precision}", "train.frames=120", f"run_dir={run}"])
    last = _latest(run)
    log = (run / "run.log").read_text()
    ok = "asynchronous collection" in log and last["counters"]["frames"] >= 120 and last["counters"]["updates"] > 0
    return dict(status="ok" if ok else "FAILED: the asynchronous run did not complete", frames=last["counters"]["frames"],
                updates=last["counters"]["updates"])


CHILD_FUNCS = {"update": update_speed, "collect": collect_fps, "slice": pretrain_slice,
               "paths_fp16_resume": path_fp16_resume, "paths_finetune": path_finetune, "paths_async": path_async}


# ----------------------------------------------------------------------------------------------
def print_table(rows: List[Row], header: str) -> None:
    """One markdown table: section | case | status | the row's measurements as key=value."""
    print(header)
    print("| section | case | status | result |")
    print("|---|---|---|---|")
    for r in rows:
        rest = ", ".join(f"{k}={v}" for k, v in r.items() if k not in ("section", "case", "status"))
        print(f"| {r['section']} | {r['case']} | {r.get('status', '')} | {rest} |")


class Budget:
    """Row limits cut to what is left of the whole check's budget (None: no budget, as in --smoke)."""

    def __init__(self, total_s: Optional[float]):
        self.total_s, self.t0 = total_s, time.time()

    def limit(self, want_s: float) -> float:
        if self.total_s is None:
            return want_s
        return min(want_s, self.total_s - (time.time() - self.t0))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--smoke", action="store_true", help="CPU, tiny sizes: checks the script works")
    p.add_argument("--out", type=Path, help="also write the rows as JSON here")
    p.add_argument("--sections", default="tests,update,collect,slice,paths",
                   help="comma-separated subset of tests,update,collect,slice,paths")
    p.add_argument("--budget-s", type=float, default=DEFAULT_BUDGET_S,
                   help=f"the whole check's time limit on a GPU (default {DEFAULT_BUDGET_S}); rows past it are skipped")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        return child_main(args.child)
    import torch

    cuda = torch.cuda.is_available()
    if not cuda and not args.smoke:
        print("no CUDA device: run with --smoke on a CPU (tiny sizes) or on a CUDA machine", file=sys.stderr)
        return 2
    os.environ.setdefault("MUJOCO_GL", "egl")
    sections = set(args.sections.split(","))
    unknown = sections - {"tests", "update", "collect", "slice", "paths"}
    if unknown:
        p.error(f"unknown sections {sorted(unknown)}; choose from tests,update,collect,slice,paths")
    device = "cuda" if cuda and not args.smoke else "cpu"
    budget = Budget(None if args.smoke else args.budget_s)
    t_start = time.time()
    rows: List[Row] = []

    def add(section: str, case: str, limit_key: str, fn: Callable[[float], Dict[str, object]]) -> None:
        limit = SMOKE_ROW_LIMIT_S if args.smoke else budget.limit(ROW_LIMIT_S[limit_key])
        if limit < 5:
            rows.append(row(section, case, status=f"skipped: the {args.budget_s:.0f} s budget is spent"))
        else:
            rows.append(guarded(section, case, lambda: fn(limit)))
            rows[-1]["limit_s"] = round(limit)
        print(f"[gpu_check] {rows[-1]}", flush=True)

    if "tests" in sections:
        paths = ["tests/test_replay.py"] if args.smoke else ["tests"]
        add("tests", "CUDA-only tests" + (" (smoke: test_replay.py)" if args.smoke else ""), "tests",
            lambda limit: cuda_tests(paths, timeout=limit))

    if "update" in sections:
        if args.smoke:
            preset, B, T, reps, warm = "small", 4, 8, 2, 1
        else:
            preset, B, T, reps, warm = "paper", 50, 50, 10, 3
        cases = [("fp32", False, None), ("fp32+TF32", False, True), ("bf16", False, None), ("fp16", False, None),
                 ("bf16", True, None)]
        for prec, compile_, tf32 in cases:
            name = f"{preset} {B}x{T} {prec}{' +GradScaler' if prec == 'fp16' else ''} compile={compile_}"
            if device == "cpu" and (prec == "fp16" or tf32):
                rows.append(row("update", name, status=f"skipped: {'fp16' if prec == 'fp16' else 'TF32'} needs CUDA"))
                continue
            if compile_ and args.smoke:
                rows.append(row("update", name, status="skipped: smoke runs no compile"))
                continue
            precision = prec.split("+")[0]
            kwargs = dict(preset=preset, batch=B, length=T, precision=precision, compile_=compile_,
                          reps=5 if compile_ else reps, warmup=2 if compile_ else warm, device_name=device,
                          tf32=(bool(tf32) if precision == "fp32" and device == "cuda" else None),
                          acting=[1, 5] if compile_ else [])
            add("update", name, "update_compile" if compile_ else "update",
                lambda limit, kw=kwargs: in_child("update", limit, **kw))

    if "collect" in sections:
        for w in ([1, 2] if args.smoke else [1, 4, 8]):
            add("collect", f"VectorEnv {w} worker{'s' if w > 1 else ''}", "collect",
                lambda limit, w=w: in_child("collect", limit, workers=w, steps=5 if args.smoke else 100,
                                            episode_frames=40 if args.smoke else 1000))

    if "slice" in sections:
        if args.smoke:
            words = ["preset=small", "train.batch_size=4", "train.batch_length=8", "train.train_every=40",
                     "env.episode_frames=40", "model.horizon=3", "train.device=cpu"]
            frames, seed_frames, log_every = 160, 80, 40
        else:
            words = ["preset=paper", "env.parallel=true", "train.device=cuda"]
            frames, seed_frames, log_every = 6_000, 1_000, 1_000
        add("slice", f"pretrain peac_lbs {'small (smoke)' if args.smoke else 'paper'} {frames} frames", "slice",
            lambda limit: in_child("slice", limit, words=words, frames=frames, seed_frames=seed_frames,
                                   log_every=log_every))

    if "paths" in sections:
        precision = "fp32" if device == "cpu" else "fp16"
        with tempfile.TemporaryDirectory() as tmp:
            fp16_run = str(Path(tmp) / "fp16")
            add("paths", f"{precision} training loop: GradScaler checkpoint + resume, restore_rng", "paths_fp16_resume",
                lambda limit: in_child("paths_fp16_resume", limit, run_dir=fp16_run, device=device, precision=precision))
            add("paths", f"fine-tuning step + evaluate() on {device}", "paths_finetune",
                lambda limit: in_child("paths_finetune", limit, run_dir=str(Path(tmp) / "ft"), snapshot_run=fp16_run,
                                       device=device, precision=precision))
            add("paths", f"asynchronous collector beside a {device} learner", "paths_async",
                lambda limit: in_child("paths_async", limit, run_dir=str(Path(tmp) / "async"), device=device,
                                       precision="bf16" if device == "cuda" else "fp32"))

    name = torch.cuda.get_device_name(0) if device == "cuda" else "CPU (smoke: not a speed measurement)"
    header = (f"gpu_check on {name}; torch {torch.__version__}; MUJOCO_GL={os.environ.get('MUJOCO_GL')}; "
              f"total {time.time() - t_start:.0f} s" + ("" if args.smoke else f" (budget {args.budget_s:.0f} s)"))
    print_table(rows, header)
    if args.out:
        args.out.write_text(json.dumps(dict(device=name, torch=torch.__version__, rows=rows), indent=1))
    bad = [r for r in rows if str(r.get("status", "")).startswith(("error", "FAILED"))]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
