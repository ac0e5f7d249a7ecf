"""One go on a CUDA GPU: the CUDA-only tests, update speed per precision, EGL collection, a pre-training
slice, and the CUDA code paths that nothing else runs; one command of at most 10 minutes.

    python benchmarks/gpu_check.py                 # on a CUDA machine: at most --budget-s (560 s), one table
    python benchmarks/gpu_check.py --cache-dir ~/.cache/peac-compile   # keep the compile caches for next time
    python benchmarks/gpu_check.py --limit update_compile=400 --budget-s 900   # more time for a cold compile
    python benchmarks/gpu_check.py --smoke         # CPU, tiny sizes: the same code paths (a minute or two)
    python benchmarks/gpu_check.py --out gpu.json  # also write the rows as JSON

Each row is measured, or says why not ("skipped: ..." / "error: ..."); one failing row never stops the
others. Every row but the first runs in a child process of its own with a time limit (ROW_LIMIT_S, each
settable with --limit NAME=S, cut to what is left of --budget-s): a CUDA error that sticks to a context
(a device-side assert, an illegal address) or a hang ends that row only ("error: timed out after N s"),
and the next row starts on a fresh context. The default limits add up to the default budget, so the
check ends within it whatever happens; a row with under MIN_ROW_S left is skipped and says so.

The compile row's limit (240 s) is sized for a cold compile: inductor + Triton compile the 50-step
observe loop, the imagination rollout and their backward graphs (thousands of FX nodes at the paper
preset), then CUDA graphs are captured. `--cache-dir DIR` points TORCHINDUCTOR_CACHE_DIR (DIR/inductor:
FX-graph and autograd caches) and TRITON_CACHE_DIR (DIR/triton: the compiled kernels) there for every
child, so a second run on a machine that keeps DIR (a home or project folder on a cluster) skips the
kernel compiles; the compile row reports whether the cache held anything before it ran.

Rendering: MUJOCO_GL through the project's own choice (envs/rendering.py ensure_backend: a MUJOCO_GL
the user set, else EGL, then OSMesa, each probed in a child process), made once here and inherited by
every row; with no working backend the rows that render (collect, slice, paths) are skipped with the
reason.

At the end: the projected wall-clock of a 2M-frame paper pre-training (PROJECT_FRAMES) for the eager
and the compiled update (section `projection`): eager = 2M / the slice's frames/s; compiled = the same
with each update's time replaced by the compile row's (per frame: 1/fps - u * t_eager + u * t_compiled,
u = updates per frame, t = full_update_ms of the bf16 eager and compiled rows).

Sections:
1. tests    pytest on the tests that need CUDA: those marked `cuda`, and those with a skipif whose
            reason names CUDA (selected by a small collection plugin, so no list to keep in sync).
2. update   Agent.update at the paper preset, batch 50x50, method peac_lbs, phase pretrain, random
            uint8 frames: fp32 with TF32 off (IEEE fp32, what the parity harness compares), fp32 with
            TF32 on (matmuls and convolutions in TF32, what a user wants on Ampere and later), bf16,
            fp16 (+GradScaler), then bf16 with train.compile=true, which also times the policy beside
            the compiled update at the acting batch size (5 observations, walker_mass's env count;
            --acting 1,5 adds more; acting runs eager, so no size is a compile or a graph capture):
              full_update_ms = median wall ms of `agent.update` (after warm-up),
              wm_share       = wm_ms / full_update_ms, wm_ms = the median of the world-model part alone,
              peak_mem_mb    = torch.cuda.max_memory_allocated over that configuration,
              warmup_s       = the warm-up updates (with compile: the compilation),
              acting_ms_bN   = median ms of agent.policy on N observations (compile row).
3. collect  frames/s of envs.vector.VectorEnv with 1, 4, 8 workers (walker mass 1.0, 64x64, action repeat
            2, random actions); a frame = one control step. `gl_renderer` / `gl_vendor` are the GL
            strings of the context the workers render in (the backend ensure_backend chose: where a
            container lacks NVIDIA's graphics capability EGL falls back to Mesa's software renderer,
            "llvmpipe", and the row says so in its status); `egl_device` is the MUJOCO_EGL_DEVICE_ID
            the run chose (envs/rendering.py assign_egl_device).
4. slice    `dreamer-peac pretrain method=peac_lbs preset=paper` for 4k frames (1k seed frames, so 300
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

# seconds per row on a CUDA machine (--limit NAME=S); the rows they bound add up to DEFAULT_BUDGET_S:
# tests + 4 x update + update_compile + 3 x collect + slice + the three paths = 556 s, under 10 minutes
ROW_LIMIT_S = {"tests": 50, "update": 18, "update_compile": 240, "collect": 12, "slice": 72,
               "paths_fp16_resume": 32, "paths_finetune": 24, "paths_async": 30}
ROW_COUNTS = {"tests": 1, "update": 4, "update_compile": 1, "collect": 3, "slice": 1, "paths_fp16_resume": 1,
              "paths_finetune": 1, "paths_async": 1}
DEFAULT_BUDGET_S = 560
MIN_ROW_S = 5             # a row with less than this left of the budget is skipped
SMOKE_ROW_LIMIT_S = 300   # a loaded CPU; the smoke run has no budget
SOFTWARE_GL = ("llvmpipe", "softpipe", "swrast", "software")
PROJECT_FRAMES = 2_000_000  # the paper's pre-training length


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
        from dreamer_peac.precision import set_tf32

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
        out[f"acting_first_s_b{n}"] = round(time.perf_counter() - t0, 1)   # the first call (eager: no compile)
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


def parse_limits(items: List[str]) -> Dict[str, float]:
    """--limit NAME=S (repeatable, or comma-separated) -> ROW_LIMIT_S with those replaced."""
    limits = dict(ROW_LIMIT_S)
    for item in ",".join(items).split(","):
        if not item.strip():
            continue
        name, _, value = item.partition("=")
        name = name.strip()
        if name not in ROW_LIMIT_S:
            raise ValueError(f"--limit {item}: unknown row {name!r}; rows: {', '.join(ROW_LIMIT_S)}")
        try:
            limits[name] = float(value)
        except ValueError:
            raise ValueError(f"--limit {item}: give NAME=SECONDS, e.g. update_compile=400") from None
        if limits[name] <= 0:
            raise ValueError(f"--limit {item}: the limit must be positive")
    return limits


def planned_s(limits: Dict[str, float]) -> float:
    """The sum of the row limits over the rows a full check runs (ROW_COUNTS)."""
    return sum(limits[k] * n for k, n in ROW_COUNTS.items())


def use_cache_dir(cache_dir: Path) -> Dict[str, object]:
    """Point the inductor and Triton caches of this process and its children into `cache_dir`.
    -> {"cache_dir", "cache_files_before"} (0: a cold compile)."""
    cache_dir = cache_dir.expanduser().resolve()
    inductor, triton = cache_dir / "inductor", cache_dir / "triton"
    for d in (inductor, triton):
        d.mkdir(parents=True, exist_ok=True)
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(inductor)
    os.environ["TRITON_CACHE_DIR"] = str(triton)
    files = sum(1 for d in (inductor, triton) for f in d.rglob("*") if f.is_file())
    return {"cache_dir": str(cache_dir), "cache_files_before": files}


def choose_backend() -> Dict[str, object]:
    """MUJOCO_GL through envs/rendering.py (a user's MUJOCO_GL, else EGL then OSMesa, probed), set here so
    that every row's child inherits it. -> {"backend", "line"} or {"backend": None, "problem"}."""
    from envs.rendering import RenderBackendError, ensure_backend

    lines: List[str] = []
    try:
        backend = ensure_backend(log=lines.append)
    except RenderBackendError as exc:
        return {"backend": None, "problem": str(exc).replace("\n", " ")[:300]}
    return {"backend": backend, "line": "; ".join(lines)}


def projection(rows: List[Row], slice_precision: str, frames: int = PROJECT_FRAMES) -> Row:
    """The projected wall-clock of a `frames`-frame pre-training, eager and compiled (module docstring)."""
    out = row("projection", f"{frames / 1e6:g}M-frame pre-training, paper preset (from the slice and update rows)")
    sl = next((r for r in rows if r["section"] == "slice" and "frames_per_s" in r), None)
    if sl is None:
        out["status"] = "skipped: no slice measurement (its row did not run or failed)"
        return out
    fps, ups = float(sl["frames_per_s"]), float(sl["updates_per_s"])
    u = ups / fps                                         # updates per frame
    out.update(status="ok", eager_h=round(frames / fps / 3600, 2), updates_per_frame=round(u, 4))

    def update_ms(compiled: bool) -> Optional[float]:
        for r in rows:
            if (r["section"] == "update" and "full_update_ms" in r and r["case"].startswith("paper ")
                    and f" {slice_precision}" in r["case"] and r["case"].endswith(f"compile={compiled}")
                    and "TF32" not in r["case"]):
                return float(r["full_update_ms"])
        return None

    eager, compiled = update_ms(False), update_ms(True)
    if eager is None or compiled is None:
        which = "eager" if eager is None else "compiled"
        out["compiled_h"] = f"skipped: no paper-preset {slice_precision} {which} update row measured"
        return out
    per_frame_s = 1.0 / fps - u * eager / 1000 + u * compiled / 1000
    if per_frame_s <= 0:
        out["compiled_h"] = "skipped: the slice's frame time is below its update time (inconsistent rows)"
        return out
    out.update(compiled_h=round(frames * per_frame_s / 3600, 2), eager_update_ms=eager, compiled_update_ms=compiled)
    return out


def main(argv=None) -> int:
    limits_help = ", ".join(f"{k}={v:g}" + (f" (x{ROW_COUNTS[k]})" if ROW_COUNTS[k] > 1 else "")
                            for k, v in ROW_LIMIT_S.items())
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                epilog=f"Row limits (s): {limits_help}; they add up to {planned_s(ROW_LIMIT_S):g} s.")
    p.add_argument("--smoke", action="store_true", help="CPU, tiny sizes: checks the script works")
    p.add_argument("--out", type=Path, help="also write the rows as JSON here")
    p.add_argument("--sections", default="tests,update,collect,slice,paths",
                   help="comma-separated subset of tests,update,collect,slice,paths")
    p.add_argument("--budget-s", type=float, default=DEFAULT_BUDGET_S,
                   help=f"the whole check's time limit on a GPU (default {DEFAULT_BUDGET_S}); each row's limit is "
                        f"cut to what is left, and a row with under {MIN_ROW_S} s left is skipped")
    p.add_argument("--limit", action="append", default=[], metavar="ROW=S",
                   help=f"a row's time limit in seconds (repeatable or comma-separated; rows and defaults: "
                        f"{limits_help}); e.g. --limit update_compile=400 for a slow cold compile")
    p.add_argument("--cache-dir", type=Path,
                   help="keep the inductor and Triton compile caches here (TORCHINDUCTOR_CACHE_DIR=DIR/inductor, "
                        "TRITON_CACHE_DIR=DIR/triton), so that a later run skips the kernel compiles")
    p.add_argument("--acting", default="5",
                   help="the acting batch sizes the compile row times the policy at (default 5, the env count "
                        "of walker_mass; the policy runs eager beside a compiled update: no compile per size)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        return child_main(args.child)
    try:
        limits = parse_limits(args.limit)
        acting = [int(x) for x in args.acting.split(",") if x.strip()]
    except ValueError as exc:
        p.error(str(exc))
    if args.budget_s <= 0:
        p.error("--budget-s must be positive")
    sections = set(args.sections.split(","))
    unknown = sections - {"tests", "update", "collect", "slice", "paths"}
    if unknown:
        p.error(f"unknown sections {sorted(unknown)}; choose from tests,update,collect,slice,paths")
    import torch

    cuda = torch.cuda.is_available()
    if not cuda and not args.smoke:
        print("no CUDA device: run with --smoke on a CPU (tiny sizes) or on a CUDA machine", file=sys.stderr)
        return 2
    device = "cuda" if cuda and not args.smoke else "cpu"
    budget = Budget(None if args.smoke else args.budget_s)
    t_start = time.time()
    cache = use_cache_dir(args.cache_dir) if args.cache_dir else {}
    render = choose_backend() if sections & {"collect", "slice", "paths"} else {"backend": None, "problem": "-"}
    print(f"[gpu_check] rendering: {render.get('line') or 'no backend: ' + render['problem']}"
          + (f"; compile caches in {cache['cache_dir']} ({cache['cache_files_before']} files)" if cache else ""),
          flush=True)
    rows: List[Row] = []

    def add(section: str, case: str, limit_key: str, fn: Callable[[float], Dict[str, object]],
            renders: bool = False) -> None:
        limit = SMOKE_ROW_LIMIT_S if args.smoke else budget.limit(limits[limit_key])
        if renders and render["backend"] is None:
            rows.append(row(section, case, status=f"skipped: no rendering backend works here ({render['problem']})"))
        elif limit < MIN_ROW_S:
            left = max(0.0, budget.limit(float("inf")))
            rows.append(row(section, case, status=f"skipped: {left:.0f} s left of the --budget-s {args.budget_s:.0f} "
                                                  f"budget (a row needs {MIN_ROW_S} s)"))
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
                          acting=acting if compile_ else [])

            def run_update(limit, kw=kwargs, compile_=compile_):
                out = in_child("update", limit, **kw)
                if compile_ and cache:
                    out["cache"] = (f"warm ({cache['cache_files_before']} files)" if cache["cache_files_before"]
                                    else "cold (empty cache dir)")
                return out
            add("update", name, "update_compile" if compile_ else "update", run_update)

    if "collect" in sections:
        for w in ([1, 2] if args.smoke else [1, 4, 8]):
            add("collect", f"VectorEnv {w} worker{'s' if w > 1 else ''}", "collect",
                lambda limit, w=w: in_child("collect", limit, workers=w, steps=5 if args.smoke else 100,
                                            episode_frames=40 if args.smoke else 1000), renders=True)

    from dreamer_peac.precision import resolve_precision

    slice_precision = resolve_precision("auto", torch.device(device))
    if "slice" in sections:
        if args.smoke:
            words = ["preset=small", "train.batch_size=4", "train.batch_length=8", "train.train_every=40",
                     "env.episode_frames=40", "model.horizon=3", "train.device=cpu"]
            frames, seed_frames, log_every = 160, 80, 40
        else:
            words = ["preset=paper", "env.parallel=true", "train.device=cuda"]
            frames, seed_frames, log_every = 4_000, 1_000, 1_000
        add("slice", f"pretrain peac_lbs {'small (smoke)' if args.smoke else 'paper'} {frames} frames "
                     f"({slice_precision})", "slice",
            lambda limit: in_child("slice", limit, words=words + [f"train.precision={slice_precision}"],
                                   frames=frames, seed_frames=seed_frames, log_every=log_every), renders=True)

    if "paths" in sections:
        precision = "fp32" if device == "cpu" else "fp16"
        with tempfile.TemporaryDirectory() as tmp:
            fp16_run = str(Path(tmp) / "fp16")
            add("paths", f"{precision} training loop: GradScaler checkpoint + resume, restore_rng", "paths_fp16_resume",
                lambda limit: in_child("paths_fp16_resume", limit, run_dir=fp16_run, device=device, precision=precision),
                renders=True)
            add("paths", f"fine-tuning step + evaluate() on {device}", "paths_finetune",
                lambda limit: in_child("paths_finetune", limit, run_dir=str(Path(tmp) / "ft"), snapshot_run=fp16_run,
                                       device=device, precision=precision), renders=True)
            add("paths", f"asynchronous collector beside a {device} learner", "paths_async",
                lambda limit: in_child("paths_async", limit, run_dir=str(Path(tmp) / "async"), device=device,
                                       precision="bf16" if device == "cuda" else "fp32"), renders=True)

    if not args.smoke or "slice" in sections:
        proj = projection(rows, slice_precision)
        if args.smoke and proj.get("status") == "ok":
            proj["status"] = "ok (smoke: small preset, not a projection of the paper run)"
        rows.append(proj)
        print(f"[gpu_check] {proj}", flush=True)

    name = torch.cuda.get_device_name(0) if device == "cuda" else "CPU (smoke: not a speed measurement)"
    header = (f"gpu_check on {name}; torch {torch.__version__}; MUJOCO_GL={os.environ.get('MUJOCO_GL')}"
              + (f"; compile caches {cache['cache_dir']} ({cache['cache_files_before']} files before)" if cache else "")
              + f"; total {time.time() - t_start:.0f} s" + ("" if args.smoke else f" (budget {args.budget_s:.0f} s)"))
    print_table(rows, header)
    proj = next((r for r in rows if r["section"] == "projection"), None)
    if proj is not None and proj.get("status", "").startswith("ok"):
        print(f"projected {PROJECT_FRAMES / 1e6:g}M-frame pre-training: eager {proj['eager_h']} h, "
              f"compiled {proj.get('compiled_h')}{' h' if isinstance(proj.get('compiled_h'), float) else ''}")
    if args.out:
        args.out.write_text(json.dumps(dict(device=name, torch=torch.__version__, mujoco_gl=os.environ.get("MUJOCO_GL"),
                                            rendering=render, caches=cache, rows=rows), indent=1))
    bad = [r for r in rows if str(r.get("status", "")).startswith(("error", "FAILED"))]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
