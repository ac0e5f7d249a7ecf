"""Input the fine-tuning hand-over or a suite cannot take is refused with one line, exit status 2, before any
run folder exists: a snapshot fine-tuned on another backbone, an override that changes the shape of a copied
module, and a (backbone, suite) pair whose observations do not meet.

The snapshots are real: a tiny agent of each backbone, built as the trainer builds it (its first env gives
the sizes), saved by the checkpoint code as pre-training saves a snapshot.
"""
import numpy as np
import pytest
import torch

import envs
from dreamer_peac.backbones import registry
from dreamer_peac.backbones.registry import BACKBONES, OBSERVATIONS, make_agent
from dreamer_peac.checkpoint import Checkpointer
from dreamer_peac.cli import main
from dreamer_peac.config import ConfigError, load_config, to_dict
from dreamer_peac.phases import PHASE_DEFAULTS, finetune_base
from dreamer_peac.rundir import check_run
from dreamer_peac.trainer import env_factory, observation_spec, suite_signature

SIZE = {"dreamer": ["preset=small"], "ddpg": ["preset=cpu"], "drq": ["preset=tiny"], "ppo": ["preset=tiny"]}
# the suite and fine-tuning task of each backbone's snapshot: PPO steps batched A1 envs only
SUITE = {"dreamer": "walker_mass", "ddpg": "walker_mass", "drq": "walker_mass", "ppo": "a1_disabled"}
TASK = {"dreamer": "stand", "ddpg": "stand", "drq": "stand", "ppo": "run"}
# one override per backbone that changes a copied module's shape: (override, key, snapshot value, new value)
SHAPE = {"dreamer": ("model.rssm.deter=32", "model.rssm.deter", 64, 32),
         "ddpg": ("ddpg.hidden=512", "ddpg.hidden", 256, 512),
         "drq": ("drq.feature_dim=24", "drq.feature_dim", 16, 24),
         "ppo": ("ppo.actor_hidden=[48,32]", "ppo.actor_hidden", [32, 32], [48, 32])}


def first_env_spec(cfg, reward_free):
    suite = envs.get_suite(cfg.env.suite)
    if cfg.phase == "pretrain" and cfg.env.task not in suite.tasks:
        cfg.env.task = suite.pretrain_task          # as trainer.Run does
    env = env_factory(cfg, reward_free)(suite.resolve_ids(cfg.env.embodiments)[0])
    try:
        return observation_spec(env, cfg), int(env.action_space.shape[0])
    finally:
        env.close()


def build_agent(cfg, device="cpu"):
    row = registry.get(cfg.backbone)
    # a backbone that brings its own batched env gives its sizes without building one (trainer.OnPolicyRun)
    obs_spec, act_dim = row.env_spec(cfg) if row.env_spec else first_env_spec(cfg, cfg.phase == "pretrain")
    return make_agent(cfg, obs_spec, act_dim, envs.get_suite(cfg.env.suite).num_train, torch.device(device))


@pytest.fixture(scope="module")
def snapshots(tmp_path_factory):
    """backbone -> a PEAC snapshot of that backbone on walker_mass (width 256 on DDPG, as in the issue)."""
    out = {}
    for backbone in BACKBONES:
        cfg = load_config([*PHASE_DEFAULTS["pretrain"], f"backbone={backbone}", *SIZE[backbone], "method=peac",
                           f"env.suite={SUITE[backbone]}"])
        torch.manual_seed(0)
        agent = build_agent(cfg)
        pre = tmp_path_factory.mktemp(f"pre-{backbone}")
        Checkpointer(pre).save_snapshot(dict(agent=agent.state_dict(), config=to_dict(cfg), frame=0,
                                             suite=suite_signature(envs.get_suite(SUITE[backbone]))), 0)
        out[backbone] = pre / "snapshots" / "0"
    return out


def refused(tmp_path, capsys, words):
    """Run the command; -> its one-line error. Asserts exit 2 and that nothing was written."""
    before = sorted(tmp_path.iterdir())
    run = tmp_path / "run"
    assert main([*words, f"run_dir={run}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dreamer-peac: error: ") and "\n" not in err, err
    assert not run.exists(), "the run folder was made before the error"
    assert sorted(tmp_path.iterdir()) == before
    return err


@pytest.mark.parametrize("theirs", BACKBONES)
@pytest.mark.parametrize("ours", BACKBONES)
def test_snapshot_backbone_against_requested_backbone(tmp_path, capsys, snapshots, theirs, ours):
    words = ["finetune", f"snapshot={snapshots[theirs]}", f"backbone={ours}", f"task={TASK[theirs]}"]
    if ours != theirs:
        err = refused(tmp_path, capsys, words)
        assert f"backbone={theirs}" in err and f"backbone={ours}" in err
        return
    # the snapshot's own backbone, given or left out (then taken from the snapshot), passes every check
    for given in ([f"backbone={ours}"], []):
        base, overrides = finetune_base([f"snapshot={snapshots[theirs]}", f"env.task={TASK[theirs]}", *given],
                                        resuming=False)
        assert base.backbone == theirs
        cfg = load_config(PHASE_DEFAULTS["finetune"] + overrides, base=base)
        assert cfg.backbone == theirs
    # and the real hand-over agrees: the agent of that config loads every copied module
    snap = torch.load(str(snapshots[theirs]) + ".pt", weights_only=True)
    assert build_agent(cfg).load_pretrained(snap["agent"])


@pytest.mark.parametrize("backbone", BACKBONES)
def test_shape_changing_override_is_refused_with_the_key(tmp_path, capsys, snapshots, backbone):
    override, key, old, new = SHAPE[backbone]
    err = refused(tmp_path, capsys, ["finetune", f"snapshot={snapshots[backbone]}", f"task={TASK[backbone]}",
                                     override])
    assert f"{key}: {old!r} -> {new!r}" in err
    # the check is right: the real hand-over into that config's agent fails
    base, overrides = finetune_base([f"snapshot={snapshots[backbone]}", f"env.task={TASK[backbone]}"],
                                    resuming=False)
    cfg = load_config(PHASE_DEFAULTS["finetune"] + overrides + [override], base=base)
    snap = torch.load(str(snapshots[backbone]) + ".pt", weights_only=True)
    with pytest.raises(RuntimeError, match="size mismatch"):
        build_agent(cfg).load_pretrained(snap["agent"])


def test_a_shape_key_that_leaves_the_copied_modules_alone_is_not_refused(snapshots):
    """ddpg.nstep is a shape key on resume (the replay layout), but no copied tensor depends on it."""
    base, _ = finetune_base([f"snapshot={snapshots['ddpg']}", "env.task=stand", "ddpg.nstep=1"], resuming=False)
    assert base.ddpg.nstep == 3


def test_report_of_an_empty_folder_warns_and_exits_1(tmp_path):
    (tmp_path / "runs").mkdir()
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "out"), "--reps", "10"]) == 1


# ---- every backbone x every suite ----------------------------------------------------------------------
RUNS_ROBOSUITE = {"robosuite": {"dreamer", "drq"}}
ONLY_KINDS = {"ppo": {"a1"}}     # PPO steps batched A1 envs only (backbones/ppo/vec_env.py)


def needs_suite_packages(kind):
    """Skip where the suite's optional packages are absent (the robosuite and a1 extras)."""
    if kind == "robosuite":
        pytest.importorskip("robosuite")
    if kind == "a1":
        from envs.a1 import assets_available
        if not assets_available():
            pytest.skip("A1 assets missing: pip install 'pybullet==3.2.7'")


def expected_to_run(backbone, kind):
    return backbone in RUNS_ROBOSUITE.get(kind, set(BACKBONES)) and kind in ONLY_KINDS.get(backbone, {kind})


@pytest.mark.parametrize("suite", list(envs.SUITES))
@pytest.mark.parametrize("backbone", BACKBONES)
def test_every_backbone_suite_pair_builds_its_first_env_or_is_refused(tmp_path, capsys, backbone, suite):
    words = [f"backbone={backbone}", *SIZE[backbone], "method=peac", f"env.suite={suite}"]
    spec = envs.get_suite(suite)
    expect_ok = expected_to_run(backbone, spec.kind)
    if expect_ok:
        needs_suite_packages(spec.kind)
    try:
        cfg = load_config(PHASE_DEFAULTS["pretrain"] + words)
        check_run(cfg)
    except ConfigError:
        assert not expect_ok, f"backbone={backbone} was refused on {suite}"
        err = refused(tmp_path, capsys, ["pretrain", *words])
        assert f"backbone={backbone}" in err, err
        if spec.kind in RUNS_ROBOSUITE and backbone not in ONLY_KINDS:
            # the message names the backbones that do run the suite (PPO's names the suites it runs instead)
            assert all(f"backbone={b}" in err for b in sorted(RUNS_ROBOSUITE[spec.kind])), err
        return
    assert expect_ok, f"backbone={backbone} on {suite} ({spec.kind}) should be refused up front"
    row = registry.get(backbone)
    obs_spec, act_dim = row.env_spec(cfg) if row.env_spec else first_env_spec(cfg, reward_free=True)
    key = "state" if cfg.model.obs == "state" else "image"
    assert list(obs_spec) == [key] and act_dim == spec.action_dim
    with torch.device("meta"):   # and the agent takes that observation
        make_agent(cfg, obs_spec, act_dim, spec.num_train, torch.device("meta"))


def test_dreamer_from_states_on_robosuite_is_refused(tmp_path, capsys):
    err = refused(tmp_path, capsys, ["pretrain", "preset=small", "model.obs=state", "suite=robosuite_lift"])
    assert "model.obs=state" in err and "backbone=drq" in err and "backbone=dreamer (model.obs=pixels)" in err


@pytest.mark.parametrize("backbone", BACKBONES)
def test_every_method_builds_on_the_meta_device(backbone):
    """The hand-over check builds the fine-tuning agent on the meta device: every method of every backbone
    must build there (the same sizes as on the CPU)."""
    from dreamer_peac.backbones.registry import methods_of

    obs = OBSERVATIONS[backbone][0]
    for name in sorted(methods_of(backbone)):
        cfg = load_config(PHASE_DEFAULTS["finetune"] + [f"backbone={backbone}", *SIZE[backbone], f"method={name}",
                                                        "snapshot=x", f"model.obs={obs}"])
        spec = ({"state": ((24,), np.dtype(np.float32))} if obs == "state"
                else {"image": ((3, cfg.env.image_size, cfg.env.image_size), np.dtype(np.uint8))})
        with torch.device("meta"):
            meta = make_agent(cfg, spec, 6, 5, torch.device("meta"))
        cpu = make_agent(cfg, spec, 6, 5, torch.device("cpu"))
        for m in meta.transfer_modules():
            a = {k: tuple(v.shape) for k, v in meta.nets.get_submodule(m).state_dict().items()}
            b = {k: tuple(v.shape) for k, v in cpu.nets.get_submodule(m).state_dict().items()}
            assert a == b, (backbone, name, m)
