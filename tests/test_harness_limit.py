"""benchmarks/harness/limit.py: FLOPs of an update, the measured GEMM rate, the fraction printed."""
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from harness.limit import gemm_rate, limit_lines, update_flops  # noqa: E402


def test_flops_of_a_known_forward_and_backward():
    a, b = torch.randn(32, 48), torch.randn(48, 16)
    assert update_flops(lambda: a @ b) == 2 * 32 * 48 * 16
    lin = torch.nn.Linear(48, 16)
    x = torch.randn(32, 48, requires_grad=True)
    # forward 2mkn, backward: grad of the input and of the weight, 2mkn each
    assert update_flops(lambda: lin(x).sum().backward()) == 3 * 2 * 32 * 48 * 16


def test_gemm_rate_and_lines():
    rate = gemm_rate(n=256, calls=2)
    assert 1e8 < rate < 1e14
    lines = limit_lines({"ours": 2 * 10**9}, {"ours": 100.0}, 40e9, 1)
    assert "40.0 GFLOP/s" in lines[0]
    assert "20.0 GFLOP/s" in lines[1] and "50.0% of the GEMM rate" in lines[1]
    assert "gemm_fraction[ours]=0.500" in lines
    both = limit_lines({"ours": 2 * 10**9}, {"ours": 100.0}, 40e9, 1, {"ours": 50.0}, 50e9)
    assert "80.0% by CPU time" in both[1] and "gemm_fraction_cpu[ours]=0.800" in both
