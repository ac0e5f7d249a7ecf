"""benchmarks/gpu_check.py --smoke on the CPU: every section's code path runs and reports a row; a row
past its time limit is killed and reported; the full check's row limits (flags) fit its budget of under
10 minutes; the compile caches go where --cache-dir says; rows that render are skipped with the reason
when no backend works; the 2M-frame projection. And the CUDA-path fixes that can be checked on a CPU:
set_tf32 (no mix of torch's legacy and new TF32 APIs), fused Adam on CUDA, the update's one host sync
after its backward passes, no gradients kept between updates.

The GPU numbers come from running the script on a CUDA machine (docs/performance.md); this test only
keeps the script working where no GPU is at hand. A section that raises becomes an "error: ..." row
and a non-zero exit status, so a broken path fails here.
"""
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent


def load_gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", ROOT / "benchmarks" / "gpu_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gpu_check_smoke_runs_every_section(tmp_path, capsys, monkeypatch):
    gpu_check = load_gpu_check()
    out = tmp_path / "rows.json"
    for var in ("TORCHINDUCTOR_CACHE_DIR", "TRITON_CACHE_DIR"):
        monkeypatch.delenv(var, raising=False)       # main() sets them for its children (restored after)
    rc = gpu_check.main(["--smoke", "--out", str(out), "--cache-dir", str(tmp_path / "cache"),
                         "--limit", "update=30,slice=200", "--budget-s", "600"])
    table = capsys.readouterr().out
    data = json.loads(out.read_text())
    rows = data["rows"]
    bad = [r for r in rows if not str(r.get("status", "")).startswith(("ok", "skipped"))]
    assert rc == 0 and not bad, bad
    assert {r["section"] for r in rows} == {"tests", "update", "collect", "slice", "paths", "projection"}
    assert data["caches"]["cache_dir"] == str((tmp_path / "cache").resolve())
    assert (tmp_path / "cache" / "inductor").is_dir() and (tmp_path / "cache" / "triton").is_dir()
    assert data["mujoco_gl"] == data["rendering"]["backend"] in ("egl", "osmesa")   # ensure_backend's choice
    proj = next(r for r in rows if r["section"] == "projection")
    assert proj["eager_h"] > 0 and str(proj["compiled_h"]).startswith("skipped: no paper-preset")
    assert "projected 2M-frame pre-training: eager" in table
    by_case = {r["case"]: r for r in rows}
    assert by_case["small 4x8 fp32 compile=False"]["full_update_ms"] > 0
    assert 0 < by_case["small 4x8 fp32 compile=False"]["wm_share"] <= 1.5
    assert by_case["small 4x8 fp16 +GradScaler compile=False"]["status"].startswith("skipped")
    assert by_case["small 4x8 fp32+TF32 compile=False"]["status"].startswith("skipped")
    assert all(r["frames_per_s"] > 0 and r["gl_renderer"] for r in rows if r["section"] == "collect")
    slice_row = next(r for r in rows if r["section"] == "slice")
    assert slice_row["frames"] == 160 and slice_row["updates"] > 0 and slice_row["projected_2M_h"] > 0
    # the CUDA-only selection found the CUDA test of test_replay.py: skipped without a GPU, run with one
    tests_row = next(r for r in rows if r["section"] == "tests")
    assert tests_row["passed" if torch.cuda.is_available() else "skipped"] >= 1, tests_row
    paths = [r for r in rows if r["section"] == "paths"]
    assert len(paths) == 3 and all(r["status"] == "ok" for r in paths), paths
    assert paths[0]["resumed"] is True and paths[1]["updates"] > 0 and paths[2]["frames"] >= 120
    assert all(0 < r["row_s"] <= r["limit_s"] + 5 for r in rows if "limit_s" in r)
    assert "| section | case | status | result |" in table


def test_a_row_past_its_limit_is_killed_and_reported():
    gpu_check = load_gpu_check()
    t0 = time.time()
    out = gpu_check.in_child("update", 1.0, preset="small", batch=4, length=8, precision="fp32", compile_=False,
                             reps=2, warmup=1, device_name="cpu")
    assert out["status"] == "error: timed out after 1 s (row limit; the child was killed)"
    assert time.time() - t0 < 30
    assert gpu_check.in_child("no_such_row", 120)["status"].startswith("error: KeyError")


def test_row_limits_fit_the_budget():
    gpu_check = load_gpu_check()
    lim = gpu_check.ROW_LIMIT_S
    planned = (lim["tests"] + 4 * lim["update"] + lim["update_compile"] + 3 * lim["collect"] + lim["slice"]
               + lim["paths_fp16_resume"] + lim["paths_finetune"] + lim["paths_async"])
    assert planned == gpu_check.planned_s(lim) <= gpu_check.DEFAULT_BUDGET_S <= 570   # one command < 10 min
    assert lim["update_compile"] >= 240      # a cold inductor + Triton compile of the paper update: 1.5-4 min
    budget = gpu_check.Budget(10.0)
    assert budget.limit(25) <= 10 and gpu_check.Budget(None).limit(25) == 25


def test_row_limits_are_flags(capsys):
    gpu_check = load_gpu_check()
    limits = gpu_check.parse_limits(["update_compile=400", "slice=90,tests=20"])
    assert limits == dict(gpu_check.ROW_LIMIT_S, update_compile=400.0, slice=90.0, tests=20.0)
    for bad, msg in (("nope=3", "unknown row"), ("slice=x", "NAME=SECONDS"), ("slice=0", "positive")):
        with pytest.raises(ValueError, match=msg):
            gpu_check.parse_limits([bad])
    with pytest.raises(SystemExit) as exc:
        gpu_check.main(["--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--limit ROW=S" in text and "update_compile=240" in text and "--cache-dir" in text
    assert f"they add up to {gpu_check.planned_s(gpu_check.ROW_LIMIT_S):g} s" in text
    with pytest.raises(SystemExit) as exc:
        gpu_check.main(["--smoke", "--limit", "update=-1"])
    assert exc.value.code == 2


def test_rows_that_render_say_why_they_are_skipped_without_a_backend(monkeypatch, capsys):
    gpu_check = load_gpu_check()
    monkeypatch.setattr(gpu_check, "choose_backend",
                        lambda: {"backend": None, "problem": "no backend could render (EGL: x; OSMesa: y)"})
    assert gpu_check.main(["--smoke", "--sections", "collect,slice"]) == 0
    out = capsys.readouterr().out
    skipped = [l for l in out.splitlines() if l.startswith("| collect") or l.startswith("| slice")]
    assert len(skipped) == 3 and all("skipped: no rendering backend works here (no backend could render" in l
                                     for l in skipped), skipped
    assert "| projection |" in out and "skipped: no slice measurement" in out


def test_cache_dir_points_the_compile_caches_there(tmp_path, monkeypatch):
    gpu_check = load_gpu_check()
    for var in ("TORCHINDUCTOR_CACHE_DIR", "TRITON_CACHE_DIR"):
        monkeypatch.delenv(var, raising=False)
    info = gpu_check.use_cache_dir(tmp_path / "c")
    assert info["cache_files_before"] == 0
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "c" / "inductor")
    assert os.environ["TRITON_CACHE_DIR"] == str(tmp_path / "c" / "triton")
    (tmp_path / "c" / "triton" / "k").write_text("x")
    assert gpu_check.use_cache_dir(tmp_path / "c")["cache_files_before"] == 1       # a warm cache
    # a child sees them, as the rows' children do
    code = "import os, torch._inductor.runtime.cache_dir_utils as u; print(u.cache_dir())"
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ))
    assert got.stdout.strip() == str(tmp_path / "c" / "inductor"), got.stderr


def test_projection_of_a_2M_frame_pre_training():
    gpu_check = load_gpu_check()
    rows = [dict(section="slice", case="pretrain", frames_per_s=40.0, updates_per_s=4.0),
            dict(section="update", case="paper 50x50 bf16 compile=False", full_update_ms=200.0),
            dict(section="update", case="paper 50x50 fp32+TF32 compile=False", full_update_ms=1.0),
            dict(section="update", case="paper 50x50 bf16 compile=True", full_update_ms=100.0)]
    proj = gpu_check.projection(rows, "bf16")
    assert proj["eager_h"] == round(2e6 / 40 / 3600, 2)                          # 13.89 h
    # per frame: 1/40 s - 0.1 x 0.2 s + 0.1 x 0.1 s = 0.015 s
    assert proj["compiled_h"] == round(2e6 * 0.015 / 3600, 2) and proj["updates_per_frame"] == 0.1
    assert str(gpu_check.projection(rows[:2], "bf16")["compiled_h"]).startswith("skipped")
    assert gpu_check.projection(rows[1:], "bf16")["status"].startswith("skipped: no slice")


# ----------------------------------------------------------------------------------------------
# CUDA-path fixes checked on the CPU
# ----------------------------------------------------------------------------------------------
def test_set_tf32_keeps_the_legacy_and_new_getters_readable():
    """torch raises on a legacy TF32 read after a new-API write ("mix of legacy and new APIs"); set_tf32
    writes through the legacy flags, so every getter reads back, also after such a mix left by earlier
    code. In a child process: the flags are process state."""
    code = """
import torch
from dreamer_peac.precision import set_tf32
torch.backends.cuda.matmul.fp32_precision = "tf32"           # a mix left by earlier code
for on in (False, True, False):
    text = set_tf32(on)
    got = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32,
           torch.get_float32_matmul_precision(), torch.backends.cuda.matmul.fp32_precision)
    want = (True, True, "high", "tf32") if on else (False, False, "highest", "ieee")
    assert got == want, (on, got)
    assert f"matmul.allow_tf32={on}" in text, text
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def _agent(*over):
    import numpy as np

    from dreamer_peac.backbones.dreamer.agent import Agent
    from dreamer_peac.config import load_config

    cfg = load_config(["preset=small", "method=peac_lbs", "phase=pretrain", "train.precision=fp32",
                       "train.device=cpu", "model.horizon=3", *over])
    torch.manual_seed(0)
    return Agent(cfg, {"image": ((3, 64, 64), np.uint8)}, 6, 4, torch.device("cpu"))


def _batch(B=2, T=6, A=6, N=4):
    g = torch.Generator().manual_seed(0)
    b = dict(image=torch.randint(0, 256, (B, T, 3, 64, 64), dtype=torch.uint8, generator=g),
             action=torch.rand(B, T, A, generator=g) * 2 - 1, is_first=torch.zeros(B, T, dtype=torch.bool),
             embodiment_id=torch.randint(0, N, (B, 1), generator=g).expand(B, T).clone(),
             is_terminal=torch.zeros(B, T, dtype=torch.bool))
    b["is_first"][:, 0] = True
    return b


def test_adam_is_fused_on_cuda_and_foreach_on_the_cpu():
    from dreamer_peac.precision import adam_options

    assert adam_options(torch.device("cuda")) == {"fused": True}
    assert adam_options(torch.device("cuda", 1)) == {"fused": True}
    assert adam_options(torch.device("cpu")) == {"foreach": True}
    agent = _agent()
    for opt in agent.optims.values():            # the CPU path is unchanged
        assert opt.defaults["foreach"] is True and not opt.defaults["fused"]
    # the fused kernel (on the CPU here) computes the same Adam step as foreach
    g = torch.Generator().manual_seed(1)
    ps = {k: [torch.randn(5, 3, generator=g).requires_grad_() for _ in range(3)] for k in ("foreach", "fused")}
    for i in range(3):
        ps["fused"][i].data.copy_(ps["foreach"][i].data)
    opts = {k: torch.optim.Adam(v, lr=1e-3, eps=1e-5, **{k: True}) for k, v in ps.items()}
    for step in range(3):
        for k in ps:
            for i, p in enumerate(ps[k]):
                p.grad = torch.full_like(p, 0.1 * (i + 1) * (step + 1))
            opts[k].step()
    for a, b in zip(ps["foreach"], ps["fused"]):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_update_keeps_no_gradients_between_updates():
    agent = _agent()
    agent.update(_batch())
    params = [p for group in agent.groups.values() for p in group[0]]
    assert params and all(p.grad is None for p in params)


def test_the_one_host_sync_comes_after_the_backward_passes(monkeypatch):
    """update(): the finiteness check (a host sync) runs after every backward pass is queued and before
    any optimiser steps; a non-finite loss then leaves parameters, optimiser state and gradients clean."""
    import copy

    from dreamer_peac.backbones.dreamer.agent import NonFiniteLossError

    agent = _agent()
    agent.update(_batch())
    before = copy.deepcopy(agent.state_dict())
    order = []
    real_backward = torch.Tensor.backward

    def backward(self, *a, **k):
        order.append("backward")
        return real_backward(self, *a, **k)

    class Finite:          # the device bool; reading it on the host is the sync
        def __bool__(self):
            order.append("sync")
            return False

    monkeypatch.setattr(torch.Tensor, "backward", backward)
    losses, _ = agent._losses({k: v for k, v in _batch().items()})
    with pytest.raises(NonFiniteLossError):
        agent._step(losses, Finite())
    assert order == ["backward"] * len(losses) + ["sync"], order
    after = agent.state_dict()
    for k, v in after["nets"].items():
        assert torch.equal(v, before["nets"][k]), k
    for g in after["optims"]:
        for pid, st in after["optims"][g]["state"].items():
            assert torch.equal(st["exp_avg"], before["optims"][g]["state"][pid]["exp_avg"])
    assert all(p.grad is None for group in agent.groups.values() for p in group[0])


def test_gpu_check_refuses_full_mode_without_cuda(capsys):
    if torch.cuda.is_available():
        return  # the full check runs on this machine; nothing to refuse
    assert load_gpu_check().main([]) == 2
    assert "--smoke" in capsys.readouterr().err
