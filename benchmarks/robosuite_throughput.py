"""Pixel steps/s of the robosuite suites, per arm: raw robosuite against our wrapper.

    python benchmarks/robosuite_throughput.py --task lift --steps 30
    python benchmarks/robosuite_throughput.py --task all --arms Panda,Jaco --size 64

* ``raw``: ``robosuite.make`` with robosuite's own ``agentview`` camera observable at the same size, the
  same controller, ``hard_reset=False`` and every default observable on (how robosuite is usually
  driven); one ``env.step`` per step.
* ``wrap``: ``envs.make_env(<suite>, <task>, id, action_repeat=1)``: one control step and one rendered,
  flipped, channels-first frame per step.
* ``fast``: the wrapper with ``fast_render=True`` (no reflections, no MSAA; a different look).
* ``physics``: raw robosuite with no camera at all (the ceiling set by physics + controller).

Uniform random actions; an untimed reset and warm-up step first; ``--rounds N`` keeps the best of N
interleaved rounds. Timings are single process, single
thread (llvmpipe may use more cores for rasterisation), and noisy on a shared machine.
``benchmarks/env_throughput.py --robosuite TASKS`` runs this script's command line.
"""
from __future__ import annotations

import argparse
import time
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

import harness  # noqa: F401  (the repository on sys.path)

SUITE_OF_TASK = {"door": "robosuite_door", "lift": "robosuite_lift", "peg_in_hole": "robosuite_peg_in_hole"}


def _time_steps(step: Callable[[np.ndarray], object], dim: int, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps, dim))
    t = time.perf_counter()
    for a in actions:
        step(a)
    return steps / (time.perf_counter() - t)


def _raw_rate(task: str, robot: str, steps: int, image_size: int, camera: bool) -> float:
    from envs import robosuite_env as rse
    rs = rse._robosuite()   # noqa: SLF001 (the backend choice + quiet import)
    env_name = rse.TASKS[task]
    kw = rse.robosuite_kwargs(env_name, robot, seed=0, image_size=image_size, episode_frames=10_000)
    if camera:
        kw.update(use_camera_obs=True, camera_names=rse.CAMERA)
    env = rs.make(env_name, **kw)
    try:
        env.reset()
        low, high = env.action_spec
        env.step(np.zeros(env.action_dim))
        rng = np.random.default_rng(0)
        acts = rng.uniform(low, high, (steps, env.action_dim))
        t = time.perf_counter()
        for a in acts:
            obs, *_ = env.step(a)
        rate = steps / (time.perf_counter() - t)
        if camera:
            assert obs[rse.CAMERA + "_image"].shape == (image_size, image_size, 3)
        return rate
    finally:
        env.close()


def _wrap_rate(task: str, eid: int, steps: int, image_size: int, fast: bool = False) -> float:
    from envs import make_env
    env = make_env(SUITE_OF_TASK[task], task, eid, seed=0, image_size=image_size, action_repeat=1,
                   episode_frames=10_000, fast_render=fast)
    try:
        env.reset(seed=0)
        dim = env.action_space.shape[0]
        env.step(np.zeros(dim, np.float32))
        return _time_steps(lambda a: env.step(a.astype(np.float32)), dim, steps)
    finally:
        env.close()


def robosuite_section(tasks: Sequence[str] = ("lift",), arms: Optional[Sequence[str]] = None,
                      steps: int = 30, image_size: int = 64, physics: bool = True,
                      fast: bool = True, rounds: int = 1,
                      log: Optional[Callable[[str], None]] = print) -> List[Dict]:
    """Prints (through ``log``) and returns one row per (task, arm): pixel steps/s raw vs wrapper.

    ``arms``: robot names of the suite (default all four: Panda, IIWA, Kinova3, Jaco).
    Each row: task, arm, embodiment_id, raw, wrap, ratio (wrap / raw) and, with ``fast`` /
    ``physics``, the ``fast_render=True`` wrapper rate / the no-render rate. With ``rounds`` > 1 the
    variants run that many times, interleaved, and the best round is kept (the machine may be shared).
    """
    from envs import get_suite
    log = log or (lambda _m: None)
    if isinstance(tasks, str):
        tasks = list(SUITE_OF_TASK) if tasks == "all" else [t.strip() for t in tasks.split(",")]
    rows: List[Dict] = []
    log(f"robosuite pixel steps/s ({image_size}x{image_size} agentview, {steps} steps, "
        f"1 control step = 1 env step at 20 Hz)")
    log(f"  {'task':<12} {'arm':<8} {'raw':>7} {'wrap':>7} {'wrap/raw':>8}"
        + (f" {'fast':>7}" if fast else "") + (f" {'physics':>8}" if physics else ""))
    for task in tasks:
        if task not in SUITE_OF_TASK:
            raise ValueError(f"unknown robosuite task {task!r}; valid tasks: {list(SUITE_OF_TASK)}")
        spec = get_suite(SUITE_OF_TASK[task])
        names = [e.name for e in spec.embodiments]
        for arm in (arms or names):
            if arm not in names:
                raise ValueError(f"unknown arm {arm!r} for {spec.name}; valid arms: {names}")
            eid = names.index(arm)
            robot = spec.embodiment(eid).robot or arm
            variants = {"raw": lambda: _raw_rate(task, robot, steps, image_size, camera=True),
                        "wrap": lambda: _wrap_rate(task, eid, steps, image_size)}
            if fast:
                variants["fast"] = lambda: _wrap_rate(task, eid, steps, image_size, fast=True)
            if physics:
                variants["physics"] = lambda: _raw_rate(task, robot, steps, image_size,
                                                        camera=False)
            best = {k: 0.0 for k in variants}
            for _ in range(max(1, int(rounds))):
                for k, fn in variants.items():
                    best[k] = max(best[k], fn())
            raw, wrap = best["raw"], best["wrap"]
            row = dict(task=task, arm=arm, embodiment_id=eid, ratio=wrap / raw, **best)
            line = f"  {task:<12} {arm:<8} {raw:7.1f} {wrap:7.1f} {wrap / raw:8.2f}"
            if fast:
                line += f" {row['fast']:7.1f}"
            if physics:
                line += f" {row['physics']:8.1f}"
            log(line)
            rows.append(row)
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="lift", help="door | lift | peg_in_hole | all | comma list")
    p.add_argument("--arms", default=None, help="comma-separated arm names (default: all four)")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--no-physics", action="store_true", help="skip the no-render column")
    p.add_argument("--no-fast", action="store_true", help="skip the fast_render column")
    p.add_argument("--rounds", type=int, default=1, help="interleaved rounds, best kept")
    a = p.parse_args(argv)
    arms = [s.strip() for s in a.arms.split(",")] if a.arms else None
    robosuite_section(a.task, arms, steps=a.steps, image_size=a.size, physics=not a.no_physics,
                      fast=not a.no_fast, rounds=a.rounds)


if __name__ == "__main__":
    main()
