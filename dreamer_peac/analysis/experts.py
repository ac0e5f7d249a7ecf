"""Expert returns per (suite, task), the denominators of normalised scores (configs/experts.yaml).

    experts:            suite -> task -> return, or {return, source, status}; task "*" is the suite default
      walker_mass: {stand: 1000.0, walk: {return: 500.0, source: urlb, status: unverified}}
    sources:            short name -> citation

A return of null means no expert is known (status placeholder by default): that task is reported raw.
status: verified (default for a number) | unverified (used, with a warning to check it) | placeholder.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional

import yaml

from ..config import CONFIG_DIR
from .runs import ReportError

DEFAULT_EXPERTS = CONFIG_DIR / "experts.yaml"  # shipped in a wheel too (setup.py)


@dataclass
class Expert:
    value: Optional[float]
    source: str = ""
    status: str = "verified"


@dataclass
class Experts:
    table: Dict[str, Dict[str, Expert]]
    sources: Dict[str, str]
    path: Optional[Path] = None

    def get(self, suite: str, task: str) -> Optional[Expert]:
        tasks = self.table.get(suite, {})
        return tasks.get(task, tasks.get("*"))

    def value(self, suite: str, task: str) -> Optional[float]:
        e = self.get(suite, task)
        return None if e is None else e.value


def parse_experts(data: object, where: str = "experts file") -> Experts:
    """Validate the YAML structure (see configs/experts.yaml) into an Experts table."""
    if not isinstance(data, dict) or not isinstance(data.get("experts"), dict):
        raise ReportError(f"{where}: expected a mapping with an 'experts:' section (suite -> task -> return)")
    sources = {str(k): str(v) for k, v in (data.get("sources") or {}).items()}
    table: Dict[str, Dict[str, Expert]] = {}
    for suite, tasks in data["experts"].items():
        if not isinstance(tasks, dict):
            raise ReportError(f"{where}: experts.{suite} must map task names to returns")
        table[str(suite)] = {}
        for task, entry in tasks.items():
            if isinstance(entry, dict):
                if "return" not in entry:
                    raise ReportError(f"{where}: experts.{suite}.{task} has no 'return' key")
                raw, source, status = entry["return"], str(entry.get("source", "")), entry.get("status")
            else:
                raw, source, status = entry, "", None
            if raw is None:
                value = None
                status = status or "placeholder"
            else:
                try:
                    value = float(raw)
                except (TypeError, ValueError):
                    raise ReportError(f"{where}: experts.{suite}.{task} = {raw!r} is not a number") from None
                if not math.isfinite(value) or value <= 0:
                    raise ReportError(f"{where}: experts.{suite}.{task} = {value} must be a positive number")
                status = status or "verified"
            if status not in ("verified", "unverified", "placeholder"):
                raise ReportError(f"{where}: experts.{suite}.{task}: status {status!r} is not one of "
                                  f"verified / unverified / placeholder")
            table[str(suite)][str(task)] = Expert(value, sources.get(source, source), str(status))
    return Experts(table, sources)


def load_experts(path: Optional[Path] = None) -> Experts:
    path = Path(path) if path is not None else DEFAULT_EXPERTS
    if not path.exists():
        raise ReportError(f"experts file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ReportError(f"experts file {path} is not valid YAML: {exc}") from None
    out = parse_experts(data, where=str(path))
    out.path = path
    return out
