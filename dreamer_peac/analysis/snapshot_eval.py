"""`eval` and `tsne`: load a snapshot (or a checkpoint) and run its policy on chosen embodiments.

The device and the precision are the reader's (`device=` / `precision=`, default auto), never the
snapshot's own `train.device` / `train.precision`: a snapshot trained on a GPU in fp16 opens on a CPU."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from ..config import ConfigError, config_from_dict


DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


def load_agent(path: str, task: Optional[str] = None, device: str = "auto", precision: str = "auto",
               trust: Optional[bool] = None):
    """-> (agent, cfg, suite, make_env, device, state) for a snapshot or checkpoint file, on the given
    device and precision (not the file's). `trust`: checkpoint.load_snapshot's (None: the environment's)."""
    import envs

    from ..backbones.registry import make_agent
    from ..checkpoint import load_snapshot
    from ..trainer import env_factory, observation_spec, resolve_device

    if device not in DEVICES:
        raise ConfigError(f"device={device!r} is not one of {'|'.join(DEVICES)}")
    if precision not in PRECISIONS:
        raise ConfigError(f"precision={precision!r} is not one of {'|'.join(PRECISIONS)}")
    state = load_snapshot(path, trust)
    if "agent" not in state or "config" not in state:
        raise ConfigError(f"{path} holds no agent state and config; is it a snapshot or checkpoint?")
    cfg = config_from_dict(state["config"])
    cfg.train.device, cfg.train.precision = device, precision   # the reader's, not the writer's
    if task is not None:
        cfg.env.task = task
    suite = envs.get_suite(cfg.env.suite)
    suite.check_task(cfg.env.task)
    device = resolve_device(cfg)
    make_env = env_factory(cfg, reward_free=False)
    probe = make_env(suite.train_ids[0])
    obs_spec = observation_spec(probe, cfg)
    act_dim = int(probe.action_space.shape[0])
    probe.close()
    agent = make_agent(cfg, obs_spec, act_dim, suite.num_train, device)
    agent.load_state_dict(state["agent"])
    return agent, cfg, suite, make_env, device, state


def _open(path: str, embodiments: str, episodes: int, task: Optional[str] = None, device: str = "auto",
          precision: str = "auto", trust: Optional[bool] = None):
    """Check the episode count, pick the render backend, load the agent and resolve the embodiments:
    -> load_agent's tuple + the embodiment ids."""
    from envs.rendering import ensure_backend

    if episodes <= 0:
        raise ConfigError(f"episodes must be > 0, got {episodes}")
    ensure_backend(log=print)
    loaded = load_agent(path, task, device, precision, trust)
    return loaded + (loaded[2].resolve_ids(embodiments),)


def eval_snapshot(path: str, embodiments: str = "all", episodes: int = 5, out_dir: Optional[str] = None,
                  task: Optional[str] = None, device: str = "auto", precision: str = "auto",
                  trust: Optional[bool] = None) -> Path:
    from ..evaluate import append_records, evaluate

    agent, cfg, suite, make_env, device, state, ids = _open(path, embodiments, episodes, task, device, precision,
                                                            trust)
    out = Path(out_dir) if out_dir else Path(path).parent.parent / f"eval-{Path(path).stem}"
    out.mkdir(parents=True, exist_ok=True)
    for name in ("eval.jsonl", "eval.csv"):
        (out / name).unlink(missing_ok=True)
    frame = int(state.get("frame", state.get("counters", {}).get("frames", 0)))
    meta = dict(method=cfg.method.name, suite=cfg.env.suite, task=cfg.env.task, seed=cfg.seed, phase="eval")
    records = evaluate(agent, make_env, ids, episodes, suite, frame, cfg.seed, meta, device)
    append_records(out, records)
    for r in records:
        print(f"{r['embodiment_name']:>24s} ({r['split']:>6s}): return {r['return_mean']:.1f} ± {r['return_std']:.1f}")
    print(f"wrote {out / 'eval.jsonl'} and {out / 'eval.csv'}")
    return out


def tsne_snapshot(path: str, embodiments: str = "unseen", episodes: int = 2, out_dir: Optional[str] = None,
                  deter_only: bool = False, max_steps: Optional[int] = None, perplexity: float = 30.0,
                  device: str = "auto", precision: str = "auto", trust: Optional[bool] = None) -> dict:
    from .tsne import collect_features, tsne_from_features

    agent, cfg, suite, make_env, device, state, ids = _open(path, embodiments, episodes, device=device,
                                                            precision=precision, trust=trust)
    out = Path(out_dir) if out_dir else Path(path).parent.parent / f"tsne-{Path(path).stem}-{embodiments}"
    from ..driver import acting_threads

    with acting_threads(device):
        feats, labels, meta = collect_features(agent, lambda eid, seed: make_env(eid), ids, episodes, max_steps,
                                               deter_only, device, seed=cfg.seed)
    names = {eid: suite.embodiment(eid).name for eid in ids}
    result = tsne_from_features(feats, labels, names, meta, out, perplexity=perplexity, seed=cfg.seed,
                                title=f"{cfg.method.name} on {suite.name} ({embodiments})")
    return result
