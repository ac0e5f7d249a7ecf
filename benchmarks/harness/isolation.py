"""Importing an official clone's modules beside ours, and leaving the interpreter as it was.

Official code bases use top-level module names such as `utils` and `agent`, and import modules this project
does not install (hydra, gym, torchvision) without using them where a benchmark drives them. Within
`official_import(root, ...)`:
- `root` is first on sys.path, and the top-level names (`top`, with their submodules) are out of sys.modules
  (entries there before are put aside), so that `import utils` in the clone finds the clone's own;
- each module of `placeholders` that does not import here is an empty stand-in (a factory may give it the
  few attributes the clone touches), linked to its parent package;
- `clone.load(name)` imports a module of the clone under its own name (checked to come from `root`), and
  `clone.load_file(path, private_name)` executes one file as a module under a private name (so that a
  package's __init__ is not imported).
On exit sys.path is restored, every module the block imported from `root`, under the top-level names or
as a placeholder leaves sys.modules, and the entries put aside come back. The modules the block imported
live on through `clone.mods` (each keeps its own references), so a process can hold several clones and its
own `utils` side by side. Modules of other packages first imported in the block (omegaconf, dm_env) stay.
"""
from __future__ import annotations

import contextlib
import importlib
import importlib.util
import sys
import types
from pathlib import Path
from typing import Callable, Dict, Iterator, Mapping, Optional, Sequence, Union

Placeholders = Union[Sequence[str], Mapping[str, Optional[Callable[[types.ModuleType], None]]]]


def _under(name: str, top: Sequence[str]) -> bool:
    return any(name == t or name.startswith(t + ".") for t in top)


def _from(mod, root: Path) -> bool:
    f = getattr(mod, "__file__", None)
    return bool(f) and Path(f).resolve().is_relative_to(root)


class Clone(types.SimpleNamespace):
    """The modules of one official clone: root, placeholders (the stand-ins made), mods {name: module}."""

    def load(self, name: str) -> types.ModuleType:
        """Import `name` from the clone (within the official_import block)."""
        mod = importlib.import_module(name)
        if not _from(mod, self.root):
            raise RuntimeError(f"{name} came from {getattr(mod, '__file__', None)}, not from {self.root}")
        self.mods[name] = mod
        return mod

    def load_file(self, path: Path, private_name: str) -> types.ModuleType:
        """Execute the file `path` of the clone as the module `private_name` (within the block)."""
        spec = importlib.util.spec_from_file_location(private_name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[private_name] = mod
        spec.loader.exec_module(mod)
        self.mods[private_name] = mod
        return mod


def _placeholder(name: str, fill: Optional[Callable[[types.ModuleType], None]]) -> types.ModuleType:
    mod = types.ModuleType(name)
    mod.__doc__ = "placeholder of benchmarks/harness/isolation.py: imported by official code, not used by it"
    if fill is not None:
        fill(mod)
    return mod


@contextlib.contextmanager
def official_import(root: Union[str, Path], top: Sequence[str] = ("utils", "agent"),
                    placeholders: Placeholders = (), on_path: bool = True) -> Iterator[Clone]:
    """The block in which `root`'s modules import (module doc). `placeholders`: module names, or
    {name: None or fill(module)} for stand-ins with attributes. `on_path=False`: `root` stays off sys.path
    (its files are then loaded with `clone.load_file`)."""
    root = Path(root).expanduser().resolve()
    fills: Dict[str, Optional[Callable]] = (dict(placeholders) if isinstance(placeholders, Mapping)
                                           else {n: None for n in placeholders})
    saved_path = list(sys.path)
    saved = {n: sys.modules.pop(n) for n in list(sys.modules) if _under(n, top)}
    before = set(sys.modules)
    clone = Clone(root=root, placeholders=[], mods={})
    try:
        for name, fill in fills.items():
            try:
                importlib.import_module(name)
            except ImportError:
                sys.modules[name] = _placeholder(name, fill)
                clone.placeholders.append(name)
                parent, _, leaf = name.rpartition(".")
                if parent:
                    setattr(sys.modules[parent], leaf, sys.modules[name])
        if on_path:
            sys.path.insert(0, str(root))
        importlib.invalidate_caches()
        yield clone
    finally:
        sys.path[:] = saved_path
        for n in [n for n in sys.modules if n not in before]:
            if _under(n, top) or n in clone.placeholders or n in clone.mods or _from(sys.modules[n], root):
                del sys.modules[n]
        for n in [n for n in sys.modules if _under(n, top)]:
            del sys.modules[n]
        sys.modules.update(saved)
        importlib.invalidate_caches()
