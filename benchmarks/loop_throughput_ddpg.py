"""Loop throughput of a state-based PEAC pre-training: ours against the official `pretrain.py` loop.

    python benchmarks/loop_throughput_ddpg.py --official /path/to/CEURL/DMC_state --width 1024 --batch 1024 \
        --frames 200 --rounds 2                                   # the paper size
    python benchmarks/loop_throughput_ddpg.py --official /path/to/CEURL/DMC_state --width 256 --batch 256 \
        --frames 2000 --rounds 2                                  # the cpu preset
    python benchmarks/loop_throughput_ddpg.py --official /path/to/CEURL/DMC_state --smoke   # tiny, a few s

Both sides run a whole reward-free PEAC pre-training on walker_mass (5 masses, one episode each in turn),
fp32 on CPU, one torch thread, each in its own fresh process:

- official: the `Workspace` of their pretrain.py (its env from their dmc.py with their custom_dmc_tasks,
  their ReplayBufferStorage writing .npz episodes and make_replay_loader's DataLoader with its 4 worker
  processes, their PEACAgent) driven by its own `train()`. The config is theirs: pretrain.yaml with
  configs/agent/peac.yaml under `agent` (the `# @package agent` header), loaded with OmegaConf in place of
  hydra's decorator (pretrain.py:250-259), then domain=walker_mass, device=cpu, use_tb/use_wandb off,
  videos off, snapshots off, num_train_frames = seed + warm-up + measured frames, and the agent's
  hidden_dim / batch_size set to --width / --batch. None of their files is edited; what does not import
  here is stubbed (`_official_modules`):
    * `hydra`: pretrain.py:12 imports it, :250 decorates main() with `hydra.main` (never called here) and
      :34 builds the agent with `hydra.utils.instantiate(cfg)`; the stub's instantiate imports the
      `_target_` class and calls it with the other keys, as hydra does for this flat config;
    * `gym` (not installed; dmc.py:11): DreamerObsWrapper only builds `gym.spaces.Box` and takes
      `np.zeros_like(box.sample())` for the reset action (dmc.py:270-321); the stub's Box keeps shape and
      dtype and samples zeros of them;
    * `torchvision` (not installed; logger.py:7 imports it and never uses it): an empty module;
    * Python 3.11 (theirs: 3.8): their DataLoader worker init seeds `random` with a numpy integer
      (replay_buffer.py:189-191), which Python >= 3.11 refuses (TypeError: The only supported seed types
      are: None, int, float, str, bytes, and bytearray); the `random` their replay_buffer.py module sees
      is the real one with a seed() that takes the same value as a Python int (3.8 hashed it, and the
      hash of a numpy integer is its value, so the seeds are the same).
  Nothing was changed for dm_control 1.0.41 / mujoco 3.8.1: their walker env (suite walker stand with the
  mass scaled in place, dmc.py:366-414) builds and steps unchanged. `wandb`, `cv2`, `imageio`,
  `termcolor` and tensorboard import as installed. Their DataLoader asks for pin_memory (replay_buffer.py:
  210), which torch turns off without an accelerator.
- ours: `dreamer_peac.cli.main(["pretrain", "backbone=ddpg", "method=peac", "suite=walker_mass", ...])`
  with ddpg.hidden / train.batch_size = --width / --batch, train.threads=1, device cpu, fp32, no periodic
  evaluation, no snapshots before the end, tensorboard off, a temporary run folder.

What is timed: frames from `seed + warm` to `seed + warm + frames` (seed 4000, the official
num_seed_frames; `--warm` frames after it let the replay loader start its workers, or our sampler its
thread, and the optimisers allocate their state): the wall clock and the CPU time of the process tree
(the learner and, for the official side, its 4 DataLoader worker processes; all threads included), read
when the loop reaches frame seed+warm and when it ends (before either side's end-of-run saving). Both
sides update once every 2 frames from frame 4000, so `frames` measured frames hold frames/2 updates.
Where each loop's measured time goes (env step, act, replay batch, update, the rest) is read by wrapping
the loop's own calls from outside.

Runs are INTERLEAVED: each round runs both sides once, the order rotated from round to round, so a
drifting machine (other jobs on shared cores) slows both alike. A side's figure is its best round. The
ratio is ours / official in frames/s (> 1: ours is faster). Last lines, machine-readable:
`fps[<side>]=<best frames/s>` and `speedup=<ratio>`.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path
from typing import Dict, List, Optional

import harness  # noqa: F401  (the repository on sys.path)
from harness.machine import cpu_name, load_average
from harness.timing import rounds

REPO = harness.REPO
SEED_FRAMES = 4000
SMOKE = dict(width=32, batch=32, frames=20, warm=4, seed_frames=4000)
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


# ---------------------------------------------------------------------------------------------------
# Process-tree CPU time
# ---------------------------------------------------------------------------------------------------
def _children(pid: int) -> List[int]:
    out: List[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def tree_cpu_seconds(pid: Optional[int] = None) -> float:
    """utime + stime of `pid` (default: this process) and of every live descendant, in seconds."""
    tick = os.sysconf("SC_CLK_TCK")
    total, todo, seen = 0.0, [pid or os.getpid()], set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick   # fields 14, 15 of stat(5)
        except (OSError, IndexError, ValueError):
            continue
        todo += _children(p)
    return total


class Clock:
    """Wall and process-tree CPU marks, plus named time accumulators for the profile."""

    def __init__(self, start_frame: int):
        self.start_frame = start_frame
        self.t0 = self.c0 = self.t1 = self.c1 = None
        self.parts: Dict[str, float] = {}
        self.counts: Dict[str, int] = {}

    @property
    def on(self) -> bool:
        return self.t0 is not None and self.t1 is None

    def start(self) -> None:
        self.t0, self.c0 = time.perf_counter(), tree_cpu_seconds()

    def stop(self) -> None:
        if self.t1 is None:
            self.t1, self.c1 = time.perf_counter(), tree_cpu_seconds()

    def add(self, name: str, seconds: float) -> None:
        if self.on:
            self.parts[name] = self.parts.get(name, 0.0) + seconds
            self.counts[name] = self.counts.get(name, 0) + 1

    def timed(self, name: str, fn):
        def wrapper(*a, **k):
            tic = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.add(name, time.perf_counter() - tic)
        return wrapper

    def result(self, frames: int) -> Dict:
        if self.t0 is None or self.t1 is None:
            raise RuntimeError("the loop never reached the measured frames")
        wall, cpu = self.t1 - self.t0, self.c1 - self.c0
        return dict(frames=frames, wall_s=wall, cpu_s=cpu, fps=frames / wall, cpu_fps=frames / max(cpu, 1e-9),
                    parts=self.parts, counts=self.counts)


# ---------------------------------------------------------------------------------------------------
# The official side (run in a child process)
# ---------------------------------------------------------------------------------------------------
def _official_modules() -> None:
    """Stand-ins for the three modules their pretrain.py needs that do not import here (module doc)."""
    import importlib
    import numpy as np

    try:
        importlib.import_module("hydra")
    except ImportError:
        hydra = types.ModuleType("hydra")
        hutils = types.ModuleType("hydra.utils")

        def instantiate(cfg):
            from omegaconf import OmegaConf
            kw = OmegaConf.to_container(cfg, resolve=True)
            target = kw.pop("_target_")
            module, _, name = target.rpartition(".")
            return getattr(importlib.import_module(module), name)(**kw)

        hutils.instantiate = instantiate
        hydra.utils = hutils
        hydra.main = lambda *a, **k: (lambda fn: fn)
        sys.modules["hydra"], sys.modules["hydra.utils"] = hydra, hutils
    try:
        importlib.import_module("gym")
    except ImportError:
        gym = types.ModuleType("gym")
        spaces = types.ModuleType("gym.spaces")

        class Box:
            def __init__(self, low, high, shape=None, dtype=np.float32):
                self.low, self.high = low, high
                self.shape = tuple(shape) if shape is not None else np.shape(low)
                self.dtype = np.dtype(dtype)

            def sample(self):
                return np.zeros(self.shape, self.dtype)

        spaces.Box = Box
        gym.spaces = spaces
        sys.modules["gym"], sys.modules["gym.spaces"] = gym, spaces
    try:
        importlib.import_module("torchvision")
    except ImportError:
        sys.modules["torchvision"] = types.ModuleType("torchvision")


class _IntSeedRandom(types.ModuleType):
    """`random` as their replay_buffer.py sees it, except that seed() takes the numpy integer their worker
    init passes (replay_buffer.py:188-191) as a Python int; everything else is the real module."""

    def __init__(self):
        super().__init__("random")
        import random
        self._random = random

    def seed(self, a=None, *args, **kwargs):
        import numbers
        if isinstance(a, numbers.Integral):
            a = int(a)
        return self._random.seed(a, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._random, name)


def official_config(root: Path, width: int, batch: int, total_frames: int, seed_frames: int):
    """Their pretrain.yaml + configs/agent/peac.yaml as hydra would compose them, with this run's fields."""
    from omegaconf import OmegaConf
    top = OmegaConf.load(root / "pretrain.yaml")
    for key in ("defaults", "hydra"):
        top.pop(key, None)
    top.agent = OmegaConf.load(root / "configs" / "agent" / "peac.yaml")   # `# @package agent`
    top.domain = "walker_mass"
    top.device = "cpu"
    top.use_tb = top.use_wandb = False
    top.save_video = top.save_train_video = False
    top.snapshots = []
    top.num_train_frames = total_frames
    top.num_seed_frames = seed_frames
    top.agent.hidden_dim = width
    top.agent.batch_size = batch
    return top


def run_official(root: Path, width: int, batch: int, frames: int, warm: int, seed_frames: int) -> Dict:
    import contextlib
    import io

    import torch

    torch.set_num_threads(1)
    root = Path(root).resolve()
    _official_modules()
    sys.path.insert(0, str(root))
    work = Path(tempfile.mkdtemp(prefix="ceurl_loop_"))
    os.chdir(work)                                   # Workspace writes buffer/ and the csv logs in cwd
    import pretrain                                  # noqa: E402  (their module, from `root`)
    import replay_buffer                             # noqa: E402
    for mod in (pretrain, replay_buffer):
        if not str(mod.__file__).startswith(str(root)):
            raise RuntimeError(f"{mod.__name__} came from {mod.__file__}, not from {root}")
    replay_buffer.random = _IntSeedRandom()          # Python >= 3.11 (module doc)
    total = seed_frames + warm + frames
    cfg = official_config(root, width, batch, total, seed_frames)
    clock = Clock(seed_frames + warm)

    class TimedIter:
        def __init__(self, it):
            self.it = it

        def __next__(self):
            tic = time.perf_counter()
            out = next(self.it)
            clock.add("replay batch", time.perf_counter() - tic)
            return out

    class Workspace(pretrain.Workspace):
        @property
        def replay_iter(self):                       # the loader starts at the first update, as theirs
            if self._replay_iter is None:
                self._replay_iter = TimedIter(iter(self.replay_loader))
            return self._replay_iter

    with contextlib.redirect_stdout(io.StringIO()):
        ws = Workspace(cfg)
    agent = ws.agent
    act, update = agent.act, agent.update

    def timed_act(obs, meta, step, eval_mode):
        if step == clock.start_frame and clock.t0 is None:
            clock.start()
        tic = time.perf_counter()
        out = act(obs, meta, step, eval_mode)
        clock.add("act", time.perf_counter() - tic)
        return out

    def timed_update(replay_iter, step):
        tic = time.perf_counter()
        before = clock.parts.get("replay batch", 0.0)
        out = update(replay_iter, step)
        # the update's own time, without the wait for the loader's batch inside it
        clock.add("update", time.perf_counter() - tic - (clock.parts.get("replay batch", 0.0) - before))
        return out

    agent.act, agent.update = timed_act, timed_update
    for env in ws.train_envs:
        env.step = clock.timed("env step", env.step)
    ws.replay_storage.add = clock.timed("replay add", ws.replay_storage.add)
    with contextlib.redirect_stdout(io.StringIO()):  # their loop prints a line per episode
        ws.train()
        clock.stop()
    if ws.global_step != total:
        raise RuntimeError(f"official loop stopped at step {ws.global_step}, expected {total}")
    out = clock.result(frames)
    if ws._replay_iter is not None:
        out["loader_workers"] = len(getattr(ws._replay_iter.it, "_workers", []))
        del ws._replay_iter
    return out


# ---------------------------------------------------------------------------------------------------
# Our side (run in a child process)
# ---------------------------------------------------------------------------------------------------
def run_ours(width: int, batch: int, frames: int, warm: int, seed_frames: int) -> Dict:
    import contextlib
    import io

    import torch

    torch.set_num_threads(1)
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from dreamer_peac import cli, trainer

    total = seed_frames + warm + frames
    clock = Clock(seed_frames + warm)
    Run = trainer.Run
    orig = {n: getattr(Run, n) for n in ("start", "act", "learn", "observe", "callbacks", "finish")}

    def start(self):
        orig["start"](self)
        agent = self.agent
        upd, batches = agent.update, agent.batches

        def update(batch, *a, **k):
            tic = time.perf_counter()
            try:
                return upd(batch, *a, **k)
            finally:
                clock.add("update", time.perf_counter() - tic)

        def timed_batches(*a, **k):
            it = batches(*a, **k)

            class TimedIter:
                def __iter__(self):
                    return self

                def __next__(self):
                    tic = time.perf_counter()
                    out = next(it)
                    clock.add("replay batch", time.perf_counter() - tic)
                    return out

                def __getattr__(self, name):
                    return getattr(it, name)
            return TimedIter()

        agent.update, agent.batches = update, timed_batches
        pol = agent.policy
        agent.policy = clock.timed("policy forward", pol)

    def act(self):
        if self.counters.frames == clock.start_frame and clock.t0 is None:
            clock.start()
        tic = time.perf_counter()
        orig["act"](self)
        clock.add("act", time.perf_counter() - tic)

    def learn(self):
        tic = time.perf_counter()
        orig["learn"](self)
        clock.add("learn", time.perf_counter() - tic)

    def observe(self):
        tic = time.perf_counter()
        orig["observe"](self)
        clock.add("env step", time.perf_counter() - tic)

    def callbacks(self):
        tic = time.perf_counter()
        orig["callbacks"](self)
        clock.add("callbacks", time.perf_counter() - tic)

    def finish(self):
        clock.stop()
        return orig["finish"](self)

    for n, fn in (("start", start), ("act", act), ("learn", learn), ("observe", observe),
                  ("callbacks", callbacks), ("finish", finish)):
        setattr(Run, n, fn)
    run_dir = Path(tempfile.mkdtemp(prefix="peac_loop_")) / "run"
    argv = ["pretrain", "backbone=ddpg", "method=peac", "suite=walker_mass", f"frames={total}",
            f"ddpg.hidden={width}", f"train.batch_size={batch}", f"train.seed_frames={seed_frames}",
            "train.threads=1", "train.device=cpu", "train.precision=fp32", "train.eval_every=0",
            "train.snapshot_frames=[]", "train.checkpoint_minutes=100000", f"train.log_every={10 ** 9}",
            "logger.tensorboard=false", "logger.progress=false", f"run_dir={run_dir}"]
    with contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main(argv)
    if rc:
        raise RuntimeError(f"dreamer-peac {' '.join(argv)} exited with {rc}")
    out = clock.result(frames)
    p = out["parts"]
    # act() holds the policy forward (and the replay add of obs_t); learn() holds the batch waits and updates
    p["act (rest: env send, replay add)"] = p.pop("act", 0.0) - p.get("policy forward", 0.0)
    p["learn (rest)"] = p.pop("learn", 0.0) - p.get("update", 0.0) - p.get("replay batch", 0.0)
    return out


# ---------------------------------------------------------------------------------------------------
# The harness
# ---------------------------------------------------------------------------------------------------
def run_child(side: str, args) -> Dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", side, "--width", str(args.width),
           "--batch", str(args.batch), "--frames", str(args.frames), "--warm", str(args.warm),
           "--seed-frames", str(args.seed_frames)]
    if side == "official":
        cmd += ["--official", args.official]
    env = dict(os.environ, **ONE_THREAD)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    tic = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(REPO))
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode or not lines:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-30:])
        raise RuntimeError(f"{side} loop failed (exit {proc.returncode}):\n{tail}")
    out = json.loads(lines[-1][len("RESULT "):])
    out["process_s"] = time.perf_counter() - tic
    return out


def profile_lines(name: str, r: Dict) -> List[str]:
    parts = dict(r["parts"])
    known = sum(parts.values())
    parts["other (loop, logging, unmeasured)"] = r["wall_s"] - known
    rows = [f"  {name}: {r['wall_s']:.1f} s wall over {r['frames']} frames"]
    for k, v in sorted(parts.items(), key=lambda kv: -kv[1]):
        per = 1000 * v / r["frames"]
        rows.append(f"    {k:<36} {v:8.2f} s  {100 * v / r['wall_s']:5.1f}%  {per:8.2f} ms/frame")
    return rows


def main(argv=None) -> Dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--official", default="", help="the DMC_state/ folder of a thu-ml/CEURL checkout")
    p.add_argument("--frames", type=int, default=200, help="measured frames after the seed and warm-up frames")
    p.add_argument("--warm", type=int, default=20, help="untimed frames after the seed frames (loader start)")
    p.add_argument("--seed-frames", type=int, default=SEED_FRAMES, help=argparse.SUPPRESS)
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds (each side once per round)")
    p.add_argument("--width", type=int, default=1024)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--smoke", action="store_true",
                   help=f"tiny sizes (width {SMOKE['width']}, batch {SMOKE['batch']}, {SMOKE['frames']} frames)")
    p.add_argument("--no-official", action="store_true", help="time our loop alone")
    p.add_argument("--child", choices=("ours", "official"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.smoke:
        for k, v in SMOKE.items():
            setattr(args, k, v)
        args.rounds = min(args.rounds, 1)
    if args.child:
        if args.child == "official":
            r = run_official(Path(args.official), args.width, args.batch, args.frames, args.warm, args.seed_frames)
        else:
            r = run_ours(args.width, args.batch, args.frames, args.warm, args.seed_frames)
        print("RESULT " + json.dumps(r), flush=True)
        return r
    if args.frames % 2 or args.warm % 2:
        raise SystemExit("--frames and --warm must be even (one update every 2 frames)")
    sides = ["ours"]
    if args.official and not args.no_official:
        root = Path(args.official)
        if not ((root / "pretrain.py").exists() and (root / "replay_buffer.py").exists()):
            raise SystemExit(f"--official {args.official}: no pretrain.py / replay_buffer.py there; point it at "
                             "the DMC_state/ folder of a CEURL checkout (git clone https://github.com/thu-ml/CEURL)")
        sides.append("official")
    import torch
    print(f"cpu: {cpu_name()} ({os.cpu_count()} logical CPUs)  torch {torch.__version__}  fp32  one torch thread "
          f"per side  walker_mass PEAC pre-training  width={args.width} batch={args.batch}  measured frames "
          f"{args.seed_frames + args.warm}..{args.seed_frames + args.warm + args.frames} "
          f"({args.frames // 2} updates)", flush=True)
    results: Dict[str, List[Dict]] = {s: [] for s in sides}
    loads = [load_average()]
    for r, order in rounds(sides, args.rounds):
        for s in order:
            out = run_child(s, args)
            out["load"] = load_average()
            results[s].append(out)
            print(f"round {r + 1}/{args.rounds} {s:<8}: {out['fps']:7.2f} frames/s wall, {out['cpu_fps']:7.2f} "
                  f"frames per CPU-s (measured {out['wall_s']:.1f} s, process {out['process_s']:.0f} s, "
                  f"load {out['load']})", flush=True)
        loads.append(load_average())
    print(f"\n{'side':<10} {'frames/s (best)':>16} {'frames/s (median)':>18} {'frames/CPU-s (best)':>20} "
          f"{'ms/frame (best)':>16}")
    best = {}
    for s in sides:
        fps = sorted(o["fps"] for o in results[s])
        cfps = max(o["cpu_fps"] for o in results[s])
        best[s] = max(results[s], key=lambda o: o["fps"])
        print(f"{s:<10} {fps[-1]:16.2f} {fps[len(fps) // 2]:18.2f} {cfps:20.2f} {1000 / fps[-1]:16.1f}")
    print(f"load average (1/5/15 min) at each round's end: {' | '.join(loads)} "
          f"(the cores are shared with other jobs)")
    print("\nwhere the measured time goes (best round of each side):")
    for s in sides:
        print("\n".join(profile_lines(s, best[s])))
    out: Dict[str, float] = {}
    for s in sides:
        out[f"fps[{s}]"] = best[s]["fps"]
        print(f"fps[{s}]={best[s]['fps']:.3f}")
    if "official" in sides:
        out["speedup"] = best["ours"]["fps"] / best["official"]["fps"]
        out["cpu_speedup"] = (max(o["cpu_fps"] for o in results["ours"])
                              / max(o["cpu_fps"] for o in results["official"]))
        print(f"speedup={out['speedup']:.2f}  (process-tree CPU time: {out['cpu_speedup']:.2f})")
    return out


if __name__ == "__main__":
    main()
