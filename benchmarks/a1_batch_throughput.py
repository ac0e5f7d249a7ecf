"""Control steps per second of the batched A1 env against bare mujoco.rollout and the gymnasium A1 env.

    python benchmarks/a1_batch_throughput.py [--envs 256,4096] [--task run] [--steps 5] [--rounds 3]

A "control step" is one 50 Hz step of one robot: 4 physics steps of 5 ms. Sides, timed in interleaved
rounds (the order rotated each round, harness.timing), ``--steps`` control steps per call:

* ``batched``: ``A1BatchEnv.step`` for N envs: targets, ``mujoco.rollout`` over the env's models, then
  observations, rewards, terminations, resets, curriculum and the moving terrain windows, all included;
* ``rollout``: bare ``mujoco.rollout`` on the same N models, the same MjData pool and thread count,
  from the batched env's current state, one call of 4 physics steps per control step with the same
  targets (the physics the batched env does, nothing else);
* ``gym``: today's gymnasium A1 env (``make_env("a1_disabled", ...)``, no pixels, state observation),
  one env stepped by Python, 20 x ``--steps`` control steps per call (its steps/s do not grow with N).

Actions are Gaussian (std 0.3) and the same on both batched sides. Reported per N: control steps/s
(N x steps / wall time, median over the rounds), CPU ms per 1000 control steps (process CPU time, all
threads: less sensitive than the wall clock to other jobs on shared cores), batched / rollout, and the
share of the batched env's own wall time spent inside its mujoco.rollout call (the same states).
The machine's CPU, the load average before and after, and the process CPU time are printed.
The last line is ``batched_vs_rollout=<ratio at the largest N>``.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import harness  # noqa: F401  (the repository on sys.path)
from harness.machine import cpu_model, load_average
from harness.timing import interleaved

GYM_REPEAT = 20          # the gym side steps 20x as many control steps per call (one env)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="256,4096", help="comma-separated env counts")
    ap.add_argument("--task", default="run")
    ap.add_argument("--steps", type=int, default=5, help="control steps per timed call")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--nthread", type=int, default=None, help="physics threads (default: CPU count)")
    ap.add_argument("--tracks", type=int, default=None, help="tracks per level (default 50, the reference's)")
    args = ap.parse_args(argv)

    from envs import make_env
    from envs import a1 as A
    from envs.a1_batch import A1BatchEnv
    from envs.a1_tasks import NUM_TRACKS

    print(f"cpu: {cpu_model()}")
    print(f"load average before: {load_average()}")
    cpu0, wall0 = time.process_time(), time.perf_counter()
    results = {}
    for n in [int(x) for x in args.envs.split(",")]:
        t = time.perf_counter()
        env = A1BatchEnv("a1_disabled", args.task, num_envs=n, seed=0, nthread=args.nthread,
                         tracks=args.tracks or NUM_TRACKS)
        env.reset()
        print(f"N={n}: built in {time.perf_counter() - t:.1f} s ({env.nthread} threads, task {args.task})")
        rng = np.random.default_rng(0)
        acts = [rng.normal(size=(n, 12)) * 0.3 for _ in range(args.steps)]
        out_state = np.empty((n, A.SUBSTEPS, env._nstate))
        out_sens = np.empty((n, A.SUBSTEPS, env._nsens))
        control = np.empty((n, A.SUBSTEPS, 12))

        def batched():
            for a in acts:
                env.step(a)

        def rollout():
            state = env.state.copy()
            for a in acts:
                q, qd = state[:, env._qp][:, 7:], state[:, env._qv][:, 6:]
                control[:] = (A.HOME + A.torque_clipped_targets(0.5 * a, q - A.HOME, qd,
                                                                env.motor_strength))[:, None]
                env._pool.rollout(env.models, env._datas, state, control, nstep=A.SUBSTEPS,
                                  state=out_state, sensordata=out_sens, skip_checks=True)
                state = out_state[:, -1].copy()

        gym = make_env("a1_disabled", args.task, 0, seed=0, pixels=False, obs_state=True)
        gym.reset(seed=0)
        g_acts = [np.clip(a[0], -1, 1).astype(np.float32) for a in acts]

        def gym_side():
            for a in g_acts * GYM_REPEAT:
                _, _, term, trunc, _ = gym.step(a)
                if term or trunc:
                    gym.reset()

        sides = {"batched": batched, "rollout": rollout, "gym": gym_side}
        batched()
        rollout()                               # warm-up
        phys0, steps0 = env.physics_seconds, env.total_steps
        tm = interleaved(sides, args.rounds)
        inside = (env.physics_seconds - phys0) / (sum(tm.wall["batched"]) / 1000)
        row = {}
        for name in sides:
            k = GYM_REPEAT if name == "gym" else n
            wall = statistics.median(tm.wall[name]) / 1000
            cpu = statistics.median(tm.cpu[name]) / 1000
            row[name] = (k * args.steps / wall, cpu / (k * args.steps) * 1e6)
        results[n] = row
        print(f"N={n}: " + "  ".join(f"{s} {v[0]:.0f} steps/s ({v[1]:.0f} CPU ms/1000 steps)"
                                     for s, v in row.items()))
        print(f"N={n}: batched / rollout = {row['batched'][0] / row['rollout'][0]:.2f} (wall), "
              f"{row['rollout'][1] / row['batched'][1]:.2f} (CPU time); batched / gym = "
              f"{row['batched'][0] / row['gym'][0]:.1f}x; the batched env spent {inside:.0%} of its wall "
              f"time inside mujoco.rollout; load average now {load_average()}")
        gym.close()
        env.close()
        del env
    print(f"load average after: {load_average()}; process CPU {time.process_time() - cpu0:.0f} s in "
          f"{time.perf_counter() - wall0:.0f} s wall")
    big = max(results)
    print(f"batched_vs_rollout={results[big]['batched'][0] / results[big]['rollout'][0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
