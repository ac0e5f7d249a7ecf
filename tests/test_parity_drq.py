"""Parity of the DrQ backbone with RL-ViGen's algos/drq.py (benchmarks/parity_drq.py), where an export is at hand.

The parity tests are skipped unless RLVIGEN_DIR points to an RL-ViGen checkout or an export holding
algos/drq.py and utils.py:
    git clone https://github.com/gemcollector/RL-ViGen && git -C RL-ViGen archive HEAD algos utils.py | tar -x -C DIR
    RLVIGEN_DIR=DIR .venv/bin/python -m pytest -q tests/test_parity_drq.py
Small size (width 64, batch 16), fp32 on CPU, one thread. The tolerance logic of the table is tested without it.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
if str(REPO / "benchmarks") not in sys.path:
    sys.path.insert(0, str(REPO / "benchmarks"))

import parity_drq as P  # noqa: E402

OFFICIAL = os.environ.get("RLVIGEN_DIR", "")
HAVE = bool(OFFICIAL) and (Path(OFFICIAL) / "algos" / "drq.py").exists() and (Path(OFFICIAL) / "utils.py").exists()
needs_rlvigen = pytest.mark.skipif(not HAVE, reason="set RLVIGEN_DIR to an RL-ViGen checkout or an export of "
                                                    "`algos utils.py` (github.com/gemcollector/RL-ViGen)")

MODULES = ["encoder", "actor", "critic.trunk", "critic.q1", "critic.q2", "log_alpha"]
REQUIRED = (["aug/obs grid_sample, rounded", "aug/next_obs grid_sample, rounded"]
            + [f"loss/{m}" for m, _ in P.LOSSES]
            + [f"grad/{m}" for m in MODULES]
            + [f"{k}/{m}" for k in ("param", "replay")
               for m in MODULES + ["critic_target.trunk", "critic_target.q1", "critic_target.q2"]])


@pytest.fixture(scope="module")
def ns():
    return P.load_rlvigen(OFFICIAL)


def _rows(ns, updates=1, **kw):
    with P.deterministic_cpu(1):
        return P.run_section(ns, "stepwise", P.SIZES["small"], updates, 0, False, **kw)


@needs_rlvigen
def test_matches_rlvigen(ns):
    rows = _rows(ns, updates=3)
    for k in (1, 2, 3):
        got = {r.quantity for r in rows if r.update == k}
        missing = [q for q in REQUIRED if q not in got]
        assert not missing, f"update {k}: rows missing {missing}"
    bad = [(r.update, r.quantity, r.rel_err) for r in rows if r.counted and not r.ok]
    assert not bad, f"counted rows above {P.TOL}: {bad}"
    # the rounded grid_sample reads exactly our crop's pixels
    assert all(r.abs_err == 0 for r in rows if r.quantity.endswith("grid_sample, rounded"))


@needs_rlvigen
@pytest.mark.parametrize("perturb,extra,row", [
    (("critic.q1.0.weight", 1e-3), (), "grad/critic.q1"),        # one weight of ours moved after the copy
    (None, ("ddpg.critic_tau=0.02",), "replay/critic_target.q1"),  # Polyak rate
    (None, ("drq.log_std_min=-5",), "loss/actor_logprob"),       # log_std bounds
])
def test_catches_a_deviation(ns, perturb, extra, row):
    """The harness must FAIL when our side deviates (the change applies to ours only)."""
    rows = _rows(ns, perturb=perturb, our_extra=extra)
    errs = {r.quantity: r for r in rows}
    assert errs[row].rel_err > 1e-4 and errs[row].counted, (row, errs[row])
    assert P.print_table(rows) > P.TOL


@needs_rlvigen
def test_loader_leaves_no_top_level_names(ns):
    names = ("utils", "rlvigen_drq") + P.PLACEHOLDERS
    before = {n: sys.modules.get(n) for n in names}
    P.load_rlvigen(OFFICIAL)
    assert {n: sys.modules.get(n) for n in names} == before
    assert Path(ns.drq.__file__).resolve() == (Path(OFFICIAL) / "algos" / "drq.py").resolve()


def test_tolerance_check():
    """Without RL-ViGen: a counted row above 1e-5 fails and sets the maximum; an info row does not count."""
    ok = P.Row("stepwise", 1, "grad/actor", 1e-7, 9e-6)
    bad = P.Row("stepwise", 1, "param/critic.q1", 1e-3, 2e-5)
    info = P.Row("stepwise", 1, "aug/obs grid_sample", 3e-3, 1.0, note=P.NOTE_GRID)
    assert ok.ok and ok.counted and not bad.ok and bad.counted and not info.counted
    assert P.print_table([ok, info]) == 9e-6
    assert P.print_table([ok, bad, info]) == 2e-5
    import torch
    assert P.errors(torch.ones(3), torch.ones(3)) == (0.0, 0.0)
    assert P.errors(torch.ones(3), torch.ones(2))[1] == float("inf")
    a, r = P.errors(torch.tensor([1.0, 2.0]), torch.tensor([1.0, 4.0]))
    assert (a, r) == (2.0, 0.5)
