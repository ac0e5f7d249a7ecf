"""RL-ViGen's DrQ (github:gemcollector/RL-ViGen, algos/drq.py) and ours, built alike on one prepared batch.

benchmarks/parity_drq.py (number by number) and update_throughput_drq.py (the time of an update) share
these: the sizes, `load_rlvigen` (RL-ViGen's utils.py and algos/drq.py imported from a checkout or an export,
harness/isolation.py), both agents' constructors and the batch in both layouts.
"""
from __future__ import annotations

import copy
import hashlib
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np
import torch

from harness.isolation import official_import
from dreamer_peac.backbones.registry import make_agent
from dreamer_peac.config import load_config

Tensor = torch.Tensor
FRAMES, STACK, SIZE, ACT, EMBODIMENTS = 3, 3, 84, 7, 3
PAD = 4                                  # RandomShiftsAug(pad=4), drq.py:224
DISCOUNT = 0.99                          # n-step 1: the replay's discount is gamma (drq_config.yaml:10, :21)
OFFICIAL_KW = dict(lr=1e-4, feature_dim=50, critic_target_tau=0.01, num_expl_steps=2000, update_every_steps=2,
                   stddev_schedule="linear(1.0,0.1,100000)", stddev_clip=0.3, init_temperature=0.1,
                   log_std_bounds=[-10, 2], hidden_depth=2)     # cfgs/drq_config.yaml:39-55, cfgs/task/easy.yaml:2


@dataclass(frozen=True)
class Sizes:
    hidden: int
    batch: int


SIZES = {"paper": Sizes(1024, 256), "small": Sizes(64, 16), "smoke": Sizes(32, 4)}


# ---------------------------------------------------------------------------------------------------
# Importing RL-ViGen
# ---------------------------------------------------------------------------------------------------
def _hydra_utils(mod: types.ModuleType) -> None:
    def instantiate(*a, **k):
        raise RuntimeError("hydra placeholder: build the agent by hand (rlvigen.build_official)")
    mod.instantiate = instantiate


def _omegaconf(mod: types.ModuleType) -> None:
    mod.OmegaConf = types.SimpleNamespace()


# imported by RL-ViGen, not used by algos/drq.py: hydra (drq.py:5), torchvision (utils.py:159-160), omegaconf
PLACEHOLDERS = ("hydra", "hydra.utils", "omegaconf", "torchvision", "torchvision.transforms",
                "torchvision.datasets")
FILLS = {"hydra.utils": _hydra_utils, "omegaconf": _omegaconf}      # the attributes a stand-in needs


def git_blob(path: Path) -> str:
    """The git blob id of a file (what `git ls-tree HEAD <path>` prints), to name the version read."""
    data = path.read_bytes()
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def load_rlvigen(path: str) -> types.SimpleNamespace:
    """Import RL-ViGen's utils.py and algos/drq.py from `path` -> namespace(root, utils, drq, blobs)."""
    root = Path(path).expanduser().resolve()
    files = {"utils": root / "utils.py", "drq": root / "algos" / "drq.py"}
    missing = [str(f) for f in files.values() if not f.exists()]
    if missing:
        raise SystemExit(f"--official {path}: missing {missing}. Point it at an RL-ViGen checkout or an export: "
                         "git clone https://github.com/gemcollector/RL-ViGen && "
                         "git -C RL-ViGen archive HEAD algos utils.py | tar -x -C DIR")
    stand_ins = {n: FILLS.get(n) for n in PLACEHOLDERS}
    with official_import(root, top=("utils",), placeholders=stand_ins, on_path=False) as clone:
        ns = types.SimpleNamespace(root=root, placeholders=clone.placeholders,
                                   blobs={k: git_blob(f) for k, f in files.items()})
        ns.utils = clone.load_file(files["utils"], "utils")           # the top-level name drq.py imports
        ns.drq = clone.load_file(files["drq"], "rlvigen_drq")         # by file: not algos/__init__.py
        if ns.drq.utils is not ns.utils:
            raise RuntimeError(f"algos/drq.py imported utils from {ns.drq.utils.__file__}, not {files['utils']}")
    return ns


# ---------------------------------------------------------------------------------------------------
# Building both sides
# ---------------------------------------------------------------------------------------------------
def build_official(ns, s: Sizes, use_tb: bool = True):
    return ns.drq.DrQAgent(obs_shape=(3 * STACK, SIZE, SIZE), action_shape=(ACT,), device="cpu",
                           hidden_dim=s.hidden, use_tb=use_tb, **OFFICIAL_KW)


def our_overrides(s: Sizes, method: str = "drq", phase: str = "train") -> List[str]:
    return ["backbone=drq", "preset=paper", f"method={method}", f"phase={phase}", f"ddpg.hidden={s.hidden}",
            f"train.batch_size={s.batch}", "train.device=cpu"]


_CONFIGS: Dict[tuple, object] = {}


def build_ours(s: Sizes, extra: Sequence[str] = (), method: str = "drq", phase: str = "train"):
    key = tuple(our_overrides(s, method, phase) + list(extra))
    if key not in _CONFIGS:                # read the config files once per process
        _CONFIGS[key] = load_config(list(key))
    cfg = copy.deepcopy(_CONFIGS[key])
    return make_agent(cfg, {"image": ((FRAMES, SIZE, SIZE), np.uint8)}, ACT, EMBODIMENTS, "cpu")


def make_batch(s: Sizes, seed: int = 0) -> Dict[str, Tensor]:
    """Our layout: obs / next_obs (B, 9, 84, 84) uint8, action (B,7) in [-1,1], reward, discount (gamma^1),
    embodiment_id (B,)."""
    g = torch.Generator().manual_seed(seed)
    B, C = s.batch, 3 * STACK
    return dict(obs=torch.randint(0, 256, (B, C, SIZE, SIZE), dtype=torch.uint8, generator=g),
                next_obs=torch.randint(0, 256, (B, C, SIZE, SIZE), dtype=torch.uint8, generator=g),
                action=torch.rand(B, ACT, generator=g) * 2 - 1, reward=torch.rand(B, generator=g) * 3,
                discount=torch.full((B,), DISCOUNT), embodiment_id=torch.randint(0, EMBODIMENTS, (B,), generator=g))


def official_batch(b: Dict[str, Tensor]) -> Tuple[Tensor, ...]:
    """-> RL-ViGen's replay tuple (replay_buffer.py: obs, action, reward, discount, next_obs; (B,1) scalars)."""
    B = b["obs"].shape[0]
    return (b["obs"], b["action"], b["reward"].reshape(B, 1), b["discount"].reshape(B, 1), b["next_obs"])


