"""A look at every embodiment: one PNG strip per DMC suite (rows: embodiments, train then unseen).

    python -m envs.demo [out_dir] [steps]

Prints the rendering backend chosen. Each embodiment's env is built through ``make_env`` (reward-free,
the suite's pre-training task), reset with seed 0 and stepped with the same random actions, so the rows
differ only by the embodiment. Building an env's GL context dominates the time (~0.5 s each on a CPU),
so embodiments are spread over up to two worker processes.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from typing import List, Optional, Sequence

import numpy as np

from envs.registry import get_suite, list_suites
from envs.rendering import ensure_backend


def _frames(suite: str, eid: int, steps: int, image_size: int) -> np.ndarray:
    from envs import make_env
    spec = get_suite(suite)
    # action_repeat 10: one frame (the only costly part) every 10 control steps, so motion shows
    env = make_env(suite, spec.pretrain_task, eid, seed=0, image_size=image_size, reward_free=True,
                   action_repeat=10)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    frames = [obs["image"]]
    for _ in range(max(steps, 1) - 1):
        obs, _, terminated, truncated, _ = env.step(
            rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        frames.append(obs["image"])
        if terminated or truncated:            # e.g. the A1 fell: the next frame starts anew
            obs, _ = env.reset()
    env.close()
    return np.stack(frames)                   # (steps, 3, H, W)


def _job(args):
    return _frames(*args)


def _label(height: int, width: int, text: str, unseen: bool) -> np.ndarray:
    import cv2
    img = np.full((height, width, 3), 235 if not unseen else 255, np.uint8)
    if unseen:
        img[:, :, 2] = 200                     # a yellow background marks unseen embodiments
    for k, line in enumerate(text.split("\n")):
        cv2.putText(img, line, (3, 16 + 16 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return img


def main(out_dir: str = "runs/env_demo", steps: int = 4, suites: Optional[Sequence[str]] = None,
         image_size: int = 64, workers: int = 2) -> List[str]:
    """Writes ``<out_dir>/<suite>.png`` for each DMC suite and returns the paths."""
    import imageio.v2 as imageio
    t0 = time.perf_counter()
    backend = ensure_backend(log=print)
    suites = list(suites) if suites else list_suites("dmc")
    jobs = [(s, e.id, steps, image_size) for s in suites for e in get_suite(s).embodiments]
    for s in suites:
        if get_suite(s).kind not in ("dmc", "a1"):
            raise ValueError(f"the demo covers DMC and A1 suites only; {s!r} is {get_suite(s).kind}")
    workers = max(1, min(int(workers), os.cpu_count() or 1, len(jobs)))
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            results = pool.map(_job, jobs, chunksize=1)
    else:
        results = [_job(j) for j in jobs]
    os.makedirs(out_dir, exist_ok=True)
    paths, k = [], 0
    for s in suites:
        spec = get_suite(s)
        rows = []
        for e in spec.embodiments:
            frames = results[k]
            k += 1
            hwc = [f.transpose(1, 2, 0) for f in frames]
            width = max(110, 8 + 7 * max(len(x.name) for x in spec.embodiments))   # whole names
            label = _label(image_size, width, f"id {e.id} {e.split}\n{e.name}", not e.train)
            sep = np.full((image_size, 2, 3), 255, np.uint8)
            rows.append(np.concatenate([label] + [x for f in hwc for x in (sep, f)], axis=1))
        grid = np.concatenate([np.concatenate([r, np.full((2, r.shape[1], 3), 255, np.uint8)])
                               for r in rows])
        path = os.path.join(out_dir, f"{s}.png")
        imageio.imwrite(path, grid)
        paths.append(path)
        print(f"{s}: {len(spec.embodiments)} embodiments ({spec.num_train} train, "
              f"{len(spec.unseen_ids)} unseen) -> {path}")
    print(f"backend={backend}; {len(jobs)} embodiments in {time.perf_counter() - t0:.1f} s")
    return paths


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0] if a else "runs/env_demo", int(a[1]) if len(a) > 1 else 4)
