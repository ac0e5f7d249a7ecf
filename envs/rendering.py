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
importing dm_control.

The EGL device. MuJoCo's EGL renders on the device ``MUJOCO_EGL_DEVICE_ID`` names, an index into EGL's
own device list (``eglQueryDevicesEXT``), which is neither filtered by ``CUDA_VISIBLE_DEVICES`` nor
ordered as CUDA orders its GPUs; unset, MuJoCo takes the first device that initialises (GPU 0). So when
``CUDA_VISIBLE_DEVICES`` names the process's GPU (a Ray GPU run, or ``CUDA_VISIBLE_DEVICES=2 dreamer-peac
...``) and ``MUJOCO_EGL_DEVICE_ID`` is unset, :func:`assign_egl_device` (called by :func:`ensure_backend`
when the backend is EGL) finds the EGL device of that GPU and sets ``MUJOCO_EGL_DEVICE_ID``, so the run
renders on the GPU it trains on. The match is exact through the ``EGL_NV_device_cuda`` attribute
(the CUDA device of each NVIDIA EGL device, read in a child process that sees every GPU, with CUDA
UUIDs from the driver for UUID-style ``CUDA_VISIBLE_DEVICES``); without that attribute it assumes that
NVIDIA's EGL devices come in CUDA's order. When EGL has no NVIDIA device (Mesa's software renderer, a
container without the graphics capability) the variable stays unset. A user's ``MUJOCO_EGL_DEVICE_ID``
is always honoured.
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


# ----------------------------------------------------------------------------------------------
# The EGL device of the process's GPU
# ----------------------------------------------------------------------------------------------
EGL_DEVICE_ENV = "MUJOCO_EGL_DEVICE_ID"
_EGL_PROBED_ENV = "DREAMER_PEAC_EGL_PROBED"   # the CUDA_VISIBLE_DEVICES whose EGL device was looked for in vain
EGL_CUDA_DEVICE_NV = 0x323A   # EGL_NV_device_cuda: the CUDA device ordinal of an EGL device

# Lists EGL's devices as JSON: [{"index", "cuda" (CUDA ordinal or null), "software" (Mesa's)}], and the
# CUDA UUIDs by ordinal from the driver API (only when some device has a CUDA ordinal).
_EGL_DEVICES_CODE = r"""
import ctypes, json, os
os.environ["PYOPENGL_PLATFORM"] = "egl"
from mujoco.egl import egl_ext as EGL
devices = EGL.eglQueryDevicesEXT()
attrib = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_ssize_t))(
    EGL.eglGetProcAddress("eglQueryDeviceAttribEXT"))
string = ctypes.CFUNCTYPE(ctypes.c_char_p, ctypes.c_void_p, ctypes.c_int)(EGL.eglGetProcAddress("eglQueryDeviceStringEXT"))
out = []
for i, d in enumerate(devices):
    handle = ctypes.cast(d, ctypes.c_void_p).value
    v = ctypes.c_ssize_t(-1)
    cuda = int(v.value) if attrib(handle, %d, ctypes.byref(v)) else None
    ext = string(handle, 0x3055) or b""
    out.append(dict(index=i, cuda=cuda, software=b"EGL_MESA_device_software" in ext))
uuids = {}
if any(d["cuda"] is not None for d in out):
    try:
        cu = ctypes.CDLL("libcuda.so.1")
        n = ctypes.c_int(0)
        if cu.cuInit(0) == 0 and cu.cuDeviceGetCount(ctypes.byref(n)) == 0:
            for k in range(n.value):
                dev, raw = ctypes.c_int(0), (ctypes.c_ubyte * 16)()
                if cu.cuDeviceGet(ctypes.byref(dev), k) == 0 and cu.cuDeviceGetUuid(raw, dev) == 0:
                    h = bytes(raw).hex()
                    uuids[k] = "GPU-%%s-%%s-%%s-%%s-%%s" %% (h[:8], h[8:12], h[12:16], h[16:20], h[20:])
    except OSError:
        pass
print(json.dumps(dict(devices=out, uuids=uuids)))
""" % EGL_CUDA_DEVICE_NV


def egl_devices(timeout: float = PROBE_TIMEOUT_S) -> Optional[dict]:
    """EGL's devices as :data:`_EGL_DEVICES_CODE` lists them, read in a child process that sees every GPU
    (``CUDA_VISIBLE_DEVICES`` removed, so CUDA ordinals are those of the whole machine); None if EGL
    cannot list its devices here."""
    import json

    env = {k: v for k, v in os.environ.items() if k not in ("CUDA_VISIBLE_DEVICES", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = "egl"
    try:
        proc = subprocess.run([sys.executable, "-c", _EGL_DEVICES_CODE], env=env, capture_output=True,
                              text=True, timeout=timeout)
        if proc.returncode != 0:
            return None
        data = json.loads(proc.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        return None
    data["uuids"] = {int(k): v for k, v in data.get("uuids", {}).items()}
    return data


def egl_index_for_gpu(gpu: str, listing: Optional[dict]) -> Tuple[Optional[int], str]:
    """The EGL device index of CUDA GPU `gpu` (an ordinal such as "3", or a UUID "GPU-..."), given
    :func:`egl_devices`'s listing -> (index or None, how it was found)."""
    if not listing:
        return None, "EGL lists no devices"
    devices = listing.get("devices", [])
    gpu = gpu.strip()
    ordinal: Optional[int] = None
    if gpu.isdigit():
        ordinal = int(gpu)
    else:
        for k, uuid in listing.get("uuids", {}).items():
            if uuid.lower() == gpu.lower() or uuid.lower().startswith(gpu.lower()):
                ordinal = int(k)
                break
    by_cuda = [d["index"] for d in devices if d.get("cuda") is not None and d["cuda"] == ordinal]
    if ordinal is not None and by_cuda:
        return by_cuda[0], f"EGL_NV_device_cuda: EGL device {by_cuda[0]} is CUDA device {ordinal}"
    hardware = [d["index"] for d in devices if not d.get("software")]
    if any(d.get("cuda") is not None for d in devices):
        return None, f"no EGL device is CUDA device {gpu}"
    if ordinal is not None and gpu.isdigit() and ordinal < len(hardware):
        return hardware[ordinal], (f"assumed: EGL hardware device {ordinal} (index {hardware[ordinal]}) is CUDA "
                                   f"device {ordinal} (no EGL_NV_device_cuda attribute)")
    if not hardware:
        return None, "EGL has only a software device (no GPU rendering here)"
    return None, f"cannot tell which EGL device is GPU {gpu}"


def assign_egl_device(log: Optional[Callable[[str], None]] = None, listing: Optional[dict] = None) -> Optional[str]:
    """Set ``MUJOCO_EGL_DEVICE_ID`` to the EGL device of the first GPU in ``CUDA_VISIBLE_DEVICES`` (see the
    module doc) unless it is set already; -> its value (None: unset, EGL picks its first device)."""
    log = log or (lambda _msg: None)
    if os.environ.get(EGL_DEVICE_ENV, "").strip():
        return os.environ[EGL_DEVICE_ENV]
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    if visible is None or not visible.strip() or visible.strip().startswith("-"):
        return None   # no GPU named: nothing to match (a zero-GPU run renders where EGL starts)
    if listing is None and os.environ.get(_EGL_PROBED_ENV) == visible:
        return None   # a parent process looked already (env workers inherit its answer)
    gpu = visible.split(",")[0]
    index, how = egl_index_for_gpu(gpu, listing if listing is not None else egl_devices())
    if index is None:
        os.environ[_EGL_PROBED_ENV] = visible
        log(f"EGL device for GPU {gpu.strip()}: not set ({how})")
        return None
    os.environ[EGL_DEVICE_ENV] = str(index)
    log(f"EGL device for GPU {gpu.strip()}: {EGL_DEVICE_ENV}={index} ({how})")
    return str(index)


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
            if _chosen == "egl":
                assign_egl_device(log=lines.append)
            _chosen_line = "; ".join(lines) if lines else f"rendering backend: {_chosen}"
        if log is not None:
            log(_chosen_line)
        return _chosen


def chosen_backend() -> Optional[str]:
    """The backend chosen in this process (None before :func:`ensure_backend`)."""
    return _chosen
