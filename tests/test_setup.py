"""setup.sh without root, and the offline bundle (setup.sh --bundle / --offline, scripts/bundle.py).

What each test covers, and what it does not:
* test_setup_without_root_*: `bash setup.sh --venv-only` as a user made for the test (useradd; no sudo):
  the apt step is skipped with a warning naming every package envs/rendering.py asks for, and the venv
  is created by that user. `--venv-only` stops there: the pip install of the project that follows in a
  plain run is the same command as a root run's (CI runs that one, `.ci/run`), and is left out for time.
* test_no_apt_*: as root, with a stand-in apt-get that records its calls: `--no-apt` never calls it,
  and a plain run does (so the check can fail).
* test_offline_bundle_small_scale: a bundle of the build requirements only (setuptools, wheel and
  wheel's packaging) and one .deb (libglvnd0), built with the network; then, as the test user in a
  network namespace of its own (`unshare -n`: no network at all), `setup.sh --offline` builds and
  installs the project with `pip install --no-index`, taking everything else from a "node" python whose
  site-packages are this checkout's .venv, and unpacks the .deb without root. Skipped without network.
  The full-size bundle (every wheel the project needs) is built and installed the same way by hand
  (README, "On a GPU node without network").
* test_slim_dm_control_*: dm_control without what `--slim` drops still loads and renders the four
  dm_control domains of the suites; the slimmed wheel is a valid wheel (pip installs it).
* the rest: scripts/bundle.py's pure parts (platform tags, --have listings, the choice of what to bundle).
"""
from __future__ import annotations

import importlib.util
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
USER = "peac-setup-test"
SYSTEM_PYTHON = "/usr/bin/python3"      # a python any user can run (this checkout's may live under /root)
REPO_PARTS = ["setup.sh", "setup.cfg", "setup.py", "pyproject.toml", "README.md", "scripts", "dreamer_peac",
              "envs", "configs"]


def load_bundle():
    spec = importlib.util.spec_from_file_location("bundle", ROOT / "scripts" / "bundle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


bundle = load_bundle()


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def _can_make_users() -> str:
    if os.geteuid() != 0:
        return "needs root (useradd)"
    for tool in ("useradd", "su"):
        if shutil.which(tool) is None:
            return f"{tool} not found"
    probe = subprocess.run([SYSTEM_PYTHON, "-c", "import venv, ensurepip"], capture_output=True)
    if probe.returncode != 0:
        return f"{SYSTEM_PYTHON} has no venv/ensurepip"
    return ""


needs_users = pytest.mark.skipif(bool(_can_make_users()), reason=_can_make_users() or "ok")


@pytest.fixture(scope="module")
def test_user():
    created = subprocess.run(["id", USER], capture_output=True).returncode != 0
    if created:
        subprocess.run(["useradd", "--system", "--no-create-home", "--shell", "/bin/bash", USER], check=True)
    yield USER
    if created:
        subprocess.run(["userdel", USER], capture_output=True)


def scratch(owner: str = "") -> Path:
    """A folder under /tmp that `owner` can write (pytest's tmp_path is root's, mode 700)."""
    d = Path(tempfile.mkdtemp(prefix="peac-setup-"))
    d.chmod(0o755)
    if owner:
        shutil.chown(d, owner)
    return d


def copy_repo(dest: Path, owner: str = "") -> Path:
    dest.mkdir()
    for part in REPO_PARTS:
        src = ROOT / part
        if src.is_dir():
            shutil.copytree(src, dest / part, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(src, dest / part)
    if owner:
        subprocess.run(["chown", "-R", owner, str(dest)], check=True)
    return dest


def as_user(user: str, command: str, cwd: Path, env: dict, timeout: float, prefix=()) -> subprocess.CompletedProcess:
    """`command` run by bash as `user` in `cwd`, with only `env` (and PATH) in its environment."""
    env = dict({"PATH": "/usr/bin:/bin", "HOME": str(cwd)}, **env)
    envs = " ".join(f"{k}={v}" for k, v in env.items())
    return subprocess.run([*prefix, "su", user, "-s", "/bin/bash", "-c", f"cd {cwd} && env -i {envs} {command}"],
                          capture_output=True, text=True, timeout=timeout)


def fake_bin(d: Path) -> Path:
    """apt-get and sudo stand-ins: apt-get records its arguments in d/apt-calls; sudo asks for a password."""
    d.mkdir()
    (d / "apt-get").write_text(f'#!/bin/sh\necho "$@" >> {d}/apt-calls\n')
    (d / "sudo").write_text('#!/bin/sh\necho "sudo: a password is required" >&2\nexit 1\n')
    for f in ("apt-get", "sudo"):
        (d / f).chmod(0o755)
    return d


def reachable(host: str, port: int = 443) -> bool:
    try:
        socket.create_connection((host, port), timeout=5).close()
        return True
    except OSError:
        return False


def rendering_packages() -> list:
    from envs.rendering import APT_PACKAGES
    return sorted({p for pkgs in APT_PACKAGES.values() for p in pkgs.split()})


# ----------------------------------------------------------------------------------------------
# setup.sh without root (issue 27.5)
# ----------------------------------------------------------------------------------------------
@needs_users
def test_setup_without_root_skips_apt_and_makes_the_venv(test_user):
    work = scratch(test_user)
    try:
        repo = copy_repo(work / "repo", test_user)
        bins = fake_bin(work / "bin")
        out = as_user(test_user, "bash setup.sh --venv-only", repo,
                      {"PATH": f"{bins}:/usr/bin:/bin", "PYTHON": SYSTEM_PYTHON}, timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "not root and no password-less sudo" in out.stderr
        for pkg in rendering_packages():                 # the warning names what rendering needs
            assert pkg in out.stderr, (pkg, out.stderr)
        assert not (bins / "apt-calls").exists()          # apt was never tried
        venv_python = repo / ".venv" / "bin" / "python"
        assert venv_python.exists() and (repo / ".venv").owner() == test_user
        ran = as_user(test_user, ".venv/bin/python -c 'import sys; print(sys.prefix)'", repo, {}, timeout=60)
        assert ran.returncode == 0 and ran.stdout.strip().endswith(".venv"), ran.stderr
    finally:
        shutil.rmtree(work, ignore_errors=True)


@pytest.mark.skipif(os.geteuid() != 0, reason="as root: a plain run calls apt-get")
def test_no_apt_skips_apt_on_purpose_and_a_plain_run_calls_it():
    work = scratch()
    try:
        bins = fake_bin(work / "bin")
        env = dict(os.environ, PATH=f"{bins}:/usr/bin:/bin", PYTHON=SYSTEM_PYTHON)
        for name, args in (("no_apt", ["--no-apt"]), ("plain", [])):
            d = work / name
            d.mkdir()
            shutil.copy2(ROOT / "setup.sh", d / "setup.sh")
            (d / ".venv" / "bin").mkdir(parents=True)     # an existing venv: setup.sh keeps it
            (d / ".venv" / "bin" / "python").symlink_to(SYSTEM_PYTHON)
            out = subprocess.run(["bash", "setup.sh", "--venv-only", *args], cwd=d, env=env, capture_output=True,
                                 text=True, timeout=60)
            assert out.returncode == 0, out.stdout + out.stderr
            calls = (bins / "apt-calls").read_text().splitlines() if (bins / "apt-calls").exists() else []
            if name == "no_apt":
                assert calls == [] and "--no-apt" in out.stderr
                assert all(p in out.stderr for p in rendering_packages())
            else:
                assert calls[0].startswith("update") and calls[1].split()[0] == "install", calls
                assert all(p in calls[1].split() for p in rendering_packages()), calls
                assert "warning" not in out.stderr
    finally:
        shutil.rmtree(work, ignore_errors=True)


def test_setup_refuses_unknown_options():
    out = subprocess.run(["bash", str(ROOT / "setup.sh"), "--bogus"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "unknown option --bogus" in out.stderr
    out = subprocess.run(["bash", str(ROOT / "setup.sh"), "--offline", "/no/such/bundle"], capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 2 and "no such folder" in out.stderr


# ----------------------------------------------------------------------------------------------
# the offline bundle, small scale (issue 28)
# ----------------------------------------------------------------------------------------------
@needs_users
@pytest.mark.skipif(shutil.which("apt-get") is None or shutil.which("unshare") is None,
                    reason="needs apt-get (the .deb) and unshare (a namespace without network)")
def test_offline_bundle_small_scale(test_user):
    if not reachable("pypi.org"):
        pytest.skip("no network: pypi.org is unreachable")
    minor = "%d.%d" % sys.version_info[:2]
    system_minor = subprocess.run([SYSTEM_PYTHON, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                                  capture_output=True, text=True).stdout.strip()
    if system_minor != minor:
        pytest.skip(f"{SYSTEM_PYTHON} is {system_minor}, this .venv {minor}: no stand-in node python")
    if subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode != 0:
        pytest.skip("unshare -n is not permitted here")
    work = scratch(test_user)
    try:
        probe = work / "probe"
        probe.mkdir()
        if subprocess.run(["apt-get", "download", "-q", "libglvnd0"], cwd=probe, capture_output=True).returncode:
            pytest.skip("apt-get download libglvnd0 failed (no package index or no network)")
        # 1. the bundle, where there is network
        b = work / "bundle"
        built = subprocess.run(["bash", str(ROOT / "setup.sh"), "--bundle", str(b), "--only", "wheel",
                                "--debs", "libglvnd0"], env=dict(os.environ, PYTHON=sys.executable),
                               capture_output=True, text=True, timeout=180)
        assert built.returncode == 0, built.stdout + built.stderr
        manifest = json.loads((b / "manifest.json").read_text())
        names = sorted(w["name"] for w in manifest["wheels"])
        assert {"setuptools", "wheel"} <= set(names) and "torch" not in names, names
        assert [d["package"] for d in manifest["debs"]] == ["libglvnd0"]
        for e in manifest["wheels"] + manifest["debs"]:
            assert bundle.sha256(b / e["file"]) == e["sha256"]
        assert manifest["total_bytes"] == sum(e["bytes"] for e in manifest["wheels"] + manifest["debs"])
        assert f"({manifest['total_bytes']} bytes)" in built.stdout      # the size is printed
        subprocess.run(["chmod", "-R", "a+rX", str(b)], check=True)
        # the node's python: this checkout's packages (torch, dm_control, ...) behind a python any user runs
        node = work / "node"
        subprocess.run([SYSTEM_PYTHON, "-m", "venv", "--without-pip", str(node)], check=True)
        import site
        main_site = [p for p in site.getsitepackages() if p.startswith(sys.prefix)][0]
        if as_user(test_user, f"test -r {main_site} -a -x {main_site}", work, {}, timeout=60).returncode:
            pytest.skip(f"{test_user} cannot read {main_site} (a folder above this checkout is private, e.g. a "
                        "mktemp -d): the stand-in node python could not see this checkout's packages")
        (node / "lib" / f"python{minor}" / "site-packages" / "checkout.pth").write_text(
            f"import site; site.addsitedir({main_site!r})\n")
        subprocess.run(["chmod", "-R", "a+rX", str(node)], check=True)
        # 2. on the "node": no network, no root
        repo = copy_repo(work / "repo", test_user)
        out = as_user(test_user, f"bash setup.sh --offline {b}", repo,
                      {"PYTHON": str(node / "bin" / "python"), "PIP_CONFIG_FILE": "/dev/null"}, timeout=300,
                      prefix=("unshare", "-n"))
        log = out.stdout + out.stderr
        assert out.returncode == 0, log
        assert "offline: done: torch" in log and "apt is not used" in log
        lib = repo / ".venv" / "egl" / "usr" / "lib"
        dispatch = list(lib.glob("*/libGLdispatch.so.0"))
        assert dispatch and dispatch[0].owner() == test_user, log
        assert (repo / ".venv" / "egl" / "env.sh").is_file()
        where = as_user(test_user, ".venv/bin/python -c 'import dreamer_peac; print(dreamer_peac.__file__)'", repo,
                        {}, timeout=120)
        assert where.stdout.strip().startswith(str(repo)), where.stdout + where.stderr
        # the .deb also unpacks without dpkg (scripts/bundle.py unpack-deb), to the same files
        alt = work / "alt"
        bundle.unpack_deb(b / manifest["debs"][0]["file"], alt)
        unpacked = {p.name: p for p in lib.rglob("*.so*")}
        assert {p.name for p in alt.rglob("*.so*")} <= set(unpacked)
        # beside the .deb's files, setup.sh adds the unversioned names (libGLdispatch.so -> libGLdispatch.so.0)
        extra = set(unpacked) - {p.name for p in alt.rglob("*.so*")}
        assert extra == {"libGLdispatch.so"} and unpacked["libGLdispatch.so"].is_symlink(), extra
    finally:
        shutil.rmtree(work, ignore_errors=True)


# ----------------------------------------------------------------------------------------------
# --slim
# ----------------------------------------------------------------------------------------------
SLIM_DOMAINS = [("walker", "stand"), ("quadruped", "walk"), ("cheetah", "run"), ("humanoid", "stand")]


def test_slim_dm_control_loads_and_renders_the_suites_domains(tmp_path):
    """dm_control as --slim leaves it (a copy of the installed package without SLIM_DROP's parts),
    imported first in a child process: the four domains load, step and render a non-blank frame."""
    import dm_control
    src = Path(dm_control.__file__).parent
    dest = tmp_path / "site"
    for f in src.rglob("*"):
        rel = f.relative_to(src.parent).as_posix()
        if f.is_file() and "__pycache__" not in rel and bundle.slim_keeps("dm-control", rel):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dest / rel)
    assert not (dest / "dm_control" / "locomotion").exists() and (dest / "dm_control" / "suite").is_dir()
    code = f"""
import sys
sys.path.insert(0, {str(dest)!r})
from envs.rendering import ensure_backend
ensure_backend()
import numpy as np
import dm_control
from dm_control import suite
assert dm_control.__file__.startswith({str(dest)!r}), dm_control.__file__
for domain, task in {SLIM_DOMAINS!r}:
    env = suite.load(domain, task, task_kwargs={{"random": 0}})
    ts = env.reset()
    spec = env.action_spec()
    env.step(np.zeros(spec.shape))
    frame = env.physics.render(48, 48, camera_id=0)
    assert frame.shape == (48, 48, 3) and frame.std() > 1, (domain, frame.std())
    print("OK", domain, round(float(frame.std()), 1))
try:
    import dm_control.locomotion
    print("locomotion importable")
except ImportError:
    print("no locomotion")
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    assert [l.split()[1] for l in out.stdout.splitlines() if l.startswith("OK")] == [d for d, _ in SLIM_DOMAINS]
    assert "no locomotion" in out.stdout


def test_slim_wheel_drops_the_parts_and_stays_installable(tmp_path):
    whl = tmp_path / "dm_control-1.0.41-py3-none-any.whl"
    files = {"dm_control/__init__.py": b"", "dm_control/suite/__init__.py": b"X = 1\n",
             "dm_control/suite/dog_assets/skin.msh": b"0" * 1000, "dm_control/locomotion/__init__.py": b"",
             "dm_control/blender/__init__.py": b"", "dm_control/suite/dog.py": b"",
             "dm_control-1.0.41.dist-info/METADATA": b"Metadata-Version: 2.1\nName: dm-control\nVersion: 1.0.41\n",
             "dm_control-1.0.41.dist-info/WHEEL": b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\n"
                                                  b"Tag: py3-none-any\n"}
    import base64, hashlib
    record = "".join(f"{n},sha256={base64.urlsafe_b64encode(hashlib.sha256(d).digest()).rstrip(b'=').decode()},{len(d)}\n"
                     for n, d in files.items()) + "dm_control-1.0.41.dist-info/RECORD,,\n"
    with zipfile.ZipFile(whl, "w") as z:
        for n, d in files.items():
            z.writestr(n, d)
        z.writestr("dm_control-1.0.41.dist-info/RECORD", record)
    info = bundle.slim_wheel(whl)
    assert info["files_dropped"] == 3 and info["bytes_after"] < info["bytes_before"]
    with zipfile.ZipFile(whl) as z:
        names = set(z.namelist())
        rec = z.read("dm_control-1.0.41.dist-info/RECORD").decode()
    assert "dm_control/suite/dog.py" in names and not any("locomotion" in n or "dog_assets" in n or "blender" in n
                                                          for n in names)
    assert "locomotion" not in rec and "dm_control/suite/__init__.py" in rec
    target = tmp_path / "t"
    out = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--target",
                          str(target), str(whl)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert (target / "dm_control" / "suite" / "__init__.py").exists() and not (target / "dm_control" / "locomotion").exists()


# ----------------------------------------------------------------------------------------------
# scripts/bundle.py's pure parts
# ----------------------------------------------------------------------------------------------
def test_platform_tags_cover_older_glibc():
    tags = bundle.expand_platform("manylinux_2_28_x86_64")
    assert tags[0] == "manylinux_2_28_x86_64" and tags[-4] == "manylinux_2_5_x86_64"
    assert {"manylinux2014_x86_64", "manylinux2010_x86_64", "manylinux1_x86_64"} <= set(tags)
    assert "manylinux_2_29_x86_64" not in tags
    assert bundle.expand_platform("manylinux2014_x86_64")[0] == "manylinux_2_17_x86_64"
    assert bundle.expand_platform("macosx_11_0_arm64") == ["macosx_11_0_arm64"]
    assert all(not t.startswith("linux_") for t in bundle.this_machine_platforms())


def test_have_listing():
    have = bundle.parse_have("# a freeze\nnumpy==2.1.3\ntorch==2.5.1+cu121\nOpenCV_Python_Headless==4.10.0.84\n"
                             "-e git+https://x/y#egg=z\nmypkg @ file:///tmp/mypkg\nscipy\n")
    assert have == {"numpy": "2.1.3", "torch": "2.5.1+cu121", "opencv-python-headless": "4.10.0.84",
                    "mypkg": None, "scipy": None}


def _report(*items):
    return {"install": [{"metadata": {"name": n, "version": v, "requires_dist": list(r)}} for n, v, r in items]}


def test_what_is_bundled_and_what_the_node_keeps():
    env = bundle.marker_env("3.12", ["manylinux_2_28_x86_64"])
    report = _report(("dm-control", "1.0.41", ["numpy>=1.9", "scipy", 'h5py; extra == "hdf5"', "lxml"]),
                     ("numpy", "2.3.0", []), ("scipy", "1.14.0", ["numpy>=1.23"]), ("lxml", "5.0", []),
                     ("tensorboard", "2.18", ["grpcio>=1.48", "numpy>=1.12"]), ("grpcio", "1.66", []),
                     ("oldstyle", "1.0", ['tomli; python_version < "3.11"']), ("tomli", "2.0", []))
    reqs = ["dm-control==1.0.41", "numpy>=1.26", "tensorboard", "oldstyle"]
    # the node: numpy 2.1 (satisfies >=1.26), tensorboard (a bare name), no scipy
    pins, reused, replaced = bundle.select(report, reqs, {"numpy": "2.1.0", "tensorboard": None, "torch": "2.5.1"}, env)
    assert set(pins) == {"dm-control", "scipy", "lxml", "oldstyle"}, pins
    assert set(reused) == {"numpy", "tensorboard"} and not replaced     # grpcio: only tensorboard needs it
    assert reused["numpy"][1] == [">=1.23", ">=1.26", ">=1.9"]   # not tensorboard's: the node keeps it
    # a node numpy below what the code needs is replaced by the resolved one, and says so
    pins, reused, replaced = bundle.select(report, reqs, {"numpy": "1.24.0"}, env)
    assert pins["numpy"] == "2.3.0" and replaced["numpy"][:2] == ("1.24.0", "2.3.0") and "grpcio" in pins


def test_project_requirements_and_the_full_extra():
    core = bundle.project_requirements([])
    names = {bundle.canonical(r.split("=")[0].split(">")[0].split("<")[0]) for r in core}
    assert "torch" not in names and {"numpy", "mujoco", "dm-control", "gymnasium", "omegaconf"} <= names
    assert not names & {"robosuite", "ray", "opencv-python", "wandb"}        # extras, not the core
    assert "numpy>=1.26" in core                                             # numpy 2.x allowed
    assert {"pytest", "pytest-timeout"} <= set(bundle.project_requirements(["dev"]))
    assert bundle.build_requirements() == ["setuptools>=64", "wheel"]
    # `bash setup.sh` installs .[full,dev]: the pins this project is tested with
    import configparser
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    full = cfg.get("options.extras_require", "full").split()
    assert {"torch==2.13.0", "numpy==1.26.4", "robosuite==1.5.2", "ray==2.60.0"} <= set(full)
    assert "'.[full,dev]'" in (ROOT / "setup.sh").read_text()
    with pytest.raises(bundle.BundleError, match="setup.cfg has the extras"):
        bundle.project_requirements(["nope"])


def test_a_requirement_with_only_an_sdist_is_named_and_only_a_pure_wheel_is_kept(tmp_path, monkeypatch):
    """The resolver's 'No matching distribution' line names the requirement to build from its sdist; the
    wheel built from it is kept only when pure Python (the same file on every machine)."""
    out = ("ERROR: Could not find a version that satisfies the requirement rliable==1.2.0 (from versions: 1.0.8)\n"
           "ERROR: No matching distribution found for rliable==1.2.0\n")
    assert bundle.NO_MATCH.search(out).group(1) == "rliable==1.2.0"
    assert bundle.NO_MATCH.search("No matching distribution found for foo_bar").group(1) == "foo_bar"
    assert bundle.PURE_WHEEL.search("rliable-1.2.0-py3-none-any.whl")
    assert bundle.PURE_WHEEL.search("six-1.17.0-py2.py3-none-any.whl")
    assert not bundle.PURE_WHEEL.search("numpy-2.4.6-cp311-cp311-linux_x86_64.whl")

    def fake_pip(*args, quiet=True):               # `pip wheel` built a platform wheel from the sdist
        d = Path(args[args.index("--wheel-dir") + 1])
        (d / "fastthing-1.0-cp311-cp311-linux_x86_64.whl").write_bytes(b"")
        return subprocess.CompletedProcess(args, 0, "", "")
    monkeypatch.setattr(bundle, "pip", fake_pip)
    with pytest.raises(bundle.BundleError, match="not a pure-Python"):
        bundle.build_pure_wheel("fastthing==1.0", tmp_path / "w")
    assert not (tmp_path / "w").exists()
