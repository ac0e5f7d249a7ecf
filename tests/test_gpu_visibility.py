"""Which GPU a run renders on: MUJOCO_EGL_DEVICE_ID follows the GPU in CUDA_VISIBLE_DEVICES (exactly via
EGL_NV_device_cuda), a user's value wins, and robosuite renders whatever CUDA_VISIBLE_DEVICES holds
("" for a zero-GPU run, GPU UUIDs). Listings of EGL devices stand in for a GPU machine's; the test
marked with a CUDA skip reason checks the real listing on a GPU."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from envs import rendering
from envs.rendering import EGL_DEVICE_ENV, assign_egl_device, egl_index_for_gpu

ROOT = Path(__file__).resolve().parent.parent
UUID0 = "GPU-0a1b2c3d-0000-1111-2222-333344445555"
UUID1 = "GPU-9f8e7d6c-aaaa-bbbb-cccc-ddddeeeeffff"
# a two-GPU machine whose EGL lists the GPUs in another order than CUDA, plus Mesa's software device
NVIDIA = {"devices": [{"index": 0, "cuda": 1, "software": False}, {"index": 1, "cuda": 0, "software": False},
                      {"index": 2, "cuda": None, "software": True}], "uuids": {0: UUID0, 1: UUID1}}
NO_ATTRIBUTE = {"devices": [{"index": 0, "cuda": None, "software": False}, {"index": 1, "cuda": None, "software": False},
                            {"index": 2, "cuda": None, "software": True}], "uuids": {}}
SOFTWARE = {"devices": [{"index": 0, "cuda": None, "software": True}], "uuids": {}}


def test_egl_index_follows_the_cuda_device():
    assert egl_index_for_gpu("0", NVIDIA)[0] == 1 and egl_index_for_gpu("1", NVIDIA)[0] == 0
    assert egl_index_for_gpu(UUID1, NVIDIA)[0] == 0 and egl_index_for_gpu(UUID0[:12], NVIDIA)[0] == 1
    assert egl_index_for_gpu("2", NVIDIA)[0] is None          # no such CUDA device
    assert egl_index_for_gpu("1", NO_ATTRIBUTE)[0] == 1       # no attribute: EGL's GPUs in CUDA order
    assert egl_index_for_gpu(UUID1, NO_ATTRIBUTE)[0] is None  # a UUID cannot be placed without it
    assert egl_index_for_gpu("0", SOFTWARE)[0] is None        # software rendering only: leave EGL alone
    assert egl_index_for_gpu("0", None)[0] is None


def test_assign_sets_the_run_gpus_egl_device(monkeypatch):
    monkeypatch.delenv(EGL_DEVICE_ENV, raising=False)
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "1,0")
    lines = []
    assert assign_egl_device(lines.append, listing=NVIDIA) == "0" and os.environ[EGL_DEVICE_ENV] == "0"
    assert "EGL_NV_device_cuda" in lines[0]
    monkeypatch.setenv(EGL_DEVICE_ENV, "5")                    # the user's choice is kept
    assert assign_egl_device(listing=NVIDIA) == "5"
    monkeypatch.delenv(EGL_DEVICE_ENV)
    for visible in ("", "-1"):                                # a zero-GPU run names no GPU
        monkeypatch.setenv("CUDA_VISIBLE_DEVICES", visible)
        assert assign_egl_device(listing=NVIDIA) is None and EGL_DEVICE_ENV not in os.environ
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", UUID0)
    assert assign_egl_device(listing=NVIDIA) == "1"


def test_a_vain_egl_probe_is_not_repeated_by_child_processes(monkeypatch):
    calls = []
    monkeypatch.setattr(rendering, "egl_devices", lambda timeout=0: calls.append(1) or SOFTWARE)
    monkeypatch.delenv(EGL_DEVICE_ENV, raising=False)
    monkeypatch.delenv("DREAMER_PEAC_EGL_PROBED", raising=False)
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0")
    assert assign_egl_device() is None and assign_egl_device() is None
    assert calls == [1]     # the answer is in the environment, which env workers inherit
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "1")   # another GPU: looked for again
    assert assign_egl_device() is None and calls == [1, 1]


def test_ensure_backend_assigns_the_device_with_egl(monkeypatch):
    monkeypatch.setattr(rendering, "_chosen", None)
    monkeypatch.setattr(rendering, "egl_devices", lambda timeout=0: NVIDIA)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0")
    monkeypatch.delenv(EGL_DEVICE_ENV, raising=False)
    lines = []
    assert rendering.ensure_backend(log=lines.append) == "egl"
    assert os.environ[EGL_DEVICE_ENV] == "1" and "MUJOCO_EGL_DEVICE_ID=1" in lines[0]
    monkeypatch.setattr(rendering, "_chosen", None)


RENDER = """
import os, envs
env = envs.make_env("robosuite_lift", "lift", 0, seed=0, image_size=32)
obs, _ = env.reset(seed=0)
print("FRAME", int(obs["image"].max()), os.environ.get("MUJOCO_EGL_DEVICE_ID"), repr(os.environ.get("CUDA_VISIBLE_DEVICES")))
env.close()
"""


@pytest.mark.parametrize("visible", ["", UUID0])
def test_robosuite_renders_whatever_cuda_visible_devices_holds(visible):
    """robosuite reads CUDA_VISIBLE_DEVICES as an EGL index: int("") (a zero-GPU run) and GPU UUIDs
    failed before any frame."""
    pytest.importorskip("robosuite")
    if not rendering.probe_backend("egl")[0]:
        pytest.skip("EGL does not render on this machine")
    env = dict(os.environ, MUJOCO_GL="egl", CUDA_VISIBLE_DEVICES=visible, PYTHONPATH=str(ROOT))
    env.pop(EGL_DEVICE_ENV, None)
    out = subprocess.run([sys.executable, "-c", RENDER], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    line = next(l for l in out.stdout.splitlines() if l.startswith("FRAME"))
    _, peak, egl, cvd = line.split(" ", 3)
    assert int(peak) > 0 and egl is not None and cvd == repr(visible)  # CUDA_VISIBLE_DEVICES is put back


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA: the EGL device of a CUDA GPU exists only "
                                                          "on an NVIDIA GPU with the graphics driver")
def test_cuda_gpu_has_an_egl_device_that_renders():
    listing = rendering.egl_devices()
    assert listing and listing["devices"], "EGL lists no device on this GPU machine"
    index, how = egl_index_for_gpu("0", listing)
    assert index is not None, f"{how}; listing {listing}"
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=str(ROOT), CUDA_VISIBLE_DEVICES="0")
    env.pop(EGL_DEVICE_ENV, None)
    code = ("import os; from envs.rendering import ensure_backend, probe_backend; print('EGL', ensure_backend(), "
            "os.environ.get('MUJOCO_EGL_DEVICE_ID'), probe_backend('egl')[0])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert f"EGL egl {index} True" in out.stdout, out.stdout + out.stderr
