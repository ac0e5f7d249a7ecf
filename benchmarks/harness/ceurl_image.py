"""The official PEAC agents from pixels (thu-ml/CEURL `DMC_image/`), imported from a checkout and built by hand.

benchmarks/parity_official.py, parity_baselines.py and update_throughput.py share these: `load_official`
(the agent modules imported from the given folder, harness/isolation.py), the official config of each of our
methods and its agent, and our batch in the official replay layout. Nothing of the official code is copied
here; its agent modules need torch, numpy, omegaconf and dm_env, and import `hydra` without using it (an empty
placeholder stands in when it is not installed: `pip install -e '.[parity]'` has it).
"""
from __future__ import annotations

import contextlib
import os
import types
from pathlib import Path
from typing import Dict, Sequence

import torch

from harness.isolation import official_import

Tensor = torch.Tensor

# the official agent YAML (configs/agent/<file>) of each of our methods
OFFICIAL_AGENT = {"dreamer": "dreamer", "lbs": "lbs_dreamer", "peac_lbs": "peac_lbs",
                  "diayn": "diayn_dreamer", "peac_diayn": "peac_diayn"}
# the modules load_official imports, and the short name of each on the namespace
MODULES = (("dreamer", "agent.dreamer"), ("lbs", "agent.lbs"), ("peac", "agent.peac"), ("peac_lbs", "agent.peac_lbs"),
           ("diayn", "agent.diayn"), ("peac_diayn", "agent.peac_diayn"), ("skill_utils", "agent.skill_utils"))


def load_official(path: str, extra: Sequence[tuple] = ()) -> types.SimpleNamespace:
    """Import the official agent modules from `path` (a CEURL DMC_image/ checkout): utils, agent.dreamer_utils
    (as `common`), MODULES and `extra` ((short name, module) pairs). -> namespace with root, mods {module:
    module} and each module under its short name. The names `utils` and `agent` are in sys.modules only while
    the files import."""
    root = Path(path).expanduser().resolve()
    if not (root / "agent" / "dreamer_utils.py").exists():
        raise SystemExit(f"--official {path}: no agent/dreamer_utils.py there. Point it at the DMC_image/ "
                         "folder of a CEURL checkout (git clone https://github.com/thu-ml/CEURL).")
    # the official agent modules `import hydra` but never call it (no `hydra.` in agent/*.py)
    with official_import(root, placeholders=["hydra"]) as clone:
        ns = types.SimpleNamespace(root=root, mods=clone.mods)
        ns.utils = clone.load("utils")
        ns.common = clone.load("agent.dreamer_utils")
        for short, mod in (*MODULES, *extra):
            setattr(ns, short, clone.load(mod))
    return ns


def official_config(off, method: str, s, device: str = "cpu", precision: int = 32,
                    num_embodiments: int = 3):
    """The official global config (configs/dreamer.yaml + configs/dmc_pixels.yaml, and for plain Dreamer
    the fine-tuning overrides of dreamer_finetune.yaml), resized to `s` (parity_official.Sizes' fields: deter,
    hidden, stoch, classes, depth, layers, units, disc_units, skill_units, num_embodiments; None: the official sizes);
    -> (cfg, agent kwargs, agent class path)."""
    from omegaconf import OmegaConf
    cfg = OmegaConf.merge(OmegaConf.load(off.root / "configs" / "dreamer.yaml"),
                          OmegaConf.load(off.root / "configs" / "dmc_pixels.yaml"))
    OmegaConf.set_struct(cfg, False)
    if s is not None:
        cfg.rssm.update(deter=s.deter, hidden=s.hidden, stoch=s.stoch, discrete=s.classes, ensemble=1)
        for key in ("encoder", "decoder"):
            cfg[key].cnn_depth = s.depth
        for key in ("reward_head", "actor", "critic"):
            cfg[key].update(layers=s.layers, units=s.units)
        cfg.task_head.units = s.disc_units
        num_embodiments = s.num_embodiments
    cfg.update(device=device, precision=precision)
    agent = OmegaConf.load(off.root / "configs" / "agent" / f"{OFFICIAL_AGENT[method]}.yaml")
    kwargs = {k: v for k, v in OmegaConf.to_container(agent).items()
              if k not in ("_target_", "cfg", "obs_space", "act_spec")}
    if method == "dreamer":      # trained on a task reward: the fine-tuning settings
        ft = OmegaConf.load(off.root / "dreamer_finetune.yaml")
        kwargs.update(grad_heads=list(ft.grad_heads), reward_norm=OmegaConf.to_container(ft.reward_norm),
                      actor_ent=ft.actor_ent)
    if "task_number" in kwargs:
        kwargs["task_number"] = num_embodiments
    if "diayn_hidden" in kwargs and s is not None:
        kwargs["diayn_hidden"] = s.skill_units
    return cfg, kwargs, agent["_target_"]


def build_official(off, method: str, s, act_dim: int = 6, **config_kw):
    """The official agent of `method` (s=None: at the official sizes); config_kw go to official_config."""
    cfg, kwargs, target = official_config(off, method, s, **config_kw)
    module, cls = target.rsplit(".", 1)
    if module not in off.mods:
        raise RuntimeError(f"{method}: the official agent {target} is in {module}, which load_official did not import")
    klass = getattr(off.mods[module], cls)
    obs_space = {"observation": types.SimpleNamespace(shape=(3, 64, 64))}
    act_spec = types.SimpleNamespace(shape=(s.act_dim if s is not None else act_dim,))
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        agent = klass(cfg=cfg, obs_space=obs_space, act_spec=act_spec, **kwargs)
    return agent


def official_batch(b: Dict[str, Tensor]) -> Dict[str, Tensor]:
    """The official replay layout. Its skill at step t is the skill that chose the action LEADING to obs t
    (dreamer_pretrain.py stores `meta` with the obs the action produced), i.e. our skill[t-1]."""
    B, T = b["action"].shape[:2]
    d = dict(observation=b["image"], action=b["action"], is_first=b["is_first"],
             is_terminal=torch.zeros(B, T, dtype=torch.bool),
             reward=b.get("reward", torch.zeros(B, T))[..., None],
             embodiment_id=b["embodiment_id"][..., None])
    if "skill" in b:
        d["skill"] = torch.cat([b["skill"][:, :1], b["skill"][:, :-1]], 1)
    return d
