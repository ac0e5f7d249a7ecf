"""Choice of MuJoCo's off-screen rendering backend.

MuJoCo (and dm_control, robosuite) read the ``MUJOCO_GL`` environment variable once, when their GL
code is first imported. So the choice must be made before that import in every process:

* a ``MUJOCO_GL`` set by the user is always honoured (never overridden, never probed);
* otherwise EGL, then OSMesa, is probed in a short child process (so that a crashing or hanging GL
  driver cannot take this process down) that renders a small red box and checks that the frame is not
  blank; the first that works is written to ``os.environ["MUJOCO_GL"]`` and cached for the process.
  Child processes (e.g. vector-env workers) inherit the variable, so they never probe again;
* if none works, :class:`RenderBackendError` names the apt packages to install.

No backend is hard-coded anywhere else in ``envs``: every env factory calls :func:`ensure_backend` before
importing dm_control. On a GPU machine EGL picks the GPU (``MUJOCO_EGL_DEVICE_ID`` selects one).
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
from typing import Callable, Dict, Optional, Sequence, Tuple

CANDIDATES: Tuple[str, ...] = ("egl", "osmesa")

# The system packages each backend needs (Debian/Ubuntu names).
APT_PACKAGES: Dict[str, str] = {
    "egl": "libegl1 libgl1 libgl1-mesa-dri libglib2.0-0",
    "osmesa": "libosmesa6",
}

PROBE_TIMEOUT_S = 60.0


class RenderBackendError(RuntimeError):
    """No MuJoCo off-screen rendering backend could render a frame."""


# Renders a lit red box in front of a fixed camera, prints "OK <max red> <number of distinct values>".
_PROBE_CODE = r"""
import sys
import numpy as np
import mujoco
xml = '''<mujoco><visual><global offwidth="32" offheight="32"/></visual><worldbody>
<light pos="0 -1 1" dir="0 1 -1"/><geom type="box" size=".2 .2 .2" rgba="1 0 0 1"/>
<camera name="c" pos="0 -1.5 0" xyaxes="1 0 0 0 0 1"/></worldbody></mujoco>'''
m = mujoco.MjModel.from_xml_string(xml)
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 32, 32)
r.update_scene(d, camera="c")
img = np.asarray(r.render())
r.close()
red = int(img[..., 0].max())
distinct = int(np.unique(img.reshape(-1, 3), axis=0).shape[0])
print("OK", red, distinct)
sys.exit(0 if (red > 64 and distinct > 1) else 3)
"""


def probe_backend(backend: str, timeout: float = PROBE_TIMEOUT_S) -> Tuple[bool, str]:
    """Tries ``backend`` in a child process. Returns (works, message)."""
    env = dict(os.environ)
    env["MUJOCO_GL"] = backend
    env.pop("PYOPENGL_PLATFORM", None)   # mujoco / dm_control set it to match MUJOCO_GL
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE_CODE], env=env, capture_output=True,
                              text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"timed out after {timeout:.0f} s"
    out = (proc.stdout + proc.stderr).strip()
    if proc.returncode == 0:
        return True, out
    if proc.returncode == 3:
        return False, f"rendered a blank frame ({out})"
    tail = out.splitlines()[-1] if out else f"exit status {proc.returncode}"
    return False, tail


def _install_hint(candidates: Sequence[str]) -> str:
    parts = []
    for c in candidates:
        if c in APT_PACKAGES:
            parts.append(f"for {c.upper() if c == 'egl' else 'OSMesa'}: "
                         f"apt-get install {APT_PACKAGES[c]}")
    return "; ".join(parts)


def select_backend(log: Optional[Callable[[str], None]] = print,
                   candidates: Sequence[str] = CANDIDATES,
                   timeout: float = PROBE_TIMEOUT_S) -> str:
    """Chooses the rendering backend, sets ``os.environ["MUJOCO_GL"]`` and returns its name.

    A user's ``MUJOCO_GL`` wins. Otherwise each of ``candidates`` is probed in order (see module doc).
    ``log`` receives one line naming the choice (the driver writes it to run.log).
    Raises :class:`RenderBackendError` (naming the apt packages) when no candidate renders.
    """
    log = log or (lambda _msg: None)
    user = os.environ.get("MUJOCO_GL", "").strip()
    if user:
        log(f"rendering backend: {user} (from the user's MUJOCO_GL)")
        return user
    if "dm_control._render" in sys.modules:
        log("warning: dm_control rendering was imported before a backend was chosen; "
            "the choice may not take effect in this process")
    failures = []
    for backend in candidates:
        ok, msg = probe_backend(backend, timeout)
        if ok:
            os.environ["MUJOCO_GL"] = backend
            note = f" ({'; '.join(failures)} failed)" if failures else ""
            log(f"rendering backend: {backend} (probed{note})")
            return backend
        failures.append(f"{backend}: {msg}")
    raise RenderBackendError(
        "No MuJoCo off-screen rendering backend works. Tried " + " | ".join(failures) + ". "
        f"Install the system packages ({_install_hint(candidates)}), "
        "or set MUJOCO_GL to a backend that works on this machine.")


_lock = threading.Lock()
_chosen: Optional[str] = None
_chosen_line: str = ""


def ensure_backend(log: Optional[Callable[[str], None]] = None) -> str:
    """Idempotent :func:`select_backend`: probes at most once per process and caches the result.

    Called by every env factory before dm_control / robosuite are imported. With ``log``, the choice
    is reported even when it was made earlier (so a driver can write it to its run log).
    """
    global _chosen, _chosen_line
    with _lock:
        current = os.environ.get("MUJOCO_GL", "").strip()
        if _chosen is None or current != _chosen:
            lines = []
            _chosen = select_backend(log=lines.append)
            _chosen_line = lines[-1] if lines else f"rendering backend: {_chosen}"
        if log is not None:
            log(_chosen_line)
        return _chosen


def chosen_backend() -> Optional[str]:
    """The backend chosen in this process (None before :func:`ensure_backend`)."""
    return _chosen
