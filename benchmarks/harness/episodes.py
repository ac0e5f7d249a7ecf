"""The held-out episode loop of the learning studies: how well a PEAC snapshot's context model q(e | h)
tells the training embodiments apart on fresh episodes.

For each training embodiment e, `episodes` fresh episodes (env seeds from `seed + 20000`, never used in
training) are collected with the snapshot's policy in `mode` (explore: the pre-training data distribution);
every step t >= H gives a history h_t = ((x_j, a_j), j = t-H .. t-1) of the per-step features x_j (what the
backbone's context model reads: the state, or the encoded frame stack) and the actions, and

    acc = mean_t [argmax_e' q(e' | h_t) == e],   R_CE = mean_t [-log q(e | h_t)]    (chance: 1/N, log N)

averaged over the episodes.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, List


def heldout_accuracy(snapshot: Path, episodes: int, seed: int, keep: Callable[[dict, Any], Any],
                     features: Callable[[Any, List[Any]], Any], mode: str = "explore") -> dict:
    """-> dict(acc, r_ce, chance, log_n). `keep(obs, policy_state)` is called at every step after the
    policy acted and returns what the step keeps (a copy: the env may reuse its arrays); `features(agent,
    kept)` turns an episode's kept values into the (T, D) features the context model reads (called without
    gradients)."""
    import numpy as np
    import torch

    from dreamer_peac.analysis.snapshot_eval import load_agent
    from dreamer_peac.driver import episode_seed, obs_to_torch
    from dreamer_peac.methods.peac import r_ce

    agent, cfg, suite, make_env, device, _ = load_agent(str(snapshot), device="cpu", precision="fp32")
    H = cfg.ddpg.history
    accs, rces = [], []
    for eid in suite.train_ids:
        env = make_env(eid)
        for k in range(episodes):
            obs, _ = env.reset(seed=episode_seed(seed + 20_000, eid, k))
            kept, actions, state, first, done = [], [], None, True, False
            while not done:
                batch = {kk: np.asarray(v)[None] for kk, v in obs.items()}
                out, state = agent.policy(obs_to_torch(batch, np.array([first]), device), state, mode)
                a = out["action"][0].numpy()
                kept.append(keep(obs, state))
                actions.append(torch.as_tensor(a.copy()))              # a_j, taken at step j
                obs, _, term, trunc, _ = env.step(a)
                first, done = False, term or trunc
            with torch.no_grad():
                x = features(agent, kept)                               # (T, D)
                act = torch.stack(actions)                              # (T, A)
                idx = torch.arange(H, len(x))[:, None] + torch.arange(-H, 0)[None, :]   # (T-H, H)
                logits = agent.method.context(x[idx], act[idx])
            labels = torch.full((len(idx),), eid)
            accs.append((logits.argmax(-1) == labels).float().mean().item())
            rces.append(r_ce(logits, labels).mean().item())
        env.close()
    return dict(acc=float(np.mean(accs)), r_ce=float(np.mean(rces)), chance=1 / suite.num_train,
                log_n=float(np.log(suite.num_train)))
