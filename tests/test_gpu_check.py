"""benchmarks/gpu_check.py --smoke on the CPU: every section's code path runs and reports a row; a row
past its time limit is killed and reported; the full check's row limits fit its 8-minute budget.

The GPU numbers come from running the script on a CUDA machine (docs/performance.md); this test only
keeps the script working where no GPU is at hand. A section that raises becomes an "error: ..." row
and a non-zero exit status, so a broken path fails here.
"""
import importlib.util
import json
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent


def load_gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", ROOT / "benchmarks" / "gpu_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gpu_check_smoke_runs_every_section(tmp_path, capsys):
    gpu_check = load_gpu_check()
    out = tmp_path / "rows.json"
    rc = gpu_check.main(["--smoke", "--out", str(out)])
    table = capsys.readouterr().out
    data = json.loads(out.read_text())
    rows = data["rows"]
    bad = [r for r in rows if not str(r.get("status", "")).startswith(("ok", "skipped"))]
    assert rc == 0 and not bad, bad
    assert {r["section"] for r in rows} == {"tests", "update", "collect", "slice", "paths"}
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
    assert planned <= gpu_check.DEFAULT_BUDGET_S == 480
    budget = gpu_check.Budget(10.0)
    assert budget.limit(25) <= 10 and gpu_check.Budget(None).limit(25) == 25


def test_gpu_check_refuses_full_mode_without_cuda(capsys):
    if torch.cuda.is_available():
        return  # the full check runs on this machine; nothing to refuse
    assert load_gpu_check().main([]) == 2
    assert "--smoke" in capsys.readouterr().err
