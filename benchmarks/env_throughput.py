"""Environment throughput: frames/s of a raw dm_control loop, our env, and the vector env.

    python benchmarks/env_throughput.py [--domain walker|quadruped] [--steps 150] [--rounds 3]

A "frame" is one control step of the simulator (the paper counts frames: 1000 per episode). Every
variant does the same work per agent step: ``action_repeat`` control steps and one 64x64 render of the
suite's camera. The raw loop is dm_control's own ``suite.load`` environment stepped ``action_repeat``
times, then ``physics.render``. Each variant runs ``rounds`` times, interleaved, and the best round is
reported (the machine may be shared). The last line is ``env_vs_raw=<our single env / raw loop>``.

One function per section (``bench_raw_dmc``, ``bench_env``, ``bench_vector``), each returning
frames/s, so that more sections (e.g. robosuite) can be added to ``main`` later. ``raw_camera`` is the
raw loop with one reused dm_control Camera (the stricter baseline, since our env reuses its camera).
"""
from __future__ import annotations

import argparse
import functools
import os
import time

import numpy as np

import harness  # noqa: F401  (the repository on sys.path)
from harness.scripts import run_script
from harness.timing import env_steps_per_s
from envs import get_suite, make_env  # noqa: E402
from envs.rendering import ensure_backend  # noqa: E402

DOMAINS = {  # domain -> (suite, task, camera, dm_control task name)
    "walker": ("walker_mass", "walk", 0, "walk"),
    "quadruped": ("quadruped_mass", "walk", 2, "walk"),
}


def base_embodiment(suite_name: str) -> int:
    """The id of the unscaled robot (scale 1.0): the raw loop simulates exactly that one, and a frame's
    cost depends on the scene (a light walker tumbles differently), so every variant uses it."""
    return get_suite(suite_name).embodiment_by_scale(1.0).id


def bench_raw_dmc(domain: str, steps: int, action_repeat: int = 2, size: int = 64,
                  reuse_camera: bool = False) -> float:
    """frames/s of dm_control's environment: repeat x env.step, then one render: ``physics.render``
    (a new Camera per frame, as dm_control users call it) or, with ``reuse_camera``, one Camera kept
    for the whole loop (the stricter baseline: our env does that too)."""
    from dm_control import suite as dm_suite
    from dm_control.mujoco.engine import Camera
    suite_name, _, camera, dm_task = DOMAINS[domain]
    env = dm_suite.load(domain, dm_task, task_kwargs={"random": 0})
    spec = env.action_spec()
    acts = np.random.default_rng(0).uniform(spec.minimum, spec.maximum, (steps,) + spec.shape)
    env.reset()
    if reuse_camera:
        cam = Camera(env.physics, size, size, camera)
        render = cam.render
    else:
        def render():
            return env.physics.render(size, size, camera_id=camera)
    render()                                                 # warm-up (GL context)
    t0 = time.perf_counter()
    for a in acts:
        for _ in range(action_repeat):
            ts = env.step(a)
            if ts.last():
                env.reset()
        render()
    dt = time.perf_counter() - t0
    env.physics.free()
    return steps * action_repeat / dt


def bench_env(domain: str, steps: int, action_repeat: int = 2, size: int = 64,
              shadowsize: int = 0) -> float:
    """frames/s of our single env (with the task reward, as the raw loop computes one too)."""
    suite_name, task, _, _ = DOMAINS[domain]
    env = make_env(suite_name, task, base_embodiment(suite_name), image_size=size,
                   action_repeat=action_repeat, shadowsize=shadowsize)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps,) + env.action_space.shape)
    acts = acts.astype(np.float32)
    env.reset(seed=0)
    rate = env_steps_per_s(env, acts)
    env.close()
    return rate * action_repeat


def bench_vector(domain: str, steps: int, workers: int, action_repeat: int = 2,
                 size: int = 64) -> float:
    """frames/s (all workers together) of the vector env; every worker runs the base embodiment
    (with its own seed), so that the per-frame work matches the other variants."""
    from envs.vector import VectorEnv
    suite_name, task, _, _ = DOMAINS[domain]
    eid = base_embodiment(suite_name)
    fns = [functools.partial(make_env, suite_name, task, eid, image_size=size,
                             action_repeat=action_repeat) for _ in range(workers)]
    vec = VectorEnv(fns)
    try:
        acts = np.random.default_rng(0).uniform(-1, 1, (steps, workers) + vec.action_space.shape)
        vec.reset(seeds=list(range(workers)))
        vec.step(acts[0])                                    # warm-up
        t0 = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = vec.step(a)
            done = term | trunc
            if done.any():
                vec.reset(seeds=[None] * workers, mask=done)
        dt = time.perf_counter() - t0
    finally:
        vec.close()
    return steps * action_repeat * workers / dt


def _best(fn, rounds):
    return max(fn() for _ in range(rounds))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="walker", choices=sorted(DOMAINS))
    ap.add_argument("--steps", type=int, default=150, help="agent steps per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--shadowsize", type=int, default=0,
                    help="also time our env with this shadow map size (0: skip)")
    ap.add_argument("--robosuite", default="", metavar="TASKS",
                    help="also time the robosuite arms on these tasks (comma-separated: door,lift,"
                         "peg_in_hole, or all), raw robosuite against our wrapper")
    ap.add_argument("--robosuite-steps", type=int, default=30)
    args = ap.parse_args(argv)
    backend = ensure_backend(log=print)
    print(f"domain={args.domain} steps/round={args.steps} rounds={args.rounds} backend={backend} "
          f"cpus={os.cpu_count()}")
    raw, raw_cam, ours = [], [], []
    for _ in range(args.rounds):            # interleaved, so that load changes hit all alike
        raw.append(bench_raw_dmc(args.domain, args.steps))
        raw_cam.append(bench_raw_dmc(args.domain, args.steps, reuse_camera=True))
        ours.append(bench_env(args.domain, args.steps))
    res = {"raw": max(raw), "raw_camera": max(raw_cam), "env": max(ours)}
    if args.shadowsize:
        res[f"env_shadow{args.shadowsize}"] = _best(
            lambda: bench_env(args.domain, args.steps, shadowsize=args.shadowsize), args.rounds)
    for w in (1, 2):
        res[f"vector{w}"] = _best(lambda: bench_vector(args.domain, args.steps, w), args.rounds)
    print(f"{'variant':<16}{'frames/s':>10}{'agent steps/s':>15}{'vs raw':>8}")
    for k, v in res.items():
        print(f"{k:<16}{v:>10.1f}{v / 2:>15.1f}{v / res['raw']:>8.3f}")
    if args.robosuite:           # benchmarks/robosuite_throughput.py, in a child interpreter
        rc, _ = run_script("robosuite_throughput.py", ["--task", args.robosuite, "--steps", str(args.robosuite_steps)])
        if rc:
            raise SystemExit(f"benchmarks/robosuite_throughput.py exited with status {rc}")
    print(f"env_vs_raw_camera={res['env'] / res['raw_camera']:.3f}")
    print(f"env_vs_raw={res['env'] / res['raw']:.3f}")
    return res


if __name__ == "__main__":
    main()
