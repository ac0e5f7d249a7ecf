"""t-SNE of posterior RSSM features from zero-shot rollouts on chosen embodiments, with a separation score.

    dreamer-peac tsne snapshot=PATH embodiments=unseen episodes=K

The CLI wiring (cli.py) loads the snapshot and builds envs; everything after that lives here:

    from dreamer_peac.analysis.tsne import run_tsne
    agent = ...                                   # Agent built from the snapshot's config, weights loaded
    suite = envs.registry.get_suite(cfg.env.suite)
    ids = suite.resolve_ids(embodiments)          # "unseen" | "train" | "all" | "0,2"
    make_env_fn = lambda eid, seed: envs.make_env(cfg.env.suite, cfg.env.task, eid, seed=seed,
                                                  image_size=cfg.env.image_size,
                                                  action_repeat=cfg.env.action_repeat,
                                                  episode_frames=cfg.env.episode_frames,
                                                  reward_free=True)
    result = run_tsne(agent, make_env_fn, ids, out_dir, episodes=K, max_steps=None, deter_only=False,
                      device=device, perplexity=30, max_iter=1000, seed=0,
                      title=f"{cfg.method.name} {cfg.env.suite} ({embodiments})")
    # result: {"png", "csv", "json", "knn_accuracy", "silhouette", "silhouette_features", "n_points", ...}

    # or, in two steps (what dreamer_peac/analysis/snapshot_eval.py does):
    feats, labels, meta = collect_features(agent, make_env_fn, ids, episodes, max_steps, deter_only, device)
    result = tsne_from_features(feats, labels, meta["names"], meta, out_dir, title=..., perplexity=30)

Separation score: the leave-one-out 5-NN label accuracy in the 2-D embedding (chance is about the
largest class fraction; well-separated clusters give ~1). t-SNE distorts between-cluster distances, so
the k-NN accuracy is the primary number; the silhouette (in the embedding, and in feature space) is
reported as well.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from .figures import headless_matplotlib, save_figure

# Convention for batch["action"][t] passed to agent.observe (as in DreamerV2 replay): the action that
# led to observation t; zeros at the first step of an episode.
ACTION_IS_PREVIOUS = True


# ----------------------------------------------------------------------------------------------
# Embedding and scores
# ----------------------------------------------------------------------------------------------
def embed(features: np.ndarray, perplexity: float = 30.0, max_iter: int = 1000, seed: int = 0,
          pca_dims: Optional[int] = 50, threads: Optional[int] = None) -> np.ndarray:
    """(N, F) features -> (N, 2) t-SNE coordinates (scikit-learn TSNE, PCA init, auto learning rate).

    Features wider than pca_dims are first reduced with PCA (the usual t-SNE practice, and much faster
    for the 1224-d RSSM feature). The perplexity is clipped below N (TSNE requires perplexity < N).
    threads caps the OpenMP / BLAS threads (threadpoolctl); on a busy machine 1 is much faster than
    oversubscribed threads (120 points: 0.2 s with 1 thread vs 6 s oversubscribed, measured here).
    """
    if threads is not None:
        from threadpoolctl import threadpool_limits
        with threadpool_limits(limits=int(threads)):
            return embed(features, perplexity, max_iter, seed, pca_dims, None)
    from sklearn.decomposition import PCA
    from sklearn.manifold import TSNE
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"features must be (N, F), got shape {x.shape}")
    n = x.shape[0]
    if n < 3:
        raise ValueError(f"t-SNE needs at least 3 points, got {n}")
    if not np.all(np.isfinite(x)):
        raise ValueError("features contain NaN or inf")
    if pca_dims is not None and x.shape[1] > pca_dims and n > pca_dims:
        x = PCA(n_components=pca_dims, random_state=seed).fit_transform(x)
    perplexity = float(min(perplexity, max(1.0, (n - 1) / 3.0)))
    tsne = TSNE(n_components=2, perplexity=perplexity, max_iter=int(max_iter), init="pca",
                learning_rate="auto", random_state=seed)
    return tsne.fit_transform(x).astype(np.float32)


def knn_accuracy(coords: np.ndarray, labels: Sequence[int], k: int = 5) -> float:
    """Leave-one-out k-NN label accuracy: the fraction of points whose k nearest other points vote
    (majority; a tie goes to the tied label with the nearest member) for the point's own label."""
    from sklearn.neighbors import NearestNeighbors
    x = np.asarray(coords, dtype=np.float64)
    y = np.asarray(labels)
    n = len(x)
    if n < 2:
        return float("nan")
    k = int(min(k, n - 1))
    nn = NearestNeighbors(n_neighbors=min(k + 1, n)).fit(x)
    _, idx = nn.kneighbors(x)
    correct = 0
    for i in range(n):
        neigh = [j for j in idx[i] if j != i][:k]   # drop the point itself (robust to duplicates)
        votes: Dict[object, int] = {}
        for j in neigh:
            votes[y[j]] = votes.get(y[j], 0) + 1
        top = max(votes.values())
        tied = {lab for lab, c in votes.items() if c == top}
        pred = next(y[j] for j in neigh if y[j] in tied)  # neighbours are sorted by distance
        correct += int(pred == y[i])
    return correct / n


def silhouette(coords: np.ndarray, labels: Sequence[int]) -> float:
    """Silhouette score (Euclidean); NaN when it is undefined (one label, or one point per label)."""
    from sklearn.metrics import silhouette_score
    y = np.asarray(labels)
    k = len(np.unique(y))
    if k < 2 or k >= len(y):
        return float("nan")
    return float(silhouette_score(np.asarray(coords, dtype=np.float64), y))


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------
def _names_per_point(labels: np.ndarray, names: Union[Mapping[int, str], Sequence[str], None]) -> List[str]:
    if names is None:
        return [str(int(l)) for l in labels]
    if isinstance(names, Mapping):
        return [str(names.get(int(l), int(l))) for l in labels]
    names = list(names)
    if len(names) != len(labels):
        raise ValueError(f"names has {len(names)} entries for {len(labels)} points (give one per point or a dict)")
    return [str(n) for n in names]


def write_tsne(coords: np.ndarray, labels: Sequence[int], names, out_dir, title: str = "t-SNE",
               meta: Optional[Mapping[str, Sequence]] = None, stem: str = "tsne") -> Dict[str, str]:
    """Write <stem>.png (one colour per embodiment) and <stem>.csv (x, y, embodiment_id, embodiment_name,
    episode, step; one row per state). names: {embodiment_id: name} or one name per point.
    meta may give per-point `episode` and `step` (else -1). Returns {"png": path, "csv": path}."""
    headless_matplotlib()
    import matplotlib.pyplot as plt
    import pandas as pd

    coords = np.asarray(coords)
    labels = np.asarray(labels).astype(np.int64)
    n = len(labels)
    if coords.shape != (n, 2):
        raise ValueError(f"coords must be ({n}, 2), got {coords.shape}")
    point_names = _names_per_point(labels, names)
    meta = meta or {}
    episode = np.asarray(meta.get("episode", np.full(n, -1)), dtype=np.int64)
    step = np.asarray(meta.get("step", np.full(n, -1)), dtype=np.int64)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / f"{stem}.csv"
    pd.DataFrame({"x": coords[:, 0], "y": coords[:, 1], "embodiment_id": labels,
                  "embodiment_name": point_names, "episode": episode, "step": step}).to_csv(csv, index=False)

    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    ids = sorted(np.unique(labels).tolist())
    cmap = plt.get_cmap("tab10" if len(ids) <= 10 else "tab20")
    first_name = {}
    for l, nm in zip(labels.tolist(), point_names):
        first_name.setdefault(l, nm)
    for i, l in enumerate(ids):
        m = labels == l
        ax.scatter(coords[m, 0], coords[m, 1], s=6, alpha=0.7, color=cmap(i % cmap.N),
                   label=f"{first_name[l]} (id {l})")
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(markerscale=3, fontsize="small", loc="best")
    fig.tight_layout()
    png = save_figure(fig, out / f"{stem}.png", dpi=130, bbox_inches=None)
    return {"png": str(png), "csv": str(csv)}


def tsne_from_features(features: np.ndarray, labels: Sequence[int], names,
                       meta: Optional[Mapping[str, Sequence]], out_dir, title: str = "t-SNE", perplexity: float = 30.0,
                       max_iter: int = 1000, seed: int = 0, k: int = 5, stem: str = "tsne",
                       log: Callable[[str], None] = print, threads: Optional[int] = None) -> dict:
    """Embed, score and write. Returns {"png", "csv", "json", "knn_accuracy", "knn_k", "chance",
    "silhouette" (2-D embedding), "silhouette_features" (input space), "n_points", "n_embodiments"}
    and writes the same numbers to <stem>.json."""
    features = np.asarray(features)
    labels = np.asarray(labels).astype(np.int64)
    if len(features) != len(labels):
        raise ValueError(f"{len(features)} feature rows but {len(labels)} labels")
    coords = embed(features, perplexity=perplexity, max_iter=max_iter, seed=seed, threads=threads)
    paths = write_tsne(coords, labels, names, out_dir, title=title, meta=meta, stem=stem)
    _, counts = np.unique(labels, return_counts=True)
    scores = {
        "knn_accuracy": knn_accuracy(coords, labels, k=k), "knn_k": k,
        "chance": float(counts.max() / counts.sum()),
        "silhouette": silhouette(coords, labels),
        "silhouette_features": silhouette(features.reshape(len(features), -1), labels),
        "n_points": int(len(labels)), "n_embodiments": int(len(counts)),
        "perplexity": float(perplexity), "max_iter": int(max_iter), "seed": int(seed), "title": title,
    }
    jpath = Path(out_dir) / f"{stem}.json"
    jpath.write_text(json.dumps({k_: (None if isinstance(v, float) and math.isnan(v) else v)
                                 for k_, v in scores.items()}, indent=2))
    result = dict(paths, json=str(jpath), **scores)
    log(f"t-SNE: {scores['n_points']} states, {scores['n_embodiments']} embodiments; "
        f"{k}-NN accuracy {scores['knn_accuracy']:.3f} (chance {scores['chance']:.3f}), "
        f"silhouette {scores['silhouette']:.3f}")
    log(f"wrote {paths['png']}, {paths['csv']} and {jpath} (every number above and the settings)")
    return result


# ----------------------------------------------------------------------------------------------
# Rollouts (uses only agent.policy and agent.observe, see docs/contracts.md)
# ----------------------------------------------------------------------------------------------
def _to_numpy(x):
    if hasattr(x, "detach"):
        return x.detach().float().cpu().numpy()
    return np.asarray(x)


def _obs_keys(obs: Mapping) -> List[str]:
    """The observation keys handed to the agent: image and/or state (embodiment_id is added apart)."""
    keys = [k for k in ("image", "state") if k in obs]
    if not keys:
        raise KeyError(f"env observation has neither 'image' nor 'state' (keys: {sorted(obs)})")
    return keys


def _obs_array(key: str, value) -> np.ndarray:
    return np.asarray(value, dtype=np.uint8 if key == "image" else np.float32)


def collect_features(agent, make_env_fn: Callable[[int, int], object], embodiment_ids: Sequence[int],
                     episodes: int, max_steps: Optional[int] = None, deter_only: bool = False,
                     device="cpu", seed: int = 0) -> Tuple[np.ndarray, np.ndarray, dict]:
    """Roll the agent's eval policy zero-shot for `episodes` episodes on each embodiment and return the
    posterior features of every visited state.

    For each episode: act with agent.policy(obs, state, mode="eval") until the env ends the episode (or
    max_steps agent steps), then run agent.observe on the whole episode as one batch (1, T, ...) with
    image uint8 (1,T,3,H,W) (and/or state float32 (1,T,D) where the env gives one), action float32
    (1,T,A) (ACTION_IS_PREVIOUS: the action that led to obs t, zeros at t=0, as in docs/contracts.md),
    is_first bool (1,T), embodiment_id int64 (1,T); take feat (or deter if deter_only).

    Returns features (N, F) float32, labels (N,) int64 embodiment ids, and meta with per-point
    `embodiment_id`, `episode`, `step`, `embodiment_name` arrays plus `names` {id: name}.
    """
    import torch

    feats, labels, episode_idx, steps, point_names = [], [], [], [], []
    names: Dict[int, str] = {}
    for eid in embodiment_ids:
        eid = int(eid)
        env = make_env_fn(eid, seed)
        try:
            for ep in range(int(episodes)):
                obs, info = env.reset(seed=seed + 1000 * eid + ep)
                names[eid] = str((info or {}).get("embodiment_name", names.get(eid, eid)))
                steps_obs: Dict[str, list] = {k: [] for k in _obs_keys(obs)}
                actions, state = [], None
                prev_action = None
                done, t = False, 0
                while not done:
                    arrays = {k: _obs_array(k, obs[k]) for k in steps_obs}
                    policy_obs = {k: torch.as_tensor(v[None]).to(device) for k, v in arrays.items()}
                    policy_obs["is_first"] = torch.tensor([t == 0], dtype=torch.bool, device=device)
                    policy_obs["embodiment_id"] = torch.tensor([eid], dtype=torch.int64, device=device)
                    with torch.no_grad():
                        out, state = agent.policy(policy_obs, state, mode="eval")
                    action = _to_numpy(out["action"])[0].astype(np.float32)
                    if prev_action is None:
                        prev_action = np.zeros_like(action)
                    for k, v in arrays.items():
                        steps_obs[k].append(v)
                    actions.append(prev_action if ACTION_IS_PREVIOUS else action)
                    prev_action = action
                    obs, _, terminated, truncated, _ = env.step(action)
                    t += 1
                    done = bool(terminated or truncated) or (max_steps is not None and t >= max_steps)
                T = len(actions)
                is_first = np.zeros((1, T), dtype=bool)
                is_first[0, 0] = True
                batch = {k: torch.as_tensor(np.stack(v)[None]).to(device) for k, v in steps_obs.items()}
                batch.update({
                    "action": torch.as_tensor(np.stack(actions)[None]).to(device),
                    "is_first": torch.as_tensor(is_first).to(device),
                    "embodiment_id": torch.full((1, T), eid, dtype=torch.int64, device=device),
                })
                with torch.no_grad():   # the Dreamer's posterior (deter or feat); another backbone's features()
                    if hasattr(agent, "observe"):
                        latent = agent.observe(batch)["deter" if deter_only else "feat"]
                    else:
                        latent = agent.features(batch)
                f = _to_numpy(latent)[0].reshape(T, -1).astype(np.float32)
                feats.append(f)
                labels.append(np.full(T, eid, dtype=np.int64))
                episode_idx.append(np.full(T, ep, dtype=np.int64))
                steps.append(np.arange(T, dtype=np.int64))
                point_names += [names[eid]] * T
        finally:
            close = getattr(env, "close", None)
            if callable(close):
                close()
    if not feats:
        raise ValueError("no states collected (no embodiment ids or episodes=0)")
    labels_arr = np.concatenate(labels)
    meta = {"embodiment_id": labels_arr, "episode": np.concatenate(episode_idx), "step": np.concatenate(steps),
            "embodiment_name": np.asarray(point_names), "names": names}
    return np.concatenate(feats), labels_arr, meta


def run_tsne(agent, make_env_fn, embodiment_ids: Sequence[int], out_dir, episodes: int = 2,
             max_steps: Optional[int] = None, deter_only: bool = False, device="cpu", perplexity: float = 30.0,
             max_iter: int = 1000, seed: int = 0, title: Optional[str] = None, k: int = 5,
             log: Callable[[str], None] = print, threads: Optional[int] = None) -> dict:
    """collect_features + tsne_from_features; what `dreamer-peac tsne` calls after building agent and envs."""
    feats, labels, meta = collect_features(agent, make_env_fn, embodiment_ids, episodes, max_steps=max_steps,
                                           deter_only=deter_only, device=device, seed=seed)
    what = "deter" if deter_only else "feat"
    title = title or f"t-SNE of RSSM {what}, {len(set(labels.tolist()))} embodiments"
    return tsne_from_features(feats, labels, meta["names"], meta, out_dir, title=title,
                              perplexity=perplexity, max_iter=max_iter, seed=seed, k=k, log=log, threads=threads)
