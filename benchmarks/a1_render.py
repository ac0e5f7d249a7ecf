"""A1-disabled cost on this machine: ms per 64x64 frame for each look, ms per control step, env steps/s.

    python benchmarks/a1_render.py [--frames 200] [--size 64] [--rounds 3] [--task climb]

Looks (the same scene, obstacles of the task drawn at seed 0, the robot moved by random actions):

* ``fast``      the env's default: collision primitives only, no shadows, no reflections, no MSAA;
* ``meshes``    the URDF's visual meshes (``make_env(..., meshes=True)``), otherwise the fast look;
* ``rich``      meshes + a shadow-casting light (shadowsize 4096), 4x MSAA and a reflective floor
                (reflectance 0.2): the look of a default MuJoCo scene, for pictures only.

A frame's cost is one ``Renderer.update_scene`` + ``render`` of the ``track`` camera (the env does
exactly this once per agent step): the median over the frames (and the 10th percentile, near the cost
on an idle machine), best round. Physics: ms per 50 Hz control step (4 x 5 ms ``mj_step``), with
the renderer idle. Env: agent steps/s of ``make_env("a1_disabled", ...)`` with pixels (random actions,
action_repeat 1, resets on falls). Each variant runs ``rounds`` times, interleaved; the best round is
reported (the machine may be shared). Prints one table; the MUJOCO_GL backend is on its first line.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

import harness  # noqa: F401  (the repository on sys.path)
from harness.timing import env_steps_per_s
from envs import make_env  # noqa: E402
from envs.rendering import ensure_backend  # noqa: E402

LOOKS = ("fast", "meshes", "rich")


def _env(task: str, look: str, size: int):
    env = make_env("a1_disabled", task, 0, seed=0, image_size=size, meshes=look != "fast")
    if look == "rich":
        import mujoco
        spec = env.spec_
        spec.visual.quality.shadowsize = 4096
        spec.visual.quality.offsamples = 4
        spec.light("sun").castshadow = True
        spec.material("grid").reflectance = 0.2
        env.close()
        env.model = spec.compile()
        env.data = mujoco.MjData(env.model)
    env.reset(seed=0)
    return env


def bench_render(task: str, look: str, frames: int, size: int) -> dict:
    import mujoco
    env = _env(task, look, size)
    rng = np.random.default_rng(0)
    env.render_frame()                                   # warm-up: GL context, uploads
    times = []
    for _ in range(frames):
        env.data.ctrl[:] = env.targets(rng.uniform(-1, 1, 12))
        mujoco.mj_step(env.model, env.data, nstep=4)
        t0 = time.perf_counter()
        env.render_frame()
        times.append(time.perf_counter() - t0)
    tris = int(env.model.mesh_facenum.sum()) if env.model.nmesh else 0
    env.close()
    return {"ms": 1e3 * float(np.median(times)), "p10": 1e3 * float(np.percentile(times, 10)),
            "triangles": tris}


def bench_physics(task: str, steps: int) -> float:
    import mujoco
    env = make_env("a1_disabled", task, 0, seed=0, pixels=False, obs_state=True)
    env.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, 12))
    t0 = time.perf_counter()
    for a in acts:
        env.data.ctrl[:] = env.targets(a)
        mujoco.mj_step(env.model, env.data, nstep=4)
    dt = time.perf_counter() - t0
    env.close()
    return 1e3 * dt / steps


def bench_env(task: str, steps: int, size: int) -> float:
    env = make_env("a1_disabled", task, 0, seed=0, image_size=size)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, 12)).astype(np.float32)
    env.reset(seed=0)
    rate = env_steps_per_s(env, acts)
    env.close()
    return rate


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--task", default="climb")
    p.add_argument("--looks", default=",".join(LOOKS))
    a = p.parse_args(argv)
    backend = ensure_backend()
    looks = [x for x in a.looks.split(",") if x]
    for x in looks:
        if x not in LOOKS:
            raise SystemExit(f"unknown look {x!r}; valid looks: {list(LOOKS)}")
    best = {x: None for x in looks}
    p10 = {x: None for x in looks}
    tris = {}
    phys, envsps = [], []
    for _ in range(a.rounds):
        for x in looks:
            # the rich look is slow on a CPU: fewer frames (its per-frame figure is what counts)
            r = bench_render(a.task, x, a.frames if x != "rich" else max(5, a.frames // 10), a.size)
            tris[x] = r["triangles"]
            best[x] = r["ms"] if best[x] is None else min(best[x], r["ms"])
            p10[x] = r["p10"] if p10[x] is None else min(p10[x], r["p10"])
        phys.append(bench_physics(a.task, a.frames))
        envsps.append(bench_env(a.task, a.frames, a.size))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"MUJOCO_GL={backend}  task={a.task}  size={a.size}  frames={a.frames}  rounds={a.rounds} "
          f"(best round)  cpus={os.cpu_count()}  load(1 min)={load:.1f}")
    print(f"{'what':<34}{'ms':>10}{'per s':>10}{'p10 ms':>10}{'mesh triangles':>16}")
    for x in looks:
        print(f"{'render, ' + x + ' look (median)':<34}{best[x]:>10.2f}{1e3 / best[x]:>10.1f}"
              f"{p10[x]:>10.2f}{tris[x]:>16d}")
    print(f"{'physics, one 50 Hz control step':<34}{min(phys):>10.2f}{1e3 / min(phys):>10.1f}")
    print(f"{'env step (fast look, pixels)':<34}{1e3 / max(envsps):>10.2f}{max(envsps):>10.1f}")


if __name__ == "__main__":
    main()
