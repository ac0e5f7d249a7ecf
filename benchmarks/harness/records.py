"""What a learning study keeps: its training runs (through the CLI), its curve (CSV, PNG) and its record.

A study trains through the package's own command line (`train_run`: resumes an unfinished run folder, skips
a finished one) and reads the run folder's eval.jsonl back (`eval_curve`); `report` prints its record: the
verdict, the command, the commit, the machine, where the curve is, and its table.
"""
from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import List, Sequence

from harness.machine import git_commit, machine


def read_jsonl(path: Path) -> List[dict]:
    """The records of a .jsonl file ([] when it does not exist)."""
    if not path.exists():
        return []
    return [json.loads(l) for l in path.read_text().splitlines() if l.strip()]


def write_csv(path: Path, rows: List[dict]) -> None:
    """`rows` as a CSV (the columns: every key in order of first appearance)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: List[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def train_run(phase: str, words: Sequence[str], run_dir: Path) -> float:
    """One run through the CLI (resumes when the folder holds a checkpoint); returns the total training
    wall-clock of this run folder over all sessions (RUN/study_time.json)."""
    from dreamer_peac.cli import main as cli_main

    stamp = run_dir / "study_time.json"
    done = (run_dir / "DONE").exists()
    if not done:
        t0 = time.time()
        rc = cli_main([phase, *words, f"run_dir={run_dir}"])
        if rc != 0:
            raise SystemExit(f"{phase} run in {run_dir} failed with status {rc}")
        sessions = json.loads(stamp.read_text()) if stamp.exists() else []
        sessions.append(dict(start=time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t0)), seconds=time.time() - t0))
        stamp.write_text(json.dumps(sessions, indent=1))
        (run_dir / "DONE").write_text("")
    sessions = json.loads(stamp.read_text()) if stamp.exists() else []
    return float(sum(s["seconds"] for s in sessions))


def eval_curve(run: Path, split: str = "train") -> List[tuple]:
    """[(frame, mean return over the split's embodiments and episodes)] from eval.jsonl."""
    by = {}
    for r in read_jsonl(run / "eval.jsonl"):
        if r["split"] == split:
            by.setdefault(int(r["frame"]), []).append(r["return_mean"])
    return [(f, sum(v) / len(v)) for f, v in sorted(by.items())]


def plot_curves(path: Path, series, ylabel: str, title: str, hline=None) -> None:
    """series: [(label, xs, ys, style)] where style = dict(color=..., ls=..., lw=...); hline: (y, label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, xs, ys, style in series:
        ax.plot(xs, ys, marker="o", ms=3, label=label, **style)
    if hline is not None:
        ax.axhline(hline[0], ls="--", lw=1, color="grey")
        ax.text(0.01, hline[0], f" {hline[1]}", va="bottom", fontsize=8, color="grey",
                transform=ax.get_yaxis_transform())
    ax.set_xlabel("env frames")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_study(study, args, root: Path, docs: Path) -> None:
    """`study(args, root, docs)` with the run folders under `root` (made), then its wall-clock."""
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    study(args, root, docs)
    print(f"\n(study script wall-clock {(time.time() - t0) / 60:.1f} min)")


def report(script: str, name: str, verdict: str, argv: Sequence[str], wall_s: float, table: str) -> None:
    """Print study `name`'s record (of `python benchmarks/<script> <argv>`)."""
    print(f"\n## {name}\n\n**{verdict}**\n")
    print(f"- command: `python benchmarks/{script} {' '.join(argv)}` (commit {git_commit()})")
    print(f"- training wall-clock: {wall_s / 60:.1f} min (sum over the runs)")
    print(f"- machine: {machine()}")
    print(f"- curve: docs/learning/{name}.csv, docs/learning/{name}.png\n")
    print(table)
