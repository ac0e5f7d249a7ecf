"""Parity of the PPO backbone's update with the reference's rsl_rl fork (benchmarks/parity_ppo.py), where a
clone is at hand.

The parity tests are skipped unless PARKOUR_DIR points to a checkout of github:ZiwenZhuang/parkour or an
export of its rsl_rl/ folder:
    git clone https://github.com/ZiwenZhuang/parkour && git -C parkour archive 96317ac rsl_rl | tar -x -C DIR
    PARKOUR_DIR=DIR .venv/bin/python -m pytest -q tests/test_parity_ppo.py
Tiny size (16 envs x 8 steps, widths [32, 32]), fp32 on CPU, one thread. The harness's own logic (the
comparison, the table, the clear errors) is tested without it.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
if str(REPO / "benchmarks") not in sys.path:
    sys.path.insert(0, str(REPO / "benchmarks"))

import parity_ppo as P  # noqa: E402

PARKOUR = os.environ.get("PARKOUR_DIR", "")


def _have(path: str) -> bool:
    try:
        return bool(path) and P.fork_root(path) is not None
    except FileNotFoundError:
        return False


needs_fork = pytest.mark.skipif(not _have(PARKOUR), reason="set PARKOUR_DIR to a checkout of "
                                "github:ZiwenZhuang/parkour or an export of its rsl_rl/ folder")

GROUPS = ["rollout/value", "rollout/log_prob", "rollout/mu", "rollout/sigma", "gae", "perm", "loss/surrogate_loss",
          "loss/value_loss", "loss/entropy", "lr/step lr", "mean loss", "param", "adam exp_avg", "adam exp_avg_sq",
          "lr after update"]
PARAMS = ["std"] + [f"{net}.{i}.{k}" for net in ("actor", "critic") for i in (0, 2, 4) for k in ("weight", "bias")]


@pytest.fixture(scope="module")
def ns():
    return P.load_fork(PARKOUR)


def _rows(ns, schedule, perturb=None):
    with P.deterministic(1):
        return P.run(ns, P.SIZES["tiny"], schedule, "cpu", 0, perturb)


@needs_fork
def test_fork_files_are_those_of_96317ac(ns):
    assert all(ns[2].values()), ns[2]


@needs_fork
@pytest.mark.parametrize("schedule", ["fixed", "adaptive"])
def test_one_update_matches_the_fork(ns, schedule):
    rows = _rows(ns, schedule)
    names = {r.quantity for r in rows}
    assert {f"param/{p}" for p in PARAMS} <= names                      # every parameter compared
    assert sum(n.startswith("loss/surrogate_loss/mb") for n in names) == 20   # 5 epochs x 4 mini-batches
    got = {g.quantity for g in P.group(rows)}
    assert set(GROUPS) <= got, set(GROUPS) - got
    if schedule == "adaptive":
        assert sum(n.startswith("kl/") for n in names) == 20
    worst = max(rows, key=lambda r: r.max_rel)
    assert worst.max_rel <= P.TOL, P.table([worst])


@needs_fork
def test_a_moved_weight_is_caught(ns):
    rows = _rows(ns, "fixed", perturb="weight")
    failed = {r.quantity for r in rows if not r.ok}
    assert "param/actor.0.weight" in failed
    assert any(n.startswith("rollout/mu/") for n in failed) and any(n.startswith("loss/") for n in failed)


@needs_fork
def test_a_different_clip_is_caught(ns):
    # the adaptive lr (1e-3) moves the ratios past 1 +- 0.1 within the update, so the clip bites
    rows = _rows(ns, "adaptive", perturb="clip")
    failed = {r.quantity for r in rows if not r.ok}
    assert any(n.startswith("loss/surrogate_loss/") for n in failed)
    assert any(n.startswith("param/") for n in failed)
    # the rollout and GAE do not read the clip: they still match
    assert not any(n.startswith(("rollout/", "gae/")) for n in failed)


# ------------------------------------------------------------------------------------------------ no clone needed
def test_compare_relative_to_the_forks_largest_entry():
    r = P.compare("x", [1.0, 2.0 - 3.9e-5, 4.0], [1.0, 2.0, 4.0])
    assert r.max_abs == pytest.approx(3.9e-5, rel=1e-6) and r.max_rel == pytest.approx(0.975e-5, rel=1e-6) and r.ok
    assert not P.compare("x", [1.0, 2.0, 4.0 + 8e-5], [1.0, 2.0, 4.0]).ok
    assert not P.compare("x", [1.0, 2.0], [1.0, 2.0, 3.0]).ok                   # shapes differ
    assert not P.compare("x", [float("nan")], [1.0]).ok
    assert P.compare("x", [0.0], [0.0]).ok


def test_group_names_the_worst_member():
    rows = [P.Row("param/a", 1e-7, 1e-7), P.Row("param/b", 1e-3, 2e-3), P.Row("gae/returns", 0.0, 0.0)]
    g = {r.quantity: r for r in P.group(rows)}
    assert g["param"].max_rel == 2e-3 and "worst b" in g["param"].note and not g["param"].ok
    assert "FAIL" in P.table(P.group(rows))


def test_missing_clone_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="rsl_rl/rsl_rl/algorithms/ppo.py"):
        P.fork_root(str(tmp_path))
    env = os.environ.pop("PARKOUR_DIR", None)
    try:
        assert P.main(["--size", "tiny"]) == 2
    finally:
        if env is not None:
            os.environ["PARKOUR_DIR"] = env
    assert "PARKOUR_DIR" in capsys.readouterr().err
