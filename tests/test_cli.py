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


# ---- protocol: the snapshot at the budget, the unseen-arm fine-tuning, the paper's seed counts -------------
def test_protocol_budget_snapshot_is_the_snapshot_frame_of_the_budget(tmp_path):
    from dreamer_peac.config import ConfigError, save_config
    from dreamer_peac.protocol import budget_frame, budget_snapshot, check_budget

    assert budget_frame(load_config([])) == 2_000_000          # the official snapshot_ts of 2,000,010 frames
    pre = tmp_path / "pre"
    (pre / "snapshots").mkdir(parents=True)
    save_config(load_config(["phase=pretrain", "train.frames=210", "train.snapshot_frames=[100,200]"]),
                pre / "config.yaml")
    for f in (100, 200, 210):
        (pre / "snapshots" / f"{f}.pt").write_bytes(b"")
    assert budget_snapshot(pre) == pre / "snapshots" / "200.pt"   # not the latest, 210
    (pre / "snapshots" / "200.pt").unlink()
    with pytest.raises(ConfigError, match=r"200\.pt is missing.*budget \(200 frames"):
        budget_snapshot(pre)
    # no snapshot frame listed: the final snapshot
    save_config(load_config(["phase=pretrain", "train.frames=210", "train.snapshot_frames=[]"]), pre / "config.yaml")
    assert budget_snapshot(pre) == pre / "snapshots" / "210.pt"
    # a budget that leaves more than an episode of pre-training out is refused before anything runs
    with pytest.raises(ConfigError, match="add 150000 to train.snapshot_frames"):
        check_budget(load_config(["train.frames=150000"]))


def test_protocol_finetunes_from_the_snapshot_at_the_budget(tmp_path):
    """A tiny grid: pre-training runs to 220 frames with snapshots at 100 and 200; both the budget (200) and
    the final snapshot (220) exist, and fine-tuning starts from the 200 one (the latest was used before)."""
    from dreamer_peac.protocol import run_protocol

    tiny = ["method=peac", "preset=small", "model.obs=state", "env.suite=walker_mass", "env.episode_frames=40",
            "train.batch_size=4", "train.batch_length=8", "train.seed_frames=80", "train.train_every=40",
            "train.log_every=80", "train.replay_capacity=10000", "model.horizon=3", "logger.tensorboard=false",
            "logger.progress=false", "train.frames=220", "train.snapshot_frames=[100,200]"]
    ft = ["train.frames=80", "train.seed_frames=80", "train.eval_every=80", "train.eval_episodes=1",
          "env.eval_embodiments=0"]
    dirs = run_protocol(tiny, seeds=[0], tasks=["stand"], root=str(tmp_path), finetune_overrides=ft)
    pre = tmp_path / "peac-walker_mass" / "s0" / "pretrain"
    assert sorted(int(p.stem) for p in (pre / "snapshots").glob("*.pt")) == [100, 200, 220]
    assert [d.name for d in dirs] == ["finetune-stand"]
    assert f"fine-tuning from {pre / 'snapshots' / '200.pt'} (frame 200)" in (dirs[0] / "run.log").read_text()


def test_protocol_fine_tunes_on_jaco_alone_by_default_on_robosuite(tmp_path, capsys):
    from dreamer_peac.config import ConfigError
    from dreamer_peac.protocol import plan_protocol

    base = ["backbone=drq", "method=peac", "env.suite=robosuite_lift"]
    stages = plan_protocol(base, [0], root=str(tmp_path))
    assert [s.name for s in stages] == ["drq-peac-robosuite_lift/s0/pretrain", "drq-peac-robosuite_lift/s0/finetune-lift",
                                        "drq-peac-robosuite_lift/s0/finetune-lift-on-jaco"]
    three, jaco = stages[1], stages[2]
    assert jaco.after == three.after == stages[0].run_dir and jaco.on == "jaco" and three.on == ""
    assert jaco.words[-1] == "env.embodiments=unseen" and "env.eval_embodiments=unseen" in jaco.words
    assert not any(w.startswith("env.embodiments=") for w in three.words)
    # the same budget: the fine-tuning words are the same but for the embodiments
    ft = ["train.frames=5000"]
    stages = plan_protocol(base, [0], root=str(tmp_path), finetune_overrides=ft)
    assert "train.frames=5000" in stages[1].words and "train.frames=5000" in stages[2].words
    # the zero-shot evaluation alone: no Jaco stage
    assert len(plan_protocol(base, [0], root=str(tmp_path), unseen="zero_shot")) == 2
    # DMC: the paper evaluates the unseen embodiments zero-shot; unseen=finetune adds the stage there too
    dmc = ["method=peac", "env.suite=walker_mass"]
    assert len(plan_protocol(dmc, [0], tasks=["stand"], root=str(tmp_path))) == 2
    extra = plan_protocol(dmc, [0], tasks=["stand"], root=str(tmp_path), unseen="finetune")[-1]
    assert extra.run_dir.name == "finetune-stand-on-unseen"
    with pytest.raises(ConfigError, match="no unseen embodiments"):
        plan_protocol(["method=peac", "env.suite=a1_disabled"], [0], root=str(tmp_path), unseen="finetune")
    root = tmp_path / "grid"
    assert main(["protocol", *base, "seeds=0", "unseen=sometimes", "--root", str(root)]) == 2
    assert "unseen='sometimes'" in capsys.readouterr().err and not root.exists()


def test_protocol_seeds_default_to_the_papers_count(tmp_path, capsys):
    from dreamer_peac.protocol import plan_protocol

    def seeds(*words):
        return sorted({s.seed for s in plan_protocol(list(words), None, tasks=None, root=str(tmp_path))})

    assert seeds("backbone=ddpg", "method=peac", "env.suite=walker_mass") == list(range(10))   # state-based DMC
    assert seeds("method=peac_lbs", "env.suite=quadruped_damping") == [0, 1, 2]                 # image-based DMC
    assert seeds("backbone=drq", "method=peac", "env.suite=robosuite_door") == [0, 1, 2]        # Robosuite
    assert seeds("method=peac_lbs", "env.suite=walker_cheetah") == [0]                          # no count given
    assert sorted({s.seed for s in plan_protocol(["method=peac"], [4, 7], root=str(tmp_path))}) == [4, 7]
    # the sweep reads the same default per backbone and suite
    assert main(["sweep", "methods=peac", "suites=walker_mass", "backbones=ddpg,dreamer", "tasks=stand",
                 "--dry-run", "--root", str(tmp_path / "sweep")]) == 0
    out = capsys.readouterr().out
    assert "ddpg-peac-walker_mass/s9/pretrain" in out and "ddpg-peac-walker_mass/s10/" not in out
    assert "  peac-walker_mass/s2/pretrain" in out and " peac-walker_mass/s3/" not in out
