"""One PPO iteration on the batched A1 env, its time split into env, policy and update.

    python benchmarks/ppo_iteration.py [--envs 256,4096] [--methods ppo,peac] [--rounds 2] [--warm-up 1]

An iteration is what trainer.OnPolicyRun does between two updates: ppo.steps_per_env (24) control steps
of N envs, each

    policy: agent.policy(obs, explore) -> actions, values, log-probs (the actor and critic MLPs)
    env:    A1BatchEnv.step(actions)   (targets, mujoco.rollout, observations, rewards, resets, terrain)
    record: agent.record(...)          (the step into the rollout; counted with the policy below)

then one agent.update: the method's reward on the rollout and its own steps (PEAC: R_CE of the GRU over
24 (s, a) pairs, then its cross-entropy steps), GAE, PPO's 5 epochs x 4 mini-batches. The agent and the
env are the run's own (configs/ppo/ preset `cpu` at N = 256, `paper` at N = 4096: the same networks, so
the preset changes N alone), on the CPU, train.threads torch threads (default 1, the learning studies').

Each round runs one iteration of every (N, method) side, the order rotated each round (harness.timing);
a warm-up iteration per side comes first. Reported per side, medians over the rounds: wall seconds of the
three parts and their shares, the process CPU seconds of each (all threads; less sensitive than the wall
clock to other jobs on shared cores), and samples (N x 24) per second. The CPU, the load average before
and after and the process CPU time are printed.
"""
from __future__ import annotations

import argparse
import statistics
import time

import harness  # noqa: F401  (the repository on sys.path)
from harness.machine import cpu_model, load_average, our_commit
from harness.timing import rounds as rotation

PARTS = ("env", "policy", "update")


class Side:
    """One (N, method): its agent, env and the obs the envs go on from."""

    def __init__(self, n: int, method: str, threads: int):
        import numpy as np
        import torch

        from dreamer_peac.backbones import registry
        from dreamer_peac.config import load_config
        from dreamer_peac.phases import PHASE_DEFAULTS

        phase = "pretrain" if method != "ppo" else "train"
        preset = "paper" if n >= 4096 else "cpu"
        self.cfg = load_config(PHASE_DEFAULTS[phase] + [
            "backbone=ppo", f"method={method}", "env.suite=a1_disabled", f"preset={preset}",
            f"ppo.num_envs={n}", f"train.threads={threads}", "train.device=cpu"])
        if threads > 0:
            torch.set_num_threads(threads)
        row = registry.get("ppo")
        spec, act_dim = row.env_spec(self.cfg)
        t = time.perf_counter()
        self.env = row.vector_env(self.cfg, list(range(12)), phase == "pretrain", 0)
        self.build_s = time.perf_counter() - t
        self.agent = registry.make_agent(self.cfg, spec, act_dim, 12, torch.device("cpu"))
        self.obs = torch.from_numpy(self.env.reset())
        self.eids = torch.from_numpy(np.asarray(self.env.embodiment_ids, np.int64))
        self.n, self.method = n, method
        self.wall = {p: [] for p in PARTS}
        self.cpu = {p: [] for p in PARTS}

    def iteration(self, keep: bool = True) -> None:
        import numpy as np
        import torch

        w = dict.fromkeys(PARTS, 0.0)
        c = dict.fromkeys(PARTS, 0.0)

        def clock():
            return time.perf_counter(), time.process_time()

        while not self.agent.ready(None):
            w0, c0 = clock()
            out, _ = self.agent.policy({"state": self.obs}, None, "explore")
            w1, c1 = clock()
            obs, reward, done, info = self.env.step(out["action"].float().cpu().numpy())
            w2, c2 = clock()
            nxt = torch.from_numpy(obs)
            self.agent.record(self.obs, out, torch.from_numpy(reward), torch.from_numpy(done),
                              torch.from_numpy(np.asarray(info["time_out"])),
                              torch.from_numpy(np.asarray(info["terminal_obs"], np.float32)), nxt, self.eids)
            self.obs = nxt
            w3, c3 = clock()
            w["policy"] += (w1 - w0) + (w3 - w2)
            c["policy"] += (c1 - c0) + (c3 - c2)
            w["env"] += w2 - w1
            c["env"] += c2 - c1
        w0, c0 = clock()
        self.agent.update(next(self.agent.batches(None, 0, 0)))
        w1, c1 = clock()
        w["update"], c["update"] = w1 - w0, c1 - c0
        if keep:
            for p in PARTS:
                self.wall[p].append(w[p])
                self.cpu[p].append(c[p])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="256", help="comma-separated env counts (4096: the paper's)")
    ap.add_argument("--methods", default="ppo,peac", help="ppo (plain, extrinsic) and/or peac (pre-training)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--warm-up", type=int, default=1, help="untimed iterations per side")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the env's physics: nthread = CPUs)")
    args = ap.parse_args(argv)

    print(f"cpu: {cpu_model()}; commit {our_commit()}")
    print(f"load average before: {load_average()}", flush=True)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    sides = {}
    for n in [int(x) for x in args.envs.split(",")]:
        for m in args.methods.split(","):
            s = Side(n, m, args.threads)
            name = f"N={n} {m}"
            print(f"{name}: env built in {s.build_s:.1f} s ({s.env.nthread} physics threads, "
                  f"{n * s.cfg.ppo.steps_per_env} samples per iteration)", flush=True)
            t = time.perf_counter()
            for _ in range(args.warm_up):
                s.iteration(keep=False)
            print(f"{name}: warm-up {time.perf_counter() - t:.1f} s; load average {load_average()}", flush=True)
            sides[name] = s
    for r, order in rotation(list(sides), args.rounds):
        for name in order:
            sides[name].iteration()
        print(f"round {r + 1}/{args.rounds}: " + "  ".join(
            f"{k} {sum(sides[k].wall[p][-1] for p in PARTS):.1f} s" for k in order) +
            f"; load average {load_average()}", flush=True)
    print("\n| side | env s (CPU s) | policy s (CPU s) | update s (CPU s) | iteration s | env / policy / update "
          "share | samples/s |\n|---|---|---|---|---|---|---|")
    for name, s in sides.items():
        wm = {p: statistics.median(s.wall[p]) for p in PARTS}
        cm = {p: statistics.median(s.cpu[p]) for p in PARTS}
        tot = sum(wm.values())
        samples = s.n * s.cfg.ppo.steps_per_env
        print(f"| {name} | " + " | ".join(f"{wm[p]:.1f} ({cm[p]:.1f})" for p in PARTS) + f" | {tot:.1f} | " +
              " / ".join(f"{wm[p] / tot:.0%}" for p in PARTS) + f" | {samples / tot:.0f} |")
    print(f"\nload average after: {load_average()}; process CPU {time.process_time() - cpu0:.0f} s in "
          f"{time.perf_counter() - wall0:.0f} s wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
