"""Parity with the official PEAC code (benchmarks/parity_official.py), where a checkout is at hand.

Skipped unless CEURL_DMC_IMAGE points to the DMC_image/ folder of a thu-ml/CEURL checkout:
    CEURL_DMC_IMAGE=/path/to/CEURL/DMC_image .venv/bin/python -m pytest -q tests/test_parity_official.py
The harness runs in a fresh interpreter (the official code imports top-level `utils` and `agent`): one
for all methods, one with a known bug injected.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
OFFICIAL = os.environ.get("CEURL_DMC_IMAGE", "")
pytestmark = pytest.mark.skipif(not (OFFICIAL and (Path(OFFICIAL) / "agent" / "dreamer_utils.py").exists()),
                                reason="set CEURL_DMC_IMAGE to a CEURL DMC_image/ checkout")

# Runs the given methods in a subprocess and prints "ROW <method>:<quantity> <rel err> <counted>".
# `inject` applies a known deviation first, to prove the harness catches it.
SCRIPT = r"""
import sys
sys.path.insert(0, {bench!r})
import torch
import parity_official as P
if {inject!r} == "lbs_detach":      # issue 9's bug: the LBS reward without gradient to the actor
    from dreamer_peac.methods import lbs
    orig = lbs.LBS.lbs_reward
    lbs.LBS.lbs_reward = lambda self, traj: orig(self, dict(traj, feat=traj["feat"].detach()))
torch.set_num_threads(1)
off = P.load_official({official!r})
for method in {methods!r}:
    for r in P.compare_method(off, method, P.Sizes(), 0):
        print("ROW", r.method + ":" + r.quantity, r.err, int(r.counted))
"""


METHODS = ["dreamer", "lbs", "peac_lbs", "diayn", "peac_diayn"]


def _run(methods, inject: str = ""):
    code = SCRIPT.format(bench=str(REPO / "benchmarks"), official=OFFICIAL, methods=list(methods),
                         inject=inject)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = {}
    for line in out.stdout.splitlines():
        if line.startswith("ROW "):
            head, err, counted = line.rsplit(" ", 2)
            rows[head[len("ROW "):]] = (float(err), bool(int(counted)))
    return rows


@pytest.fixture(scope="module")
def all_rows():
    return _run(METHODS)


@pytest.mark.parametrize("method", METHODS)
def test_matches_official(all_rows, method):
    rows = {k.split(":", 1)[1]: v for k, v in all_rows.items() if k.startswith(method + ":")}
    for required in ("wm/kl_loss", "wm/image_nll", "wm/post_logits", "wm/prior_logits",
                     "behavior/lambda_returns", "behavior/critic_loss", "behavior/actor_loss",
                     "behavior/actor_grad"):
        assert required in rows, sorted(rows)
    bad = {k: e for k, (e, counted) in rows.items() if counted and not e <= 1e-4}
    assert not bad, f"{method}: rows above 1e-4: {bad}"


def test_catches_a_detached_lbs_reward():
    """The harness must fail on issue 9's bug (LBS reward detached from the actor's gradient)."""
    rows = _run(["lbs"], inject="lbs_detach")
    err, counted = rows["lbs:behavior/actor_grad"]
    assert counted and err > 1e-3, rows
