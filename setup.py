"""Everything else is in setup.cfg. This file only ships the YAML presets.

configs/ stays at the repository root, where users read and edit the presets. A wheel (a plain
`pip install .`) maps it into the package as `dreamer_peac/configs/`, through `package_dir`, so an
installed copy finds its presets without the source tree (dreamer_peac.config.CONFIG_DIR looks there
first). setup.cfg cannot add this mapped package next to `packages = find:`, hence this file.
"""
from pathlib import Path

from setuptools import find_packages, setup

HERE = Path(__file__).resolve().parent
# dreamer_peac.configs and one package per folder below it (method/, preset/, suite/, ddpg/preset/, ...):
# data only
CONFIG_PACKAGES = {"dreamer_peac.configs": "configs"}
CONFIG_PACKAGES.update({"dreamer_peac.configs." + ".".join(d.relative_to(HERE / "configs").parts):
                        d.relative_to(HERE).as_posix()
                        for d in sorted((HERE / "configs").rglob("*")) if d.is_dir()
                        and not any(part.startswith(".") for part in d.relative_to(HERE).parts)})

setup(
    packages=find_packages(include=["dreamer_peac*", "envs*"]) + list(CONFIG_PACKAGES),
    package_dir=CONFIG_PACKAGES,
    package_data={name: ["*.yaml"] for name in CONFIG_PACKAGES},
)
