"""The command line checks its input before it writes anything, and its layers import downwards only.

A fake snapshot (the config and the suite signature, no weights) is enough: every check here runs
before a model is built.
"""
import ast
from pathlib import Path

import pytest

import envs
from dreamer_peac.checkpoint import Checkpointer
from dreamer_peac.cli import main
from dreamer_peac.config import load_config, to_dict
from dreamer_peac.trainer import suite_signature

PKG = Path(__file__).resolve().parents[1] / "dreamer_peac"


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory):
    pre = tmp_path_factory.mktemp("pre")
    cfg = load_config(["phase=pretrain", "preset=small", "method=peac_lbs", "env.suite=walker_mass"])
    state = dict(agent={}, config=to_dict(cfg), frame=100, suite=suite_signature(envs.get_suite("walker_mass")))
    Checkpointer(pre).save_snapshot(state, 100)
    return pre / "snapshots" / "100"        # without .pt, as users type it


@pytest.mark.parametrize("words, needle", [
    (["task=backflip"], "backflip"),                        # a task the suite does not have
    (["task=walk", "suite=quadruped_mass"], "embodiments"),  # another suite's embodiments
    (["task=walk", "suite=nosuch"], "nosuch"),
    (["task=walk", "method=diayn"], "diayn"),               # the snapshot holds peac_lbs modules
    (["task=walk", "env.eval_embodiments=0,99"], "99"),
    (["task=walk", "train.nonsense=1"], "train.nonsense"),
])
def test_finetune_bad_input_leaves_nothing_behind(tmp_path, capsys, snapshot, words, needle):
    run = tmp_path / "ft"
    assert main(["finetune", f"snapshot={snapshot}", *words, f"run_dir={run}"]) == 2
    assert needle in capsys.readouterr().err
    assert not run.exists(), "the run folder was made before the error"
    assert list(tmp_path.iterdir()) == []


def test_finetune_missing_snapshot_lists_the_ones_nearby(tmp_path, capsys, snapshot):
    run = tmp_path / "ft"
    assert main(["finetune", f"snapshot={snapshot.parent / '999'}", "task=walk", f"run_dir={run}"]) == 2
    err = capsys.readouterr().err
    assert "no snapshot file" in err and "100.pt" in err
    assert not run.exists()


def test_pretrain_bad_embodiments_leave_nothing_behind(tmp_path, capsys):
    run = tmp_path / "pre"
    assert main(["pretrain", "preset=small", "embodiments=0,42", f"run_dir={run}"]) == 2
    assert "42" in capsys.readouterr().err and not run.exists()


def test_grid_commands_check_before_compute(tmp_path, capsys):
    root = tmp_path / "grid"
    assert main(["protocol", "method=peac", "seeds=0", "tasks=stand,backflip", "--root", str(root)]) == 2
    assert "backflip" in capsys.readouterr().err
    assert main(["protocol", "method=peac", "seeds=a", "--root", str(root)]) == 2
    assert "seeds=" in capsys.readouterr().err
    assert main(["protocol", "method=peac", "finetune.train.bogus=1", "--root", str(root)]) == 2
    assert "bogus" in capsys.readouterr().err
    assert not root.exists()


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            yield node.module or ""


@pytest.mark.parametrize("module", ["protocol.py", "phases.py", "rundir.py", "sweep.py"])
def test_only_the_cli_imports_the_cli(module):
    assert "cli" not in set(_imports(PKG / module)), f"{module} imports cli.py (move shared code to phases.py)"


def test_protocol_variants_get_their_own_grid_folders(tmp_path):
    from dreamer_peac.protocol import plan_protocol
    base = ["method=peac_lbs", "env.suite=walker_mass"]
    off = plan_protocol(base, [0], tasks=["stand"], root=str(tmp_path))
    sym = plan_protocol(base + ["protocol.variant=symmetric"], [0], tasks=["stand"], root=str(tmp_path))
    assert off[0].run_dir.parent.parent.name == "peac_lbs-walker_mass"
    assert sym[0].run_dir.parent.parent.name == "peac_lbs-walker_mass-symmetric"
