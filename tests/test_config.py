"""Config: presets, dotted overrides, errors that name the key, resume rules."""
import pytest

from dreamer_peac.config import (Config, ConfigError, config_from_dict, diff_keys, is_shape_key, load_config,
                                 load_saved_config, save_config, to_dict)
from dreamer_peac.cli import expand_aliases


def test_defaults_are_the_papers():
    cfg = load_config([])
    assert cfg.model.rssm.deter == 200 and cfg.model.rssm.stoch == 32 and cfg.model.rssm.classes == 32
    assert cfg.model.kl_balance == 0.8 and cfg.model.kl_free == 1.0
    assert cfg.model.horizon == 15 and cfg.model.lam == 0.95
    assert cfg.model.wm_lr == 3e-4 and cfg.model.actor_lr == 8e-5 and cfg.model.opt_eps == 1e-5
    assert cfg.train.batch_size == 50 and cfg.train.batch_length == 50 and cfg.train.seed_frames == 4000
    assert cfg.train.train_every == 10


def test_preset_method_and_override_layering():
    cfg = load_config(["preset=small", "method=peac_diayn", "model.rssm.deter=100"])
    assert cfg.preset == "small"
    assert cfg.model.rssm.deter == 100          # explicit override beats the preset
    assert cfg.model.rssm.stoch == 8            # from the preset
    assert cfg.method.name == "peac_diayn" and cfg.method.actor_ent == 0.1  # method preset file


@pytest.mark.parametrize("override, needle", [
    (["model.rssm.foo=1"], "model.rssm.foo"),
    (["model.rssm.deter=abc"], "model.rssm.deter"),
    (["train.nonsense=3"], "train.nonsense"),
    (["phase=bogus"], "phase"),
    (["method=nope"], "nope"),
    (["preset=huge"], "huge"),
    (["novalue"], "novalue"),
])
def test_bad_overrides_name_the_key(override, needle):
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        load_config(override)


def test_finetune_requires_snapshot():
    with pytest.raises(ConfigError, match="snapshot"):
        load_config(["phase=finetune"])


def test_saved_config_round_trip(tmp_path):
    cfg = load_config(["preset=small", "seed=3", "env.suite=quadruped_mass"])
    save_config(cfg, tmp_path / "config.yaml")
    back = load_saved_config(tmp_path / "config.yaml")
    assert to_dict(back) == to_dict(cfg)
    assert to_dict(config_from_dict(to_dict(cfg))) == to_dict(cfg)
    # a saved file with an unknown key is an error too
    (tmp_path / "bad.yaml").write_text("model:\n  bogus: 1\n")
    with pytest.raises(ConfigError, match="bogus"):
        load_saved_config(tmp_path / "bad.yaml")


def test_resume_layering_and_shape_keys():
    old = load_config(["preset=small"])
    new = load_config(["train.frames=5000", "model.rssm.deter=32"], base=old)
    changed = diff_keys(old, new)
    assert set(changed) == {"train.frames", "model.rssm.deter"}
    assert is_shape_key("model.rssm.deter") and not is_shape_key("train.frames")
    assert new.model.rssm.stoch == old.model.rssm.stoch  # the base's preset values stay


def test_aliases():
    assert expand_aliases(["suite=walker_mass", "task=walk", "frames=10", "model.horizon=3"]) == [
        "env.suite=walker_mass", "env.task=walk", "train.frames=10", "model.horizon=3"]


def test_a_plain_install_ships_the_presets(tmp_path):
    """A non-editable install (a wheel) finds configs/ inside the package, without the source tree."""
    pytest.importorskip("pandas")   # its check imports dreamer_peac.analysis (the analysis extra)
    import os
    import shutil
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    src = tmp_path / "src"  # a copy, so that the build leaves nothing in the checkout
    src.mkdir()
    for name in ("setup.py", "setup.cfg", "pyproject.toml", "README.md"):
        shutil.copy(repo / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("configs", "dreamer_peac", "envs"):
        shutil.copytree(repo / name, src / name, ignore=ignore)
    out = tmp_path / "dist"
    subprocess.run([sys.executable, "-c", f"from setuptools import build_meta as b; b.build_wheel({str(out)!r})"],
                   cwd=src, check=True, capture_output=True)
    wheel = next(out.glob("*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in (repo / "configs").rglob("*.yaml"):
        assert f"dreamer_peac/configs/{path.relative_to(repo / 'configs')}" in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import dreamer_peac.config as c; from pathlib import Path; "
            f"assert Path(c.CONFIG_DIR) == Path({str(site)!r}) / 'dreamer_peac' / 'configs', c.CONFIG_DIR; "
            "from dreamer_peac.analysis.experts import DEFAULT_EXPERTS as e; assert e.is_file() and "
            "Path(c.CONFIG_DIR) in e.parents, e; "
            "cfg = c.load_config(['preset=small', 'method=peac_diayn']); print(cfg.model.rssm.stoch, cfg.method.actor_ent)")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(site)})
    assert res.returncode == 0, res.stderr
    small = load_config(["preset=small", "method=peac_diayn"])
    assert res.stdout.split() == [str(small.model.rssm.stoch), str(small.method.actor_ent)]


def test_a_stored_config_with_a_removed_key_still_loads_with_a_warning():
    """Snapshots from an older version may hold keys this version dropped (e.g. method.lstsq_rows)."""
    import warnings
    from dreamer_peac.config import config_from_dict, to_dict, load_config
    data = to_dict(load_config(["preset=small"]))
    data["method"]["lstsq_rows"] = 4096
    data["gone_section"] = {"x": 1}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cfg = config_from_dict(data)
    assert cfg.model.rssm.deter == 64
    assert any("method.lstsq_rows" in str(w.message) and "gone_section" in str(w.message) for w in caught)
    with pytest.raises(ConfigError):      # user input: an unknown key stays an error
        load_config(["method.lstsq_rows=4096"])
