"""A/B learning check of the CPU precisions: the same updates on the same data in fp32 and in
train.precision=auto (bf16 autocast on a CPU with native bf16), one process, a few minutes.

    python benchmarks/precision_ab.py                       # 4 episodes, 200 updates per arm
    python benchmarks/precision_ab.py --updates 300 --arms fp32,auto,auto-bf16-heads

Data: `--episodes` episodes of uniform random actions on walker_mass (mass 1.0), task stand, 64x64 pixels,
collected once and kept in memory. Each arm builds plain DreamerV2 (phase=train, `--preset`) from the same
seed and runs `--updates` updates on the same sequence of windows (`--batch` x `--length`, drawn by a
seeded generator). Arms:
    fp32              train.precision=fp32
    auto              train.precision=auto (bf16 autocast where the CPU has native bf16; the value and reward
                      heads' output layers and the lambda-returns in fp32)
    auto-bf16-heads   auto with the head output layers left to autocast (the form before they were kept in
                      fp32): the critic / reward outputs come out of a bf16 Linear
Printed per arm: the mean over the last `--tail` updates of the world-model image NLL, reward NLL and KL, the
critic loss, the imagined return and value, the largest gap |V - bf16(V)| of the critic's output to its own
bf16 rounding (0 for a bf16 output), and ms per update. The last line of each arm is machine-readable.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

import harness  # noqa: F401  (the repository on sys.path)
from dreamer_peac.backbones.dreamer.agent import Agent  # noqa: E402
from dreamer_peac.config import load_config  # noqa: E402
from dreamer_peac.backbones.dreamer.nets import heads  # noqa: E402
from dreamer_peac.precision import cpu_has_native_bf16, resolve_precision  # noqa: E402

STAND_ID = 2          # walker_mass "mass_1.0"


def collect(episodes: int, seed: int):
    import envs
    env = envs.make_env("walker_mass", "stand", STAND_ID, seed=seed, shadowsize=512)
    rng = np.random.default_rng(seed)
    eps = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        steps = dict(image=[obs["image"]], action=[np.zeros(env.action_space.shape, np.float32)], reward=[0.0])
        done = False
        while not done:
            a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            obs, r, term, trunc, _ = env.step(a)
            steps["image"].append(obs["image"]), steps["action"].append(a), steps["reward"].append(float(r))
            done = term or trunc
        eps.append({k: np.asarray(v) for k, v in steps.items()})
    env.close()
    return eps, env.action_space.shape[0]


def windows(eps, n: int, batch: int, length: int, seed: int):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        picks = []
        for _ in range(batch):
            ep = eps[rng.integers(len(eps))]
            s = rng.integers(0, len(ep["reward"]) - length + 1)
            picks.append({k: v[s:s + length] for k, v in ep.items()})
        b = {k: torch.as_tensor(np.stack([p[k] for p in picks])) for k in picks[0]}
        b["reward"] = b["reward"].float()
        b["is_first"] = torch.zeros(batch, length, dtype=torch.bool)
        b["is_first"][:, 0] = True
        b["embodiment_id"] = torch.zeros(batch, length, dtype=torch.long)
        out.append(b)
    return out


def bf16_heads_forward(self, x):          # the head's last Linear under autocast (the earlier form)
    return self.net(x).float().squeeze(-1)


def run_arm(arm: str, batches, act_dim: int, args):
    precision = "fp32" if arm == "fp32" else "auto"
    cfg = load_config([f"preset={args.preset}", "phase=train", "method=dreamer", f"train.precision={precision}",
                       "train.device=cpu", f"train.batch_size={args.batch}", f"train.batch_length={args.length}"])
    torch.manual_seed(args.seed)
    agent = Agent(cfg, {"image": ((3, 64, 64), np.uint8)}, act_dim, 1, torch.device("cpu"))
    saved = heads.ScalarHead.forward
    if arm == "auto-bf16-heads":
        heads.ScalarHead.forward = bf16_heads_forward
    keys = ("image_nll", "reward_nll", "kl", "critic_loss", "imag_return", "imag_value")
    hist = {k: [] for k in keys}
    gap = 0.0
    t0 = time.perf_counter()
    try:
        for i, b in enumerate(batches):
            torch.manual_seed(args.seed + 1000 + i)
            m = agent.update(b)
            for k in keys:
                hist[k].append(float(m[k]))
        elapsed = time.perf_counter() - t0
        feat = agent.observe(batches[-1])["feat"].flatten(0, 1)     # posterior features of the last batch
        with torch.no_grad(), agent._autocast():                    # the critic's output, as in an update
            v = agent.behavior.critic(feat).float()
            gap = float((v - v.bfloat16().float()).abs().max())
    finally:
        heads.ScalarHead.forward = saved
    tail = {k: float(np.mean(v[-args.tail:])) for k, v in hist.items()}
    return tail, gap, 1000 * elapsed / len(batches), agent.precision


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--tail", type=int, default=50)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--length", type=int, default=50)
    p.add_argument("--preset", default="small")
    p.add_argument("--arms", default="fp32,auto,auto-bf16-heads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    native = cpu_has_native_bf16()
    print(f"cpu_has_native_bf16={native} auto->{resolve_precision('auto', torch.device('cpu'))} "
          f"torch={torch.__version__} threads={args.threads}")
    t = time.perf_counter()
    eps, act_dim = collect(args.episodes, args.seed)
    steps = sum(len(e["reward"]) for e in eps)
    print(f"collected {args.episodes} episodes ({steps} steps, mean reward {np.mean([e['reward'][1:].mean() for e in eps]):.3f}) "
          f"in {time.perf_counter() - t:.0f} s")
    batches = windows(eps, args.updates, args.batch, args.length, args.seed)
    for arm in args.arms.split(","):
        tail, gap, ms, prec = run_arm(arm, batches, act_dim, args)
        print(f"[{arm}] precision={prec} " + " ".join(f"{k}={v:.4f}" for k, v in tail.items())
              + f" critic_bf16_gap={gap:.2e} update_ms={ms:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
