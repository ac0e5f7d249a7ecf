"""Posture of a walker policy: torso height and uprightness over eval episodes of a snapshot or checkpoint.

    python benchmarks/walker_posture.py runs/learning/dreamer_walker_stand/checkpoints/ckpt_000000100000.pt

dm_control's walker stand reward per control step is (3 * standing + upright) / 4 with
standing = tolerance(torso height, bounds [1.2, inf), margin 0.6, gaussian, 0.1 at the margin) and
upright = (1 + torso_upright) / 2, torso_upright being the cosine of the torso's tilt from vertical. A return
plateau (e.g. ~250 per 1000 frames) therefore says which of the two terms the policy has and has not found;
this script measures them directly on the policy's own episodes (eval mode, env seeds 4242+, torch seed
--seed: the world model samples its latents while acting, so unseeded runs differ).
"""
from __future__ import annotations

import argparse

import numpy as np

import harness  # noqa: F401  (the repository on sys.path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("path", help="a snapshot or checkpoint of a walker-suite run")
    p.add_argument("--embodiment", type=int, default=None, help="embodiment id (default: the run's first eval one)")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--seed", type=int, default=0, help="torch seed of the policy's latent samples")
    args = p.parse_args(argv)

    import torch

    from dreamer_peac.analysis.snapshot_eval import load_agent
    from dreamer_peac.driver import acting_threads
    from dreamer_peac.evaluate import run_episode

    agent, cfg, suite, make_env, device, state = load_agent(args.path)
    if not cfg.env.suite.startswith("walker"):
        raise SystemExit(f"{args.path} is a {cfg.env.suite} run; this script reads a walker's torso")
    eid = args.embodiment if args.embodiment is not None else suite.resolve_ids(cfg.env.eval_embodiments)[0]
    torch.manual_seed(args.seed)
    rows = []
    with acting_threads(device):
        for ep in range(args.episodes):
            env = make_env(eid)
            h, u = [], []

            def record(e):
                h.append(float(e.physics.torso_height()))
                u.append(float(e.physics.torso_upright()))
            ret = run_episode(agent, env, 4242 + ep, device, "eval", on_step=record)
            env.close()
            h, u = np.array(h), np.array(u)
            half = len(h) // 2
            rows.append((ret, h.mean(), h[half:].mean(), h.max(), u.mean(), u[half:].mean()))
    print(f"{args.path} (embodiment {eid}, task {cfg.env.task}; stand needs torso height >= 1.2, upright 1 = vertical)")
    print("| episode | return | height mean | height 2nd half | height max | upright mean | upright 2nd half |")
    print("|---|---|---|---|---|---|---|")
    for i, r in enumerate(rows):
        print(f"| {i} | {r[0]:.1f} | {r[1]:.3f} | {r[2]:.3f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
