"""benchmarks/harness: no benchmark imports another benchmark's script, and the shared pieces do what the
benchmarks rely on (the interleaved timing, the official-code import isolation, the held-out episode loop,
handing a flag over to another benchmark's command line)."""
from __future__ import annotations

import ast
import sys
import mmap
import time
import types
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
BENCH = REPO / "benchmarks"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

from harness import isolation, timing  # noqa: E402

SCRIPTS = {p.stem for p in BENCH.glob("*.py")}


def imported_modules(source: str):
    """Every module a source imports: import / from-import statements anywhere (functions included) and
    importlib.import_module / __import__ calls with a literal name."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append(node.module)
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in ("import_module", "__import__"):
                out.append(node.args[0].value)
    return out


def script_imports(source: str):
    return sorted({m.split(".")[0] for m in imported_modules(source)} & SCRIPTS)


def test_the_check_sees_every_kind_of_import():
    src = ("import os\nimport parity_ddpg as P\ndef f():\n    from learning import train_run\n"
           "    import importlib\n    importlib.import_module('update_throughput_drq')\n")
    assert script_imports(src) == ["learning", "parity_ddpg", "update_throughput_drq"]


@pytest.mark.parametrize("path", sorted(BENCH.glob("*.py")) + sorted((BENCH / "harness").glob("*.py")),
                         ids=lambda p: str(p.relative_to(BENCH)))
def test_no_benchmark_script_is_imported(path):
    """A benchmark imports the harness, never another benchmark's script; the harness imports no script."""
    assert script_imports(path.read_text()) == [], f"{path.name} imports benchmark scripts"


# ---------------------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------------------
def test_rounds_rotate_the_order():
    assert [o for _, o in timing.rounds(["a", "b", "c"], 4)] == [list("abc"), list("bca"), list("cab"), list("abc")]
    assert [o for _, o in timing.rounds(["sync", "async"], 3)] == [["sync", "async"], ["async", "sync"],
                                                                  ["sync", "async"]]


def test_interleaved_calls_in_rotated_rounds_and_logs_each_round():
    calls, syncs, lines = [], [], []
    sides = {n: (lambda n=n: calls.append(n)) for n in ("a", "b", "c")}
    t = timing.interleaved(sides, 3, reps=2, sync=lambda: syncs.append(1), log=lines.append)
    assert calls == list("aabbcc") + list("bbccaa") + list("ccaabb")
    assert len(syncs) == 2 * len(calls)                  # before the clock starts and before it stops
    assert {n: len(v) for n, v in t.wall.items()} == {"a": 6, "b": 6, "c": 6}
    assert {n: len(v) for n, v in t.cpu.items()} == {"a": 6, "b": 6, "c": 6}
    assert t.faults == {}
    assert [ln.split(":")[0] for ln in lines] == ["round 1/3", "round 2/3", "round 3/3"]
    assert lines[1].split(": ", 1)[1].split()[::3] == ["b", "c", "a"]


def test_interleaved_tells_wall_clock_from_cpu_time_and_counts_page_faults():
    def sleep():
        time.sleep(0.05)

    def spin():
        t0 = time.process_time()
        while time.process_time() - t0 < 0.05:
            pass

    def touch():                      # 128 MiB of fresh pages, written (>= 64 faults with 2 MiB huge pages);
        # mapped directly, so that it faults whatever malloc settings the process has (train.allocator=tuned,
        # applied by any in-process CLI call, keeps freed heap memory mapped)
        m = mmap.mmap(-1, 1 << 27)
        for i in range(0, 1 << 27, 4096):
            m[i] = 1
        m.close()

    t = timing.interleaved({"sleep": sleep, "spin": spin, "touch": touch}, 2, faults=True, log=None)
    assert min(t.wall["sleep"]) >= 45 and max(t.cpu["sleep"]) < 25
    assert min(t.cpu["spin"]) >= 45
    assert min(t.faults["touch"]) >= 32 and min(t.faults["touch"]) > 4 * max(t.faults["sleep"])


def test_warm_up_calls_each_side_and_can_silence_it(capsys):
    n = {"a": 0, "b": 0}

    def side(k):
        def f():
            n[k] += 1
            print("noise")
        return f
    timing.warm_up({"a": side("a"), "b": side("b")}, 2)
    out = capsys.readouterr().out
    assert n == {"a": 2, "b": 2}
    assert "warm-up a:" in out and "warm-up b:" in out and "(2 updates)" in out
    timing.warm_up({"a": side("a")}, 1, quiet=True)
    assert capsys.readouterr().out == "" and n["a"] == 3


# ---------------------------------------------------------------------------------------------------
# Official-code import isolation
# ---------------------------------------------------------------------------------------------------
def make_clone(root: Path, tag: str) -> Path:
    """A clone with the official layout: a top-level utils.py and an agent/ package importing it."""
    (root / "agent").mkdir(parents=True)
    (root / "utils.py").write_text(f"TAG = {tag!r}\n")
    (root / "agent" / "__init__.py").write_text("")
    (root / "agent" / "foo.py").write_text("import utils\nimport hb_missing_dep\nTAG = utils.TAG\n")
    (root / "lone.py").write_text("import utils\nTAG = 'lone:' + utils.TAG\n")
    return root


def snapshot():
    return set(sys.modules), list(sys.path)


def test_official_import_restores_sys_modules_and_sys_path(tmp_path):
    root = make_clone(tmp_path / "clone", "clone")
    ours = types.ModuleType("utils")              # a module of ours under the clone's top-level name
    sys.modules["utils"] = ours
    try:
        before_mods, before_path = snapshot()
        with isolation.official_import(root, placeholders=["hb_missing_dep", "json"]) as clone:
            assert sys.path[0] == str(root.resolve())
            foo = clone.load("agent.foo")
            assert sys.modules["utils"] is not ours and sys.modules["utils"].TAG == "clone"
            lone = clone.load_file(root / "lone.py", "hb_private_lone")
        assert foo.TAG == "clone" and lone.TAG == "lone:clone"
        assert clone.placeholders == ["hb_missing_dep"]            # json is installed: no stand-in
        after_mods, after_path = snapshot()
        assert after_path == before_path
        assert sys.modules["utils"] is ours
        leaked = sorted(n for n in after_mods - before_mods
                        if n.split(".")[0] in ("agent", "utils", "hb_missing_dep", "hb_private_lone"))
        assert leaked == [], leaked
        assert "agent" not in sys.modules and "hb_missing_dep" not in sys.modules
        assert "hb_private_lone" not in sys.modules
        assert foo.utils.TAG == "clone"          # the clone's modules keep their own references
    finally:
        sys.modules.pop("utils", None)


def test_official_import_restores_after_an_error_and_holds_two_clones(tmp_path):
    a, b = make_clone(tmp_path / "a", "A"), make_clone(tmp_path / "b", "B")
    before_mods, before_path = snapshot()
    with pytest.raises(RuntimeError, match="boom"):
        with isolation.official_import(a, placeholders=["hb_missing_dep"]) as clone:
            clone.load("agent.foo")
            raise RuntimeError("boom")
    assert snapshot() == (before_mods, before_path)
    mods = {}
    for root in (a, b):
        with isolation.official_import(root, placeholders=["hb_missing_dep"]) as clone:
            mods[root.name] = clone.load("agent.foo")
    assert (mods["a"].TAG, mods["b"].TAG) == ("A", "B")
    assert mods["a"].utils is not mods["b"].utils
    assert snapshot() == (before_mods, before_path)


def test_official_import_placeholders_get_their_attributes_and_parents(tmp_path):
    root = make_clone(tmp_path / "c", "C")

    def fill(mod):
        mod.instantiate = lambda *a: "stand-in"
    with isolation.official_import(root, placeholders={"hb_missing_dep": None, "hb_missing_dep.utils": fill}):
        import hb_missing_dep
        assert hb_missing_dep.utils.instantiate() == "stand-in"
    assert "hb_missing_dep" not in sys.modules and "hb_missing_dep.utils" not in sys.modules


def test_load_refuses_a_module_from_elsewhere(tmp_path):
    root = make_clone(tmp_path / "d", "D")
    with isolation.official_import(root) as clone:
        with pytest.raises(RuntimeError, match="not from"):
            clone.load("json")


# ---------------------------------------------------------------------------------------------------
# The held-out episode loop
# ---------------------------------------------------------------------------------------------------
class FakeEnv:
    """Episodes of `length` steps whose state is the embodiment id, then a one-hot of it."""

    def __init__(self, eid: int, length: int, n: int):
        self.eid, self.length, self.n, self.t, self.seeds, self.closed = eid, length, n, 0, [], False

    def obs(self):
        return {"state": np.eye(self.n, dtype=np.float32)[self.eid] * (1 + self.t)}

    def reset(self, seed=None):
        self.t = 0
        self.seeds.append(seed)
        return self.obs(), {}

    def step(self, a):
        self.t += 1
        return self.obs(), 0.0, False, self.t >= self.length, {}

    def close(self):
        self.closed = True


def test_heldout_loop_windows_labels_and_accuracy(monkeypatch):
    from dreamer_peac.analysis import snapshot_eval
    from harness import episodes

    N, H, T, A = 3, 2, 6, 2
    envs, windows = {}, []

    class Context:
        def __call__(self, x, act):             # (W, H, D), (W, H, A) -> logits: the id held in the states,
            windows.append((x.shape, act.shape))  # wrong for embodiment 2
            logits = x.sum(1)
            logits[:, 2] = -logits[:, 2]
            return logits

    agent = types.SimpleNamespace(method=types.SimpleNamespace(context=Context()),
                                  policy=lambda obs, state, mode: ({"action": torch.zeros(1, A)}, state))
    suite = types.SimpleNamespace(train_ids=list(range(N)), num_train=N)

    def make_env(eid):
        envs[eid] = FakeEnv(eid, T, N)
        return envs[eid]
    cfg = types.SimpleNamespace(ddpg=types.SimpleNamespace(history=H))
    monkeypatch.setattr(snapshot_eval, "load_agent", lambda *a, **k: (agent, cfg, suite, make_env, "cpu", {}))
    kept = []

    def keep(obs, state):
        kept.append(1)
        return obs["state"].copy()
    out = episodes.heldout_accuracy(Path("snap.pt"), 2, 5, keep=keep,
                                    features=lambda ag, xs: torch.as_tensor(np.stack(xs)))
    assert out["acc"] == pytest.approx(2 / 3) and out["chance"] == pytest.approx(1 / 3)
    assert out["log_n"] == pytest.approx(np.log(3))
    assert len(kept) == N * 2 * T                            # every step of every episode
    assert windows == [((T - H, H, N), (T - H, H, A))] * (N * 2)
    from dreamer_peac.driver import episode_seed
    assert envs[1].seeds == [episode_seed(5 + 20_000, 1, k) for k in range(2)] and envs[1].closed


# ---------------------------------------------------------------------------------------------------
# Handing over to another benchmark's command line
# ---------------------------------------------------------------------------------------------------
def test_run_script_passes_the_output_through(capfd):
    from harness.scripts import run_script

    rc, lines = run_script("robosuite_throughput.py", ["--help"])
    assert rc == 0 and lines[0].startswith("usage: robosuite_throughput.py")
    assert capfd.readouterr().out.splitlines()[0] == lines[0]
    with pytest.raises(FileNotFoundError):
        run_script("no_such_benchmark.py", [])


TOY_SIDE = '''
import argparse
import ctypes
import time
import torch

libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]


def parser():
    p = argparse.ArgumentParser()
    p.add_argument("mib", type=int)
    return p


def builders(args):
    return {"ours/toy": lambda: side(args.mib << 20), "official/toy": lambda: side(args.mib << 20)}


def side(size):
    def call():
        p = libc.malloc(size)             # above glibc's largest mmap threshold (32 MiB)
        ctypes.memset(p, 1, size)         # every page touched
        libc.free(p)
        t = time.process_time()
        while time.process_time() - t < 0.05:
            pass
        torch.mm(torch.ones(64, 64), torch.ones(64, 64))
    return call
'''


def test_process_sides_run_each_side_under_its_own_allocator(tmp_path):
    """--allocator shipped: each side in its own worker, ours under the tuned malloc (a freed 64 MiB block
    stays in the process: no page faults from the second call on), the official under glibc's default (the
    block is mapped again each call: a fault per page); the CPU time and the FLOPs are the worker's."""
    from harness import procs
    from dreamer_peac import allocator

    if allocator._libc() is None:
        pytest.skip("not glibc: the allocator setting is a no-op here")
    toy = tmp_path / "toy_side.py"
    toy.write_text(TOY_SIDE)
    builders = {"ours/toy": None, "official/toy": None}
    sides = procs.make_sides(builders, "shipped", str(toy), ["64"])
    try:
        assert {n: s.allocator for n, s in sides.items()} == {"ours/toy": "tuned", "official/toy": "system"}
        assert "tuned" in sides["ours/toy"].allocator_line and "system" in sides["official/toy"].allocator_line
        timing.warm_up(sides, 1, announce=False)
        t0 = time.process_time()
        t = timing.interleaved(sides, 2, faults=True, log=None)
        parent_cpu_ms = (time.process_time() - t0) * 1000
        pages = (64 << 20) // 4096
        assert max(t.faults["ours/toy"]) < pages // 10, t.faults
        # glibc's default maps the block anew each call (4 KiB pages; 2 MiB ones where THP is `always`)
        assert min(t.faults["official/toy"]) > 4 * max(t.faults["ours/toy"]) + 16, t.faults
        for n in sides:
            assert min(t.cpu[n]) >= 45 and min(t.wall[n]) >= 45, (n, t.cpu[n], t.wall[n])
        assert parent_cpu_ms < 45           # the figures are the workers', not this process's clocks
        from harness.limit import update_flops
        assert update_flops(sides["ours/toy"]) == 2 * 64 ** 3
    finally:
        procs.close_sides(sides)
    assert all(s.proc.poll() is not None for s in sides.values())


def test_process_side_reports_a_worker_that_fails(tmp_path):
    from harness import procs

    toy = tmp_path / "broken_side.py"
    toy.write_text("def parser():\n    raise ValueError('no such side')\n\n\ndef builders(args):\n    pass\n")
    with pytest.raises(procs.WorkerError, match="exited with status"):
        procs.ProcessSide(str(toy), "ours/x", [], "tuned")
    with pytest.raises(ValueError, match="--allocator"):
        procs.make_sides({"ours/x": None}, "fast", str(toy), [])
