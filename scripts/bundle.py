#!/usr/bin/env python3
"""The offline bundle: every wheel the project needs that a target machine lacks, the EGL user-space
.deb files, and a manifest, for a machine that reaches no package index (a cluster's GPU node).

Built where there is network (a login node), installed where there is none:

    bash setup.sh --bundle DIR [--python-version 3.12] [--platform manylinux_2_28_x86_64] [--slim]
                               [--have node.txt] [--extras dev] [--debs PKG,...|--no-debs]
    bash setup.sh --offline DIR          # on the node, in a copy of this repository

(`setup.sh --bundle` runs `python3 scripts/bundle.py build ...`; the options are the same.)

What goes in:
* the project's own requirements (setup.cfg `install_requires`, the `--extras` named, and the build
  requirements of pyproject.toml, which `pip install --no-index` needs to build the project), resolved
  for the target's Python and platform with pip's resolver (`pip install --dry-run --report`), then
  downloaded one by one with `pip download --only-binary=:all: --no-deps --platform ... --python-version
  ...`, so a wheel is never built here for a machine it was not built for; a requirement that the index
  has only as an sdist (rliable 1.2.0) is built here into a wheel only when that wheel is pure Python
  (py3-none-any, the same file on every machine; the manifest's `built_from_sdist`), else it is an error;
* minus what the target already has: torch is never bundled (the node's CUDA torch is used, a CUDA wheel
  is GBs), and `--have FILE` (the node's `python -m pip list --format=freeze`) names the rest. A package
  the node has is left out, with everything only it needs, when the node's version satisfies every
  requirement on it in the resolved set; otherwise the bundle carries the resolved version and says so;
* `--slim`: dm_control's wheel without the parts that no suite of this project loads (SLIM_DROP:
  `locomotion/` (the CMU humanoid, soccer, mazes), `suite/dog_assets/` (the dog domain's meshes and
  textures: `suite.load("dog", ...)` fails on a slim install) and `blender/`); the wheel keeps its name
  and version, its RECORD lists only what it holds, and the manifest says what was dropped;
* the EGL/GLVND user-space libraries as .deb files (`apt-get download`, no root needed): DEFAULT_DEBS.
  They come from this machine's distribution (the manifest names it); `setup.sh --offline` unpacks them
  with `dpkg -x` (or, without dpkg, with this script's `unpack-deb`) into `.venv/egl`, never into the
  system, so no root is needed there either.

The manifest (DIR/manifest.json) lists every file with its size and sha256, the target, what was reused
from the node and why, and what --slim dropped; the total size is printed at the end.
"""
from __future__ import annotations

import argparse
import configparser
import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Set, Tuple

ROOT = Path(__file__).resolve().parent.parent

# never bundled: the node's own torch is used (a CUDA build of it is several GB)
NEVER_BUNDLED = ("torch",)

# the files --slim drops from dm_control's wheel: nothing under envs/ loads them (the suites use
# dm_control.suite's walker, quadruped, cheetah, humanoid, ... and envs/morph.py's MJCF edits)
SLIM_DROP: Dict[str, Tuple[str, ...]] = {
    "dm-control": ("dm_control/locomotion/", "dm_control/suite/dog_assets/", "dm_control/blender/"),
}

# EGL through GLVND: the dispatch libraries (libEGL.so.1, libOpenGL.so.0, libGL.so.1, libGLX.so.0,
# libGLESv2.so.2, libGLdispatch.so.0). The vendor library that talks to the GPU (libEGL_nvidia.so.0)
# comes with the NVIDIA driver, never from here.
DEFAULT_DEBS = ("libegl1", "libglvnd0", "libopengl0", "libgl1", "libglx0", "libgles2")


class BundleError(RuntimeError):
    """A bundle cannot be built or read; the message says why."""


# ----------------------------------------------------------------------------------------------
# Names, requirements, platforms
# ----------------------------------------------------------------------------------------------
def canonical(name: str) -> str:
    """PEP 503 normalised project name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _packaging():
    """packaging's requirements/markers/specifiers/tags: the installed one, else pip's vendored copy."""
    try:
        from packaging import markers, requirements, specifiers, tags, version  # type: ignore
    except ImportError:
        from pip._vendor.packaging import markers, requirements, specifiers, tags, version  # type: ignore
    return requirements, markers, specifiers, tags, version


def project_requirements(extras: Sequence[str], root: Path = ROOT) -> List[str]:
    """setup.cfg's install_requires + the named extras, without NEVER_BUNDLED. Unknown extras are an error."""
    cfg = configparser.ConfigParser()
    cfg.read(root / "setup.cfg")
    lines = lambda text: [l.strip() for l in text.splitlines() if l.strip() and not l.strip().startswith("#")]
    reqs = lines(cfg.get("options", "install_requires"))
    known = dict(cfg.items("options.extras_require")) if cfg.has_section("options.extras_require") else {}
    bad = [e for e in extras if e not in known]
    if bad:
        raise BundleError(f"--extras {','.join(bad)}: setup.cfg has the extras {', '.join(sorted(known))}")
    for e in extras:
        reqs += lines(known[e])
    Requirement = _packaging()[0].Requirement
    return [r for r in reqs if canonical(Requirement(r).name) not in NEVER_BUNDLED]


def build_requirements(root: Path = ROOT) -> List[str]:
    """pyproject.toml's [build-system] requires: `pip install --no-index` of the project installs them
    into an isolated build environment, which sees nothing of the node's packages."""
    text = (root / "pyproject.toml").read_text()
    m = re.search(r"^requires\s*=\s*\[(.*?)\]", text, re.S | re.M)
    return re.findall(r"[\"']([^\"']+)[\"']", m.group(1)) if m else []


def parse_have(text: str) -> Dict[str, Optional[str]]:
    """A `pip freeze` / `pip list --format=freeze` listing -> {canonical name: version or None}.
    Lines `name==version`, `name @ url` (no version), a bare `name`; comments and `-e` lines are skipped.
    A local version label (2.5.1+cu121) is kept: it matches a requirement on 2.5.1 (PEP 440)."""
    out: Dict[str, Optional[str]] = {}
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or line.startswith("-"):
            continue
        m = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[[^\]]*\])?\s*(?:===?\s*([^\s;]+))?", line)
        if not m:
            continue
        out[canonical(m.group(1))] = m.group(2) if "==" in line else None
    return out


def expand_platform(tag: str) -> List[str]:
    """pip's --platform takes exact tags; a wheel built for an older glibc runs on a newer one.
    manylinux_2_28_x86_64 -> manylinux_2_28 ... manylinux_2_5 and the legacy aliases manylinux2014
    (2_17), manylinux2010 (2_12), manylinux1 (2_5); any other tag stays as it is."""
    legacy = {"manylinux2014": (2, 17), "manylinux2010": (2, 12), "manylinux1": (2, 5)}
    m = re.match(r"^manylinux_(\d+)_(\d+)_(.+)$", tag)
    n = re.match(r"^(manylinux2014|manylinux2010|manylinux1)_(.+)$", tag)
    if n:
        major, minor = legacy[n.group(1)]
        arch = n.group(2)
    elif m:
        major, minor, arch = int(m.group(1)), int(m.group(2)), m.group(3)
    else:
        return [tag]
    if major != 2:
        return [tag]
    out = [f"manylinux_2_{y}_{arch}" for y in range(minor, 4, -1)]
    out += [f"{name}_{arch}" for name, (_, y) in legacy.items() if y <= minor]
    return out


def this_machine_platforms() -> List[str]:
    """The portable platform tags this interpreter installs (manylinux_2_36 ... for glibc 2.36): not `any`,
    and not `linux_x86_64`, the tag of wheels built on one machine for that machine."""
    tags = _packaging()[3]
    seen: List[str] = []
    for t in tags.sys_tags():
        if t.platform != "any" and not t.platform.startswith("linux_") and t.platform not in seen:
            seen.append(t.platform)
    return seen


def target_args(python_version: str, platforms: Sequence[str]) -> List[str]:
    """pip's target options for a CPython of `python_version` on `platforms`."""
    nodot = python_version.replace(".", "")
    args = ["--only-binary=:all:", "--python-version", python_version, "--implementation", "cp",
            "--abi", f"cp{nodot}", "--abi", "abi3", "--abi", "none"]
    for p in platforms:
        args += ["--platform", p]
    return args


def marker_env(python_version: str, platforms: Sequence[str]) -> Dict[str, str]:
    """The PEP 508 marker environment of the target (CPython on Linux, or the platform's OS)."""
    major, minor = python_version.split(".")[:2]
    plat = platforms[0] if platforms else ""
    machine = re.sub(r"^(manylinux|musllinux)(_\d+_\d+|\d+)?_|^linux_", "", plat) or "x86_64"
    linux = plat.startswith(("manylinux", "musllinux", "linux"))
    return dict(python_version=f"{major}.{minor}", python_full_version=f"{major}.{minor}.0",
                implementation_name="cpython", implementation_version=f"{major}.{minor}.0",
                platform_python_implementation="CPython", os_name="posix",
                sys_platform="linux" if linux else sys.platform, platform_system="Linux" if linux else "",
                platform_machine=machine, platform_release="", platform_version="", extra="")


# ----------------------------------------------------------------------------------------------
# Resolution and the set to bundle
# ----------------------------------------------------------------------------------------------
def pip(*args: str, quiet: bool = True) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "pip", *args]
    return subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


PURE_WHEEL = re.compile(r"-py(2\.py)?3-none-any\.whl$")
NO_MATCH = re.compile(r"No matching distribution found for ([A-Za-z0-9][A-Za-z0-9_.\-]*(?:[<>=!~]=?[^\s;,]+)?)")


def build_pure_wheel(spec: str, dest: Path) -> Path:
    """A requirement that has only an sdist on the index (rliable 1.2.0, for one): its wheel, built here,
    put in `dest`. Kept only if it is pure Python (py3-none-any: the same file on every machine); an sdist
    that builds a platform wheel is an error, as a wheel built here would be for this machine only."""
    name = re.split(r"[<>=!~]", spec, 1)[0]
    with tempfile.TemporaryDirectory() as tmp:
        proc = pip("wheel", "--no-deps", "--no-binary", name, "--wheel-dir", tmp, spec)
        if proc.returncode != 0:
            raise BundleError(f"{spec} has no wheel for the target, and building one from its sdist failed:\n"
                              + proc.stdout.strip()[-1500:])
        built = sorted(Path(tmp).glob("*.whl"))
        if len(built) != 1 or not PURE_WHEEL.search(built[0].name):
            raise BundleError(f"{spec} has no wheel for the target, and its sdist builds "
                              f"{[b.name for b in built]}, not a pure-Python (py3-none-any) wheel: build it on a "
                              "machine like the node and pass it with --find-links")
        dest.mkdir(parents=True, exist_ok=True)
        return Path(shutil.copy(built[0], dest))


def resolve(reqs: Sequence[str], python_version: str, platforms: Sequence[str],
            constraints: Dict[str, str], local: Optional[Path] = None, log=print) -> Tuple[dict, bool]:
    """pip's resolution of `reqs` for the target (nothing installed, nothing downloaded but metadata).
    Tries with the node's versions as constraints first; if that cannot be resolved, without. A
    requirement with no wheel on the index gets one built from its sdist into `local` when it is pure
    Python (`build_pure_wheel`), and the resolution is tried again with `local` as a find-links folder.
    -> (pip's installation report, whether the constraints held)."""
    built: Set[str] = set()
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        cons = Path(tmp) / "node-constraints.txt"
        cons.write_text("".join(f"{n}=={v.split('+')[0]}\n" for n, v in sorted(constraints.items())))
        while True:
            base = ["install", "--dry-run", "--ignore-installed", "--quiet", "--target", str(Path(tmp) / "t"),
                    "--report", str(report), *target_args(python_version, platforms)]
            if local is not None and local.is_dir():
                base += ["--find-links", str(local)]
            attempts = [(["-c", str(cons)], True)] if constraints else []
            attempts.append(([], False))
            err, missing = "", None
            for extra, constrained in attempts:
                proc = pip(*base, *extra, *reqs)
                if proc.returncode == 0:
                    return json.loads(report.read_text()), constrained
                err = proc.stdout.strip()[-1500:]
                m = NO_MATCH.search(proc.stdout)
                missing = missing or (m.group(1) if m else None)
            if local is None or missing is None or missing in built:
                break
            wheel = build_pure_wheel(missing, local)
            built.add(missing)
            log(f"{missing}: no wheel on the index; built the pure-Python {wheel.name} from its sdist")
        raise BundleError(f"pip could not resolve the requirements for Python {python_version} on "
                          f"{platforms[0] if platforms else '?'}:\n{err}")


def select(report: dict, reqs: Sequence[str], have: Dict[str, Optional[str]], env: Dict[str, str]):
    """Walk the resolved set from `reqs`, not into what the node has where its version satisfies every
    requirement on it: those of `reqs` and of the packages the bundle carries (a package the node keeps
    brings its own requirements, met on the node already). Repeated until the bundled set is stable.
    -> (bundle: {name: version}, reused: {name: (node version, specs)},
        replaced: {name: (node version, resolved version, specs)})."""
    requirements, _, specifiers, _, version = _packaging()
    items = {canonical(i["metadata"]["name"]): i for i in report["install"]}
    Node = Tuple[str, frozenset]

    def deps(node: Node) -> List[Tuple[Node, str]]:
        name, extras = node
        out = []
        for text in items[name]["metadata"].get("requires_dist") or []:
            r = requirements.Requirement(text)
            if r.marker is not None and not any(r.marker.evaluate(dict(env, extra=e)) for e in (sorted(extras) or [""])):
                continue
            if canonical(r.name) in items:
                out.append(((canonical(r.name), frozenset(r.extras)), str(r.specifier)))
        return out

    roots: List[Tuple[Node, str]] = []
    for text in reqs:
        r = requirements.Requirement(text)
        if (r.marker is None or r.marker.evaluate(env)) and canonical(r.name) in items:
            roots.append(((canonical(r.name), frozenset(r.extras)), str(r.specifier)))

    def satisfied(name: str, wanted: Set[str]) -> bool:
        if name in NEVER_BUNDLED:
            return True
        if name not in have:
            return False
        if have[name] is None:
            return True                  # a bare name in --have: taken as satisfying
        try:
            ver = version.Version(have[name])
        except version.InvalidVersion:
            return False
        return all(specifiers.SpecifierSet(s).contains(ver, prereleases=True) for s in wanted)

    bundled: Set[str] = set()
    while True:
        specs: Dict[str, Set[str]] = {}
        for node, spec in roots:
            specs.setdefault(node[0], set()).add(spec)
        walked: Set[Node] = set()
        todo = [n for n, _ in roots]
        while todo:                              # the requirements of what the bundle carries
            node = todo.pop()
            if node in walked or node[0] not in bundled:
                continue
            walked.add(node)
            for dep, spec in deps(node):
                specs.setdefault(dep[0], set()).add(spec)
                todo.append(dep)
        new: Set[str] = set()
        walked = set()
        todo = [n for n, _ in roots]
        while todo:
            node = todo.pop()
            if node in walked:
                continue
            walked.add(node)
            if satisfied(node[0], specs.get(node[0], set())):
                continue
            new.add(node[0])
            todo.extend(d for d, _ in deps(node))
        if new == bundled:
            break
        bundled = new
    bundle = {n: items[n]["metadata"]["version"] for n in sorted(bundled)}
    wanted = lambda n: sorted(s for s in specs.get(n, set()) if s)
    reused = {n: (have.get(n), wanted(n)) for n in specs if n not in bundled}
    replaced = {n: (have[n], bundle[n], wanted(n)) for n in bundled if n in have}
    return bundle, reused, replaced


# ----------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------
def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def wheel_name(filename: str) -> str:
    return canonical(filename.split("-")[0])


def slim_keeps(project: str, path: str) -> bool:
    """Whether --slim keeps `path` (a path inside the wheel) of `project`."""
    return not any(path.startswith(p) for p in SLIM_DROP.get(canonical(project), ()))


def slim_wheel(path: Path) -> dict:
    """Rewrite the wheel at `path` without SLIM_DROP's parts (and their RECORD lines), in place.
    -> {"dropped": [prefixes], "files_dropped": n, "bytes_before": b, "bytes_after": b}."""
    project = wheel_name(path.name)
    before = path.stat().st_size
    tmp = path.with_suffix(".slim")
    dropped = 0
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if not slim_keeps(project, info.filename):
                dropped += 1
                continue
            data = src.read(info.filename)
            if info.filename.endswith(".dist-info/RECORD"):
                rows = data.decode().splitlines()
                data = "".join(r + "\n" for r in rows if r and slim_keeps(project, r.split(",", 1)[0])).encode()
            dst.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)
    tmp.replace(path)
    return dict(dropped=list(SLIM_DROP.get(project, ())), files_dropped=dropped, bytes_before=before,
                bytes_after=path.stat().st_size)


def download_wheels(pins: Dict[str, str], dest: Path, python_version: str, platforms: Sequence[str]) -> None:
    """The wheels of `pins` into `dest` (wheels built from sdists are in `dest` already: its find-links)."""
    if not pins:
        return
    proc = pip("download", "--no-deps", "--quiet", "--dest", str(dest), *target_args(python_version, platforms),
               "--find-links", str(dest), *[f"{n}=={v}" for n, v in sorted(pins.items())])
    if proc.returncode != 0:
        raise BundleError("pip download failed:\n" + proc.stdout.strip()[-1500:])
    got = {wheel_name(p.name) for p in dest.glob("*.whl")}
    missing = sorted(set(pins) - got)
    if missing:
        raise BundleError(f"pip download left out {', '.join(missing)} (no wheel for the target?)")


def download_debs(packages: Sequence[str], dest: Path) -> None:
    if shutil.which("apt-get") is None:
        raise BundleError("apt-get not found: the EGL .deb files cannot be downloaded here (use --no-debs, "
                          "or build the bundle on a Debian/Ubuntu machine)")
    proc = subprocess.run(["apt-get", "download", "-q", *packages], cwd=dest, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    missing = [p for p in packages if not list(dest.glob(f"{p}_*.deb"))]
    if proc.returncode != 0 or missing:
        raise BundleError(f"apt-get download {' '.join(packages)} failed (missing: {', '.join(missing) or '-'}; "
                          f"is the package index there? apt-get update):\n{proc.stdout.strip()[-800:]}")


def deb_fields(path: Path) -> Dict[str, str]:
    """Package / Version / Architecture of a .deb file (dpkg-deb when present, else read here)."""
    if shutil.which("dpkg-deb"):
        out = subprocess.run(["dpkg-deb", "-f", str(path), "Package", "Version", "Architecture"],
                             stdout=subprocess.PIPE, text=True).stdout
    else:
        control = _deb_member(path, "control.tar")
        with tarfile.open(fileobj=io.BytesIO(control)) as tar:
            member = next(m for m in tar.getmembers() if m.name.lstrip("./") == "control")
            out = tar.extractfile(member).read().decode()
    fields = dict(re.findall(r"^(\w[\w-]*): (.*)$", out, re.M))
    return {k.lower(): fields.get(k, "") for k in ("Package", "Version", "Architecture")}


def _deb_member(path: Path, prefix: str) -> bytes:
    """The first member of the .deb ar archive whose name starts with `prefix` (control.tar.*, data.tar.*)."""
    with open(path, "rb") as f:
        if f.read(8) != b"!<arch>\n":
            raise BundleError(f"{path} is not a .deb (ar) archive")
        while True:
            header = f.read(60)
            if len(header) < 60:
                raise BundleError(f"{path} has no {prefix}* member")
            name, size = header[:16].decode().strip().rstrip("/"), int(header[48:58].decode().strip())
            data = f.read(size)
            if size % 2:
                f.read(1)
            if name.startswith(prefix):
                if name.endswith(".zst"):
                    raise BundleError(f"{path}: {name} is zstd-compressed; unpack it with dpkg -x")
                return data


def unpack_deb(path: Path, prefix: Path) -> None:
    """`dpkg -x` without dpkg: the data.tar.* of a .deb into `prefix` (xz, gzip, bzip2 or plain)."""
    data = _deb_member(path, "data.tar")
    prefix.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        for m in tar.getmembers():
            target = (prefix / m.name).resolve()
            if not str(target).startswith(str(prefix.resolve())):
                raise BundleError(f"{path}: member {m.name} points outside the prefix")
        tar.extractall(prefix)


def distribution() -> str:
    try:
        text = Path("/etc/os-release").read_text()
        return dict(re.findall(r'^(\w+)="?([^"\n]*)"?$', text, re.M)).get("PRETTY_NAME", "unknown")
    except OSError:
        return "unknown"


def mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


# ----------------------------------------------------------------------------------------------
# build
# ----------------------------------------------------------------------------------------------
def build(out: Path, python_version: str, platforms: Sequence[str], slim: bool, have_file: Optional[Path],
          extras: Sequence[str], only: Sequence[str], debs: Sequence[str], log=print) -> dict:
    t0 = time.time()
    if out.exists() and any(out.iterdir()):
        raise BundleError(f"{out} exists and is not empty: give a new folder")
    if not re.fullmatch(r"3\.\d+", python_version):
        raise BundleError(f"--python-version {python_version!r}: give MAJOR.MINOR, e.g. 3.12")
    have = parse_have(have_file.read_text()) if have_file else {}
    if have_file and "torch" not in have:
        log(f"warning: {have_file} lists no torch: the bundle never carries torch; install a CUDA torch on "
            "the node first")
    runtime = list(only) if only else project_requirements(extras)
    build_reqs = build_requirements()
    reqs = runtime + build_reqs
    env = marker_env(python_version, platforms)
    log(f"resolving {len(reqs)} requirements for CPython {python_version} on {platforms[0]}"
        f"{' (+%d older tags)' % (len(platforms) - 1) if len(platforms) > 1 else ''} ...")
    constraints = {n: v for n, v in have.items() if v}
    wheels_dir, debs_dir = out / "wheels", out / "debs"
    report, constrained = resolve(reqs, python_version, platforms, constraints, local=wheels_dir, log=log)
    from_sdist = sorted(wheel_name(p.name) for p in wheels_dir.glob("*.whl")) if wheels_dir.is_dir() else []
    if constraints and not constrained:
        log("note: the node's versions (--have) could not all be kept; resolved without them, and each "
            "package the node has is checked against the resolved requirements")
    pins, reused, replaced = select(report, runtime, have, env)
    # the build requirements and theirs, whatever the node has: pip's isolated build env sees none of it
    build_pins, _, _ = select(report, build_reqs, {}, env)
    pins.update(build_pins)
    for n in build_pins:
        reused.pop(n, None)
    wheels_dir.mkdir(parents=True, exist_ok=True)
    for p in wheels_dir.glob("*.whl"):          # built from an sdist but not in the final set
        if wheel_name(p.name) not in pins:
            p.unlink()
    log(f"downloading {len(pins)} wheels (the node has {len(reused)} of the requirements) ...")
    download_wheels(pins, wheels_dir, python_version, platforms)
    wheels = []
    for p in sorted(wheels_dir.glob("*.whl")):
        entry = dict(file=f"wheels/{p.name}", name=wheel_name(p.name), version=pins.get(wheel_name(p.name)))
        if slim and wheel_name(p.name) in SLIM_DROP:
            entry["slim"] = slim_wheel(p)
            log(f"--slim: {p.name} without {', '.join(entry['slim']['dropped'])} "
                f"({mib(entry['slim']['bytes_before'])} -> {mib(entry['slim']['bytes_after'])})")
        entry.update(bytes=p.stat().st_size, sha256=sha256(p))
        wheels.append(entry)
    deb_entries = []
    if debs:
        debs_dir.mkdir()
        log(f"downloading {len(debs)} .deb files ({' '.join(debs)}) ...")
        download_debs(debs, debs_dir)
        for p in sorted(debs_dir.glob("*.deb")):
            deb_entries.append(dict(file=f"debs/{p.name}", **deb_fields(p), bytes=p.stat().st_size, sha256=sha256(p)))
    total = sum(e["bytes"] for e in wheels + deb_entries)
    manifest = dict(
        format=1, project="dreamer-peac", created=time.strftime("%Y-%m-%d %H:%M:%S %z"),
        target=dict(python_version=python_version, implementation="cp", platforms=list(platforms)),
        requirements=reqs, extras=list(extras) if not only else [], only=list(only),
        slim=dict(enabled=slim, dropped={k: list(v) for k, v in SLIM_DROP.items()} if slim else {}),
        never_bundled=list(NEVER_BUNDLED), have_file=str(have_file) if have_file else None,
        reused={n: dict(node_version=v, required=s) for n, (v, s) in sorted(reused.items())},
        replaced={n: dict(node_version=a, bundled=b, required=s) for n, (a, b, s) in sorted(replaced.items())},
        wheels=wheels, built_from_sdist=[n for n in from_sdist if n in pins], debs=deb_entries, debs_from=distribution() if debs else None, total_bytes=total,
        pip=pip("--version").stdout.strip())
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    for n, (a, b, s) in sorted(replaced.items()):
        log(f"note: the node's {n} {a} does not satisfy {' '.join(s) or '?'}: the bundle carries {n} {b}")
    biggest = sorted(wheels + deb_entries, key=lambda e: -e["bytes"])[:5]
    log("largest: " + ", ".join(f"{Path(e['file']).name} {mib(e['bytes'])}" for e in biggest))
    log(f"bundle {out}: {len(wheels)} wheels ({mib(sum(e['bytes'] for e in wheels))}), {len(deb_entries)} debs "
        f"({mib(sum(e['bytes'] for e in deb_entries))}); total {mib(total)} ({total} bytes), "
        f"for CPython {python_version} on {platforms[0]}{', slim' if slim else ''}; {time.time() - t0:.0f} s")
    return manifest


# ----------------------------------------------------------------------------------------------
# checks for --offline
# ----------------------------------------------------------------------------------------------
def check(bundle: Path, python: Optional[str] = None) -> dict:
    """The bundle's manifest, after checking its files and that `python` (default: this one) is the
    target's version. -> the manifest."""
    mf = bundle / "manifest.json"
    if not mf.is_file():
        raise BundleError(f"{bundle} holds no manifest.json: not a bundle made by `setup.sh --bundle`")
    manifest = json.loads(mf.read_text())
    for e in manifest["wheels"] + manifest["debs"]:
        p = bundle / e["file"]
        if not p.is_file() or p.stat().st_size != e["bytes"]:
            raise BundleError(f"{p}: missing or not the size the manifest gives ({e['bytes']} bytes)")
    if python:
        have = subprocess.run([python, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                              stdout=subprocess.PIPE, text=True).stdout.strip()
        want = manifest["target"]["python_version"]
        if have != want:
            raise BundleError(f"the bundle is for Python {want}, {python} is Python {have}: rebuild it with "
                              f"--python-version {have}, or give PYTHON=<a python{want}>")
    return manifest


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="setup.sh --bundle", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="download a bundle into DIR")
    b.add_argument("dir", type=Path)
    b.add_argument("--python-version", default="%d.%d" % sys.version_info[:2],
                   help="the target's Python, MAJOR.MINOR (default: this one's, %(default)s)")
    b.add_argument("--platform", action="append",
                   help="the target's platform tag, e.g. manylinux_2_28_x86_64 (older manylinux tags are added); "
                        "repeatable; default: this machine's")
    b.add_argument("--slim", action="store_true",
                   help="drop dm_control's " + ", ".join(p.split("/", 1)[1] for p in SLIM_DROP["dm-control"]) +
                        " (no suite here loads them)")
    b.add_argument("--have", type=Path, metavar="FILE",
                   help="the node's `python -m pip list --format=freeze`: what it has is not bundled where its "
                        "version satisfies the requirements (torch never is)")
    b.add_argument("--extras", default="dev",
                   help="setup.cfg extras to bundle besides the core, comma-separated (default: dev, for pytest)")
    b.add_argument("--only", default="",
                   help="bundle only these requirements (comma-separated) and the build requirements, not the "
                        "project's (a small bundle, for a test)")
    b.add_argument("--debs", default=",".join(DEFAULT_DEBS), help="the .deb packages (default: %(default)s)")
    b.add_argument("--no-debs", action="store_true", help="no .deb files")
    c = sub.add_parser("check", help="check a bundle against its manifest and a python; print one field")
    c.add_argument("dir", type=Path)
    c.add_argument("--python")
    c.add_argument("--field", choices=["extras", "only", "python_version", "summary"], default="summary")
    u = sub.add_parser("unpack-deb", help="dpkg -x without dpkg")
    u.add_argument("deb", type=Path)
    u.add_argument("prefix", type=Path)
    args = p.parse_args(argv)
    try:
        if args.cmd == "build":
            if args.have and not args.have.is_file():
                raise BundleError(f"--have {args.have}: no such file")
            platforms: List[str] = []
            for tag in args.platform or []:
                platforms += [t for t in expand_platform(tag) if t not in platforms]
            platforms = platforms or this_machine_platforms()
            build(args.dir, args.python_version, platforms, args.slim, args.have,
                  [e for e in args.extras.split(",") if e], [r for r in args.only.split(",") if r],
                  [] if args.no_debs else [d for d in args.debs.split(",") if d])
        elif args.cmd == "check":
            m = check(args.dir, args.python)
            if args.field == "extras":
                print(",".join(m["extras"]))
            elif args.field == "only":
                print(",".join(m["only"]))
            elif args.field == "python_version":
                print(m["target"]["python_version"])
            else:
                print(f"bundle {args.dir}: {len(m['wheels'])} wheels, {len(m['debs'])} debs, {mib(m['total_bytes'])}, "
                      f"CPython {m['target']['python_version']} on {m['target']['platforms'][0]}"
                      f"{', slim' if m['slim']['enabled'] else ''}; made {m['created']}")
        else:
            unpack_deb(args.deb, args.prefix)
    except BundleError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
