"""The shape of the house (docs/architecture.md): the import graph of dreamer_peac/ and envs/ has no circle
and no import from a lower floor back up; nothing outside the backbone registry compares a backbone with a
name; a backbone is one registry row (a toy one, defined here, trains through the CLI); the contract does
not drag in the registry; and files written before the backbones/ move still load.

The graph is read with `ast` from every `import` and `from ... import` statement anywhere in a module:
module level and inside functions alike, since a function-level import that closes a circle is a circle
all the same (it only shows up later). `from pkg import name` counts as an import of the module
pkg.name where that is a module, else of pkg. The parent packages a dotted import runs (pkg/__init__.py)
are not edges of their own: a package's __init__ that re-exports its submodules would otherwise make a
circle of every sibling import. The backbone packages' __init__ files import nothing (checked below), so
no circle can hide there.
"""
import ast
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Set

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("dreamer_peac", "envs")
REGISTRY = "dreamer_peac.backbones.registry"


# ---- the import graph ---------------------------------------------------------------------------
def _modules() -> Dict[str, tuple]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


MODULES = _modules()


def _targets(mod: str, is_pkg: bool, node) -> List[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        base = mod if is_pkg else mod.rsplit(".", 1)[0]
        for _ in range(node.level - 1):
            base = base.rsplit(".", 1)[0]
        target = base + ("." + node.module if node.module else "")
    else:
        target = node.module
    return [f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else target for a in node.names]


def import_graph() -> Dict[str, Set[str]]:
    """{module: the modules of dreamer_peac/ and envs/ it imports} (see the module docstring)."""
    graph = {}
    for mod, (path, is_pkg) in MODULES.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for t in _targets(mod, is_pkg, node):
                    while t not in MODULES and "." in t:   # `import a.b.c.attr` -> the deepest module
                        t = t.rsplit(".", 1)[0]
                    if t in MODULES and t != mod:
                        edges.add(t)
        graph[mod] = edges
    return graph


def find_cycle(graph: Dict[str, Set[str]]):
    """One circle of the graph as a list [a, b, ..., a], or None."""
    state: Dict[str, int] = {}
    stack: List[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


# The floors, bottom first: a module imports only modules of its own floor or below. A module matches
# the longest prefix listed; a module of no floor fails the test (place it when adding it).
FLOORS = (
    ("base", ("envs", "dreamer_peac.backbones.contract", "dreamer_peac.precision", "dreamer_peac.schedule")),
    ("backbone parts", ("dreamer_peac.backbones.dreamer.nets", "dreamer_peac.backbones.dreamer.world_model",
                        "dreamer_peac.backbones.dreamer.behavior", "dreamer_peac.backbones.ddpg.nets",
                        "dreamer_peac.backbones.ddpg.method", "dreamer_peac.backbones.ddpg.checks",
                        "dreamer_peac.backbones.drq.nets", "dreamer_peac.backbones.drq.checks",
                        "dreamer_peac.backbones.ppo.method")),
    ("methods", ("dreamer_peac.methods",)),
    ("agents", ("dreamer_peac.backbones",)),         # agent.py, method_table.py and the package files
    ("registry", (REGISTRY,)),
    ("run", ("dreamer_peac", "dreamer_peac.config", "dreamer_peac.replay", "dreamer_peac.logger",
             "dreamer_peac.checkpoint", "dreamer_peac.driver", "dreamer_peac.evaluate", "dreamer_peac.trainer",
             "dreamer_peac.rundir", "dreamer_peac.phases")),
    ("analysis", ("dreamer_peac.analysis",)),
    ("orchestration", ("dreamer_peac.protocol", "dreamer_peac.sweep")),
    ("cli", ("dreamer_peac.cli",)),
)


def floor_of(mod: str) -> int:
    best, floor = -1, None
    for i, (_, prefixes) in enumerate(FLOORS):
        for p in prefixes:
            if (mod == p or mod.startswith(p + ".")) and len(p) > best:
                best, floor = len(p), i
    return floor


def test_import_graph_has_no_circle():
    graph = import_graph()
    assert len(graph) > 80 and graph["dreamer_peac.trainer"]   # the walk found the package
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


def test_find_cycle_sees_a_function_level_circle():
    """The check can fail: a circle closed by an import inside a function is found."""
    graph = import_graph()
    assert REGISTRY in graph["dreamer_peac.config"]
    graph["dreamer_peac.backbones.ddpg.agent"] = graph["dreamer_peac.backbones.ddpg.agent"] | {REGISTRY}
    cycle = find_cycle(graph)
    assert cycle and REGISTRY in cycle and "dreamer_peac.backbones.ddpg.agent" in cycle


def test_no_import_from_a_lower_floor_up():
    graph = import_graph()
    unplaced = sorted(m for m in graph if floor_of(m) is None)
    assert not unplaced, f"modules on no floor of FLOORS: {unplaced}"
    up = [f"{m} ({FLOORS[floor_of(m)][0]}) imports {n} ({FLOORS[floor_of(n)][0]})"
          for m in sorted(graph) for n in sorted(graph[m]) if floor_of(n) > floor_of(m)]
    assert not up, "\n".join(up)
    assert not any(n.startswith("dreamer_peac") for m in graph if m.startswith("envs") for n in graph[m])


def test_backbone_packages_import_nothing_and_contract_stands_alone():
    graph = import_graph()
    for pkg in ("dreamer_peac", "dreamer_peac.backbones", "dreamer_peac.backbones.dreamer",
                "dreamer_peac.backbones.ddpg", "dreamer_peac.backbones.drq", "dreamer_peac.methods"):
        assert not graph[pkg], (pkg, graph[pkg])
    assert not graph["dreamer_peac.backbones.contract"]
    # nothing below the registry reaches it, at module or function level
    users = sorted(m for m in graph if REGISTRY in graph[m])
    assert all(floor_of(m) > floor_of(REGISTRY) for m in users), users
    # and at run time: importing the contract (or a backbone's agent) does not load the registry
    code = ("import sys, dreamer_peac.backbones.contract, dreamer_peac.backbones.ddpg.agent; "
            f"print({REGISTRY!r} in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ---- no backbone named outside the registry --------------------------------------------------------
def _mentions_backbone(node) -> bool:
    return any((isinstance(n, ast.Name) and "backbone" in n.id.lower())
               or (isinstance(n, ast.Attribute) and "backbone" in n.attr.lower()) for n in ast.walk(node))


def _strings(node) -> List[str]:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return [s for e in node.elts for s in _strings(e)]
    return []


def backbone_comparisons(path: Path, names, root: Path = ROOT) -> List[str]:
    """Comparisons in a file of a backbone value with a string (`cfg.backbone == "ddpg"`, `backbone in
    ("ddpg", "drq")`), and of anything with a backbone's name (`x != "drq"`)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, ast.Compare):
            continue
        operands = [node.left] + list(node.comparators)
        strings = [s for o in operands for s in _strings(o)]
        if (strings and any(_mentions_backbone(o) for o in operands)) or set(strings) & set(names):
            out.append(f"{path.relative_to(root)}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_no_backbone_compared_with_a_name_outside_the_registry(tmp_path):
    from dreamer_peac.backbones import registry

    names = registry.names()
    assert {"dreamer", "ddpg", "drq"} <= set(names)
    found = [hit for mod, (path, _) in MODULES.items() if mod != REGISTRY
             for hit in backbone_comparisons(path, names)]
    assert not found, "ask backbones/registry.py for the property instead:\n" + "\n".join(found)
    # the check can fail
    bad = tmp_path / "bad.py"
    bad.write_text('def f(cfg, kind, b):\n    if cfg.backbone == "x" or kind != "drq":\n        pass\n'
                   '    return b in ("ddpg", "y"), cfg.method.name == "peac"\n')
    hits = [h.split(": ", 1)[1] for h in backbone_comparisons(bad, names, root=tmp_path)]
    assert hits == ["cfg.backbone == 'x'", "kind != 'drq'", "b in ('ddpg', 'y')"]


# ---- a backbone is one registry row ----------------------------------------------------------------
class ToyMethod:
    """The toy backbone's one method: no pre-training, no modules."""

    name = "toy"
    pretrains = False


class ToyAgent:
    """A folder-less backbone behind the agent contract: a linear policy on the state vector, and an update
    that fits a linear model of the reward (enough to show the loop, replay, evaluation and checkpoint
    drive any agent that fulfils the contract)."""

    def __init__(self, cfg, obs_spec, act_dim, num_embodiments, device):
        (dim,) = obs_spec["state"][0]
        self.cfg, self.device, self.act_dim = cfg, torch.device(device), act_dim
        self.nets = torch.nn.ModuleDict(dict(policy=torch.nn.Linear(dim, act_dim), reward=torch.nn.Linear(dim, 1)))
        self.optim = torch.optim.Adam(self.nets.parameters(), lr=1e-2)
        self.updates, self.precision = 0, "fp32"

    replay_spec = {}

    def policy(self, obs, state, mode):
        s = obs["state"].float()
        if mode == "random":
            action = torch.rand(s.shape[0], self.act_dim) * 2 - 1
        else:
            with torch.no_grad():
                action = torch.tanh(self.nets["policy"](s))
            if mode == "explore":
                action = (action + 0.3 * torch.randn_like(action)).clamp(-1, 1)
        return {"action": action}, state

    def ready(self, replay):
        return replay.ready(self.cfg.train.batch_length)

    def batches(self, replay, start=0, prefetch=2):
        return replay.dataset(self.cfg.train.batch_size, self.cfg.train.batch_length, self.device, prefetch=prefetch)

    def update(self, batch):
        pred = self.nets["reward"](batch["state"].float()).squeeze(-1)
        loss = torch.nn.functional.mse_loss(pred, batch["reward"].float())
        self.optim.zero_grad()
        loss.backward()
        self.optim.step()
        self.updates += 1
        return {"toy_reward_loss": loss.detach()}

    def transfer_modules(self):
        return []

    def load_pretrained(self, snapshot_state):
        return []

    def state_dict(self):
        return dict(nets=self.nets.state_dict(), optim=self.optim.state_dict(), updates=self.updates)

    def load_state_dict(self, sd):
        self.nets.load_state_dict(sd["nets"])
        self.optim.load_state_dict(sd["optim"])
        self.updates = sd["updates"]

    def features(self, batch):
        return batch["state"].float()


@pytest.fixture
def toy_backbone():
    from dreamer_peac.backbones import registry

    row = registry.register(registry.Backbone(
        "toy", agent=ToyAgent, methods=lambda: {"toy": ToyMethod}, obs=("state",),
        summary="a test's linear agent"))
    yield row
    registry.unregister("toy")


def test_a_toy_backbone_trains_through_the_cli(tmp_path, toy_backbone):
    from dreamer_peac.backbones import contract, registry
    from dreamer_peac.cli import main
    from dreamer_peac.config import ConfigError, load_config

    assert "toy" in registry.names() and registry.backbones_of("toy") == ["toy"]
    assert isinstance(ToyAgent(load_config(["backbone=toy", "model.obs=state"]), {"state": ((3,), np.float32)},
                               2, 1, "cpu"), contract.Agent)
    with pytest.raises(ConfigError, match="backbone=toy learns from model.obs=state"):
        load_config(["backbone=toy"])                      # model.obs=pixels by default
    run = tmp_path / "toy"
    words = ["train", "backbone=toy", "method=toy", "model.obs=state", "env.suite=walker_mass", "task=walk",
             "env.episode_frames=40", "train.frames=240", "train.seed_frames=80", "train.train_every=8",
             "train.batch_size=4", "train.batch_length=8", "train.eval_every=120", "train.eval_episodes=1",
             "train.log_every=40", "logger.progress=false", "logger.tensorboard=false", f"run_dir={run}"]
    assert main(words) == 0
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    assert any("toy_reward_loss" in m for m in metrics)
    rows = [json.loads(line) for line in (run / "eval.jsonl").read_text().splitlines() if line.strip()]
    assert {r["backbone"] for r in rows} == {"toy"} and sorted({r["frame"] for r in rows}) == [120, 240]
    assert list((run / "checkpoints").glob("ckpt_*.pt"))
    # an unsupported pair is refused before a run folder exists, naming where the method runs
    other = tmp_path / "other"
    assert main(["train", "backbone=toy", "method=peac", "model.obs=state", f"run_dir={other}"]) == 2
    assert not other.exists()
    with pytest.raises(ValueError, match="runs on backbone=dreamer"):
        registry.check_method("toy", "peac_lbs")


def test_toy_backbone_is_gone_after_unregister():
    from dreamer_peac.backbones import registry
    from dreamer_peac.config import ConfigError, load_config

    assert "toy" not in registry.names()
    with pytest.raises(ConfigError, match="backbone='toy' is not one of"):
        load_config(["backbone=toy"])


# ---- files written before the move -----------------------------------------------------------------
DATA = ROOT / "tests" / "data"


def test_old_snapshot_and_checkpoint_still_load(tmp_path):
    """tests/data/ddpg_peac_*_v2.pt were written by the code before backbones/ existed (a tiny DDPG-PEAC
    pre-training on walker_mass, 480 frames); the eval actions on fixed inputs were recorded then."""
    from dreamer_peac.backbones.registry import make_agent
    from dreamer_peac.checkpoint import Checkpointer, load_snapshot
    from dreamer_peac.config import config_from_dict

    ref = json.loads((DATA / "ddpg_peac_v2_actions.json").read_text())
    obs = torch.tensor(ref["obs"])
    for key in ("snapshot", "checkpoint"):
        if key == "snapshot":
            data = load_snapshot(DATA / "ddpg_peac_snapshot_v2.pt")
        else:
            (tmp_path / "checkpoints").mkdir()   # resume's reader, on a run folder holding the old checkpoint
            shutil.copy(DATA / "ddpg_peac_ckpt_v2.pt", tmp_path / "checkpoints" / "ckpt_000000000480.pt")
            data = Checkpointer(tmp_path).load_latest()
            assert data["checkpoint_step"] == 480
        cfg = config_from_dict(data["config"])
        assert (cfg.backbone, cfg.method.name) == ("ddpg", "peac")
        agent = make_agent(cfg, {"state": ((24,), np.float32)}, 6, 5, "cpu")
        agent.load_state_dict(data["agent"])
        assert agent.updates == ref[f"{key}_updates"]
        out, _ = agent.policy({"state": obs, "is_first": torch.ones(4, dtype=torch.bool),
                               "embodiment_id": torch.zeros(4, dtype=torch.long)}, None, "eval")
        torch.testing.assert_close(out["action"], torch.tensor(ref[f"{key}_eval_action"]), rtol=0, atol=1e-6)


def test_old_snapshot_fine_tunes_through_the_cli(tmp_path):
    from dreamer_peac.cli import main

    ft = tmp_path / "ft"
    assert main(["finetune", f"snapshot={DATA / 'ddpg_peac_snapshot_v2.pt'}", "task=walk", "train.frames=240",
                 "train.eval_every=240", "train.eval_episodes=1", "logger.progress=false",
                 "logger.tensorboard=false", f"run_dir={ft}"]) == 0
    assert "copied actor, critic.trunk" in (ft / "run.log").read_text()
