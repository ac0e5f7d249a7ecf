"""benchmarks/gpu_check.py --smoke on the CPU: every section's code path runs and reports a row.

The GPU numbers come from running the script on a CUDA machine (docs/performance.md); this test only
keeps the script working where no GPU is at hand. A section that raises becomes an "error: ..." row
and a non-zero exit status, so a broken path fails here.
"""
import importlib.util
import json
from pathlib import Path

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
    assert {r["section"] for r in rows} == {"tests", "update", "collect", "slice"}
    by_case = {r["case"]: r for r in rows}
    assert by_case["small 4x8 fp32 compile=False"]["full_update_ms"] > 0
    assert 0 < by_case["small 4x8 fp32 compile=False"]["wm_share"] <= 1.5
    assert by_case["small 4x8 fp16 +GradScaler compile=False"]["status"].startswith("skipped")
    assert all(r["frames_per_s"] > 0 for r in rows if r["section"] == "collect")
    slice_row = next(r for r in rows if r["section"] == "slice")
    assert slice_row["frames"] == 160 and slice_row["updates"] > 0 and slice_row["projected_2M_h"] > 0
    # the CUDA-only selection found the CUDA test of test_replay.py and skipped it (no GPU here)
    assert next(r for r in rows if r["section"] == "tests")["skipped"] >= 1
    assert "| section | case | status | result |" in table


def test_gpu_check_refuses_full_mode_without_cuda(capsys):
    import torch

    if torch.cuda.is_available():
        return  # the full check runs on this machine; nothing to refuse
    assert load_gpu_check().main([]) == 2
    assert "--smoke" in capsys.readouterr().err
