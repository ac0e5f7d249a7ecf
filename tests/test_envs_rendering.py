"""Backend choice: the user's MUJOCO_GL wins; EGL -> OSMesa fallback; a clear error otherwise."""
import os

import pytest

from envs import rendering


def test_user_choice_is_honoured_without_probing(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(rendering, "probe_backend",
                        lambda *a, **k: pytest.fail("probed despite the user's MUJOCO_GL"))
    lines = []
    assert rendering.select_backend(log=lines.append) == "osmesa"
    assert "osmesa" in lines[0] and "user" in lines[0]


def test_first_working_candidate_is_chosen(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    tried = []

    def fake(backend, timeout=None):
        tried.append(backend)
        return backend == "egl", "ok"
    monkeypatch.setattr(rendering, "probe_backend", fake)
    assert rendering.select_backend(log=None) == "egl"
    assert tried == ["egl"] and os.environ["MUJOCO_GL"] == "egl"


def test_real_egl_failure_falls_back_to_osmesa(monkeypatch):
    """EGL really fails in the probe (no such EGL device); OSMesa renders."""
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setenv("MUJOCO_EGL_DEVICE_ID", "999")
    assert rendering.probe_backend("egl")[0] is False
    if not rendering.probe_backend("osmesa")[0]:
        pytest.skip("OSMesa (libosmesa6) is not installed here")
    lines = []
    assert rendering.select_backend(log=lines.append) == "osmesa"
    assert os.environ["MUJOCO_GL"] == "osmesa"
    assert "osmesa" in lines[-1] and "egl" in lines[-1]          # notes that EGL failed


def test_blank_frames_count_as_failure(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    def fake(backend, timeout=None):
        return (False, "rendered a blank frame") if backend == "egl" else (True, "OK")
    monkeypatch.setattr(rendering, "probe_backend", fake)
    assert rendering.select_backend(log=None) == "osmesa"


def test_no_backend_names_the_packages(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(rendering, "probe_backend", lambda b, timeout=None: (False, f"{b} broke"))
    with pytest.raises(rendering.RenderBackendError) as exc:
        rendering.select_backend(log=None)
    msg = str(exc.value)
    assert "libegl1 libgl1 libgl1-mesa-dri libglib2.0-0" in msg and "libosmesa6" in msg
    assert "egl broke" in msg and "osmesa broke" in msg
    assert "MUJOCO_GL" not in os.environ


@pytest.mark.skipif(bool(os.environ.get("DISPLAY")), reason="glfw may work with a display")
def test_probe_rejects_a_backend_that_cannot_render():
    ok, msg = rendering.probe_backend("glfw")        # no display on a headless machine
    assert not ok and msg


def test_ensure_backend_is_cached(monkeypatch):
    first = rendering.ensure_backend()
    monkeypatch.setattr(rendering, "select_backend",
                        lambda **k: pytest.fail("re-selected although cached"))
    assert rendering.ensure_backend() == first
    lines = []
    assert rendering.ensure_backend(log=lines.append) == first
    assert first in lines[0]
