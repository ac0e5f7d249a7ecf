"""Parity of the state-based DDPG backbone with the official code (benchmarks/parity_ddpg.py), where a
checkout is at hand.

Skipped unless CEURL_DMC_STATE points to the DMC_state/ folder of a thu-ml/CEURL checkout (or
CEURL_DMC_IMAGE to its DMC_image/ folder, with DMC_state/ beside it):
    CEURL_DMC_STATE=/path/to/CEURL/DMC_state .venv/bin/python -m pytest -q tests/test_parity_ddpg.py
Small widths (64, batch 32), fp32 on CPU, one thread. The official modules are imported in this process:
benchmarks/harness/ceurl_state.py puts their top-level names `utils` / `agent` in sys.modules only while
importing them.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _official() -> str:
    path = os.environ.get("CEURL_DMC_STATE", "")
    if not path and os.environ.get("CEURL_DMC_IMAGE"):
        path = str(Path(os.environ["CEURL_DMC_IMAGE"]).parent / "DMC_state")
    return path if path and (Path(path) / "agent" / "peac.py").exists() else ""


OFFICIAL = _official()
pytestmark = pytest.mark.skipif(not OFFICIAL, reason="set CEURL_DMC_STATE to a CEURL DMC_state/ checkout "
                                                     "(git clone https://github.com/thu-ml/CEURL)")

if str(REPO / "benchmarks") not in sys.path:
    sys.path.insert(0, str(REPO / "benchmarks"))

REQUIRED = {
    "ddpg": ["loss/critic", "loss/actor", "grad/actor.trunk", "grad/actor.policy", "grad/critic.trunk",
             "grad/critic.q1", "grad/critic.q2", "param_after_update/critic_target.trunk"],
    "peac": ["loss/critic", "loss/actor", "loss/context_ce", "reward/r_ce[per sample]",
             "grad/method.context.gru", "grad/method.context.head", "grad/actor.policy", "grad/critic.q2",
             "param_after_update/method.context.gru", "param_after_update/critic_target.q1"],
    "peac_finetune": ["loss/critic", "loss/actor", "loss/context_ce", "grad/method.context.gru",
                      "param_after_update/actor.trunk"],
}


def _rows(methods, **kw):
    import parity_ddpg as P
    return P.run(OFFICIAL, methods, P.SMALL, **kw)


@pytest.fixture(scope="module")
def all_rows():
    import parity_ddpg as P
    report = {}
    return _rows(list(P.METHODS), report=report), report


@pytest.mark.parametrize("method", ["ddpg", "peac", "peac_finetune"])
def test_matches_official(all_rows, method):
    rows, _ = all_rows
    got = {r.quantity: r.err for r in rows if r.method == method}
    missing = [q for q in REQUIRED[method] if q not in got]
    assert not missing, f"{method}: rows missing {missing}; have {sorted(got)}"
    bad = {q: e for q, e in got.items() if not e <= 1e-5}
    assert not bad, f"{method}: rows above 1e-5: {bad}"


def test_both_clips_are_exercised(all_rows):
    _, report = all_rows
    for method, cov in report.items():
        assert all(v > 0 for v in cov.values()), (method, cov)


@pytest.mark.parametrize("extra,row", [
    (["ddpg.stddev_clip=0.5"], "loss/critic"),               # target-policy smoothing clip
    (["ddpg.critic_tau=0.02"], "param_after_update/critic_target.trunk"),
    (["method.beta=1.01"], "reward/r_ce[per sample]"),        # R_CE coefficient
])
def test_catches_a_deviation(extra, row):
    """The harness must fail when our side deviates (the override applies to ours only)."""
    rows = {r.quantity: r.err for r in _rows(["peac"], our_extra=extra)}
    assert rows[row] > 1e-4, (extra, rows)


def test_loader_leaves_no_top_level_names():
    from harness import ceurl_state as O
    before = {n for n in sys.modules if n in ("utils", "agent", "hydra") or n.startswith("agent.")}
    off = O.load_official(OFFICIAL)
    after = {n for n in sys.modules if n in ("utils", "agent", "hydra") or n.startswith("agent.")}
    assert after == before
    assert Path(off.peac.__file__).resolve().is_relative_to(Path(OFFICIAL).resolve())
