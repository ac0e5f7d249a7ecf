"""Learning studies from 64x64 pixels on this CPU: one named study per call.

    python benchmarks/learning.py dreamer_walker_stand     # plain DreamerV2, walker mass 1.0, stand, 100k frames
    python benchmarks/learning.py peac_disc_pixels         # PEAC-LBS pre-training: held-out discriminator accuracy
    python benchmarks/learning.py pretrain_helps           # PEAC-LBS pre-train -> fine-tune stand vs from scratch

Each study trains through the package's own command line (`dreamer_peac.cli.main`, the one training
loop), writes its curve as docs/learning/NAME.csv and NAME.png, prints one verdict line and writes its
record in docs/results.md: one section per study, newest first, with what it tests, the command, the
code commit, the machine, the result and the curve. A study run again replaces the generated part of its
own section and moves the section to the top; the hand-written diagnosis below that part is kept.

Running the same command again resumes an unfinished run (the trainer's resume) or, for a finished
one, only re-analyses it; `--analyse` never trains (a run not yet at its last frame is recorded as
incomplete). `--replot` redraws a study's figure from docs/learning/NAME.csv alone, where the CSV holds
the figure's data (pretrain_helps). The wall-clock reported is the sum of the training sessions
recorded in RUN/study_time.json (each session that ends appends its own seconds; a killed session's
time is not counted).

Figures: one colour per arm (e.g. fine-tuned, from scratch), one line style per seed, and the mean over
seeds as a thick line of the arm's colour; the title is wrapped to stay inside the figure.

Held-out discriminator accuracy (peac_disc_pixels): for every pre-training snapshot, fresh episodes
(seeds never used in training, so not in replay) on each training embodiment e are collected with the
snapshot's own policy; agent.observe gives the posterior features h_t, s_t of each episode and

    acc = mean_t [argmax_e' q(e' | h_t, s_t) == e],   R_CE = mean_t [-log q(e | h_t, s_t)]

(R_CE without the constant log(1/N), as the official code computes it; chance accuracy is 1/N).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import sys
import textwrap
import time
from pathlib import Path
from typing import Dict, List, Sequence

import harness  # noqa: F401  (the repository on sys.path)
from harness.machine import git_commit, machine
from harness.records import read_jsonl, train_run, write_csv

ROOT = harness.REPO

# Shared by every study: the CPU model size, one torch thread (see configs/preset/cpu.yaml), no
# TensorBoard or progress bar (a log file is the output), no snapshots unless a study asks.
# env.shadowsize=512: the software-rendered (EGL/llvmpipe, no GPU) 64x64 frame cost 25.7 CPU ms per agent
# step with the model's own shadow map and 16.9 ms at 512 (measured 2026-12-16 on this machine); the
# env is ~1/4 of a study's CPU time, so this saves ~10 CPU minutes per 100k frames. Shadows stay on.
COMMON = ["preset=cpu", "train.threads=1", "logger.progress=false", "logger.tensorboard=false",
          "suite=walker_mass", "train.replay_capacity=200000", "train.log_every=2000", "env.shadowsize=512"]

# The update schedule of the stand studies: one update of batch 8x50 per 15 frames. At a fixed CPU budget
# (an update's cost is ~linear in its batch here: 1021 ms at 16x50, 571 ms at 8x50, preset=cpu, bf16, one
# thread, idle machine, 2026-12-16) this gives twice the updates of 16x50 every 30 frames, the schedule of
# the first dreamer_walker_stand run, whose actor stalled at ~250 (a sitting pose) from 30k to 70k frames
# with ~2300 updates. One update per 10 frames at 16x50 would need ~3 h of one core per 100k frames; the
# paper's ratio is one update of 50x50 per 10 frames (CEURL DMC_image configs/dreamer.yaml:28-29,34
# batch_size 50, batch_length 50, train_every_actions 10, which dreamer_pretrain.py:178-180 turns into one
# update every 10 frames), about 3x that again.
STAND_SCHEDULE = ["train.batch_size=8", "train.train_every=15"]

STAND_ID = 2          # walker_mass embodiment "mass_1.0" (envs/registry.py: ids 0-4 train 0.2..1.8)
RANDOM_STAND = 135.0  # uniform random actions, 1000-frame episode of stand (issue 10)


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------
def time_of(run: Path) -> float:
    """Training wall-clock of a run folder: the recorded sessions of a finished run, else (a run still in
    progress, analysed with --analyse) the time since its run.log began."""
    stamp = run / "study_time.json"
    if stamp.exists():
        return float(sum(s["seconds"] for s in json.loads(stamp.read_text())))
    log = run / "run.log"
    if log.exists() and log.read_text().startswith("["):
        first = log.read_text()[1:20]
        return time.time() - time.mktime(time.strptime(first, "%Y-%m-%d %H:%M:%S"))
    return float("nan")


def finished(run: Path) -> bool:
    return (run / "DONE").exists()


LINE_STYLES = ["--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3))]


def plot(path: Path, panels: List[dict], title: str) -> None:
    """panels: [{"ylabel", "series": [...], "hlines": [(y, label)]}]. A series is (label, xs, ys) (its own
    arm, drawn solid) or a dict(xs, ys, arm, seed=None, mean=False): every series of an arm has the arm's
    colour; a seed's series is thin in that seed's line style, the arm's mean over seeds thick and solid.
    The legend names the arms (their means where drawn) and the seeds' line styles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    width = max(5.5 * len(panels), 8.0)
    fig, axes = plt.subplots(1, len(panels), figsize=(width, 4.2), squeeze=False, layout="constrained")
    for ax, p in zip(axes[0], panels):
        series = [dict(label=x[0], xs=x[1], ys=x[2], arm=x[0]) if isinstance(x, tuple) else x for x in p["series"]]
        arms = list(dict.fromkeys(x["arm"] for x in series))
        colour = {a: f"C{i % 10}" for i, a in enumerate(arms)}
        seeds = list(dict.fromkeys(x["seed"] for x in series if x.get("seed") is not None))
        style = {sd: LINE_STYLES[i % len(LINE_STYLES)] for i, sd in enumerate(seeds)}
        handles = []
        for x in series:
            if x.get("seed") is not None:
                ax.plot(x["xs"], x["ys"], color=colour[x["arm"]], ls=style[x["seed"]], lw=1.1, alpha=0.75,
                        marker=".", ms=4)
            else:
                lw = 2.6 if x.get("mean") else 1.5
                ax.plot(x["xs"], x["ys"], color=colour[x["arm"]], lw=lw, marker="o", ms=4 if x.get("mean") else 3)
        for a in arms:
            has_mean = any(x["arm"] == a and x.get("mean") for x in series)
            handles.append(Line2D([], [], color=colour[a], lw=2.6 if has_mean else 1.5, marker="o", ms=4,
                                  label=f"{a} (mean over seeds)" if has_mean else a))
        handles += [Line2D([], [], color="0.35", ls=style[sd], lw=1.1, label=f"seed {sd}") for sd in seeds]
        for y, label in p.get("hlines", []):
            ax.axhline(y, lw=0.9, color="0.6")
            ax.text(0.01, y, f" {label}", va="bottom", fontsize=8, color="grey", transform=ax.get_yaxis_transform())
        ax.set_xlabel("env frames")
        ax.set_ylabel(p["ylabel"])
        ax.grid(alpha=0.3)
        if len(handles) > 1:
            outside = len(panels) == 1
            ax.legend(handles=handles, fontsize=8, **(dict(loc="upper left", bbox_to_anchor=(1.01, 1.0))
                                                       if outside else {}))
    fig.suptitle(textwrap.fill(title, width=int(width * 13)), fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def metric_rows(metrics: List[dict], keys: Sequence[str]) -> Dict[int, dict]:
    """metrics.jsonl records -> {step: {key: value}} for the keys present."""
    out: Dict[int, dict] = {}
    for m in metrics:
        vals = {k: m[k] for k in keys if k in m and isinstance(m[k], (int, float))}
        if vals:
            out.setdefault(int(m["step"]), {}).update(vals)
    return out


RESULTS_HEADER = """# Learning results

One section per study, newest first: what it tests, the command, the code commit, the machine, the
result, the curve and the diagnosis. Each section's record between its `generated` markers is written by
`benchmarks/learning.py NAME`; running a study again replaces that part and moves the section to the top,
and keeps the diagnosis written below it. Curves: `docs/learning/NAME.csv` and `.png`.
"""

# What each study tests (the first line of its section).
PURPOSE = {
    "dreamer_walker_stand": "Plain DreamerV2 learns from 64x64 pixels on this CPU: walker mass 1.0, task stand, "
                            "100k frames; goal: mean eval return >= 600 at 100k frames (random actions: ~135).",
    "peac_disc_pixels": "PEAC-LBS pre-training from pixels learns to tell the embodiments apart: the held-out "
                        "accuracy of its embodiment discriminator q(e | h, s) on fresh episodes of the 5 training "
                        "masses of walker_mass; goal: clearly above chance (0.2), taken as >= 0.3, at 30k frames.",
    "pretrain_helps": "Fine-tuning a PEAC-LBS pre-training beats DreamerV2 from scratch at an equal fine-tuning "
                      "budget: walker_mass stand, 20k frames each, eval on mass 1.0, one pair of runs per seed.",
}


def _marks(name: str):
    return f"<!-- generated: {name} -->", f"<!-- end generated: {name} -->"


def split_sections(text: str):
    """Markdown text -> (header, [sections]): a section runs from a "## " line to the next one."""
    lines = text.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.startswith("## ")]
    if not starts:
        return text, []
    bounds = starts + [len(lines)]
    return "".join(lines[:starts[0]]), ["".join(lines[a:b]) for a, b in zip(bounds, bounds[1:])]


def write_record(text: str, name: str, generated: str) -> str:
    """results.md text -> the text with study `name`'s generated record replaced (or its section created)
    and its section moved to the top, below the header; the rest of its section (the hand-written
    diagnosis) and every other section stay as they are."""
    begin, end = _marks(name)
    header, sections = split_sections(text)
    header = header if header.strip() else RESULTS_HEADER
    mine = [sec for sec in sections if sec.split("\n", 1)[0].strip() == f"## {name}"]
    others = [sec for sec in sections if sec not in mine]
    block = f"{begin}\n{generated.strip()}\n{end}"
    if mine and begin in mine[0] and end in mine[0]:
        sec = mine[0]
        sec = sec[:sec.index(begin)] + block + sec[sec.index(end) + len(end):]
    else:
        sec = f"## {name}\n\n{PURPOSE.get(name, '')}\n\n{block}\n"
    return "\n".join([header.rstrip() + "\n"] + [x.rstrip() + "\n" for x in [sec] + others])


def append_results(docs: Path, name: str, verdict: str, command: str, words: Sequence[str], wall_s: float,
                   body: str, incomplete: bool = False) -> None:
    """Write study `name`'s record into docs/results.md (write_record)."""
    path = docs / "results.md"
    state = " (incomplete: the run has not reached its last frame)" if incomplete else ""
    generated = (f"- **Result{state}:** {verdict}\n"
                 f"- **Command:** `{command}`\n"
                 f"- **Code:** commit {git_commit()}\n"
                 f"- **Config overrides:** `{' '.join(words)}`\n"
                 f"- **Machine:** {machine()}; training wall-clock {wall_s / 60:.1f} min\n"
                 f"- **Curve:** [docs/learning/{name}.csv](learning/{name}.csv)\n\n"
                 f"![{name}](learning/{name}.png)\n\n"
                 f"{body.rstrip()}\n")
    path.write_text(write_record(path.read_text() if path.exists() else RESULTS_HEADER, name, generated))


def diagnosis(metrics: List[dict]) -> str:
    """A table of the training signals that explain a curve (entropy, imagined return, losses)."""
    keys = ["actor_entropy", "imag_return", "image_nll", "reward_nll", "kl", "critic_loss", "fps"]
    rows = metric_rows(metrics, keys)
    if not rows:
        return ""
    present = [k for k in keys if any(k in r for r in rows.values())]
    lines = ["| frames | " + " | ".join(present) + " |", "|---" * (len(present) + 1) + "|"]
    steps = sorted(rows)
    pick = steps[:: max(1, len(steps) // 10)] + ([steps[-1]] if steps[-1] not in steps[:: max(1, len(steps) // 10)] else [])
    for s in pick:
        lines.append(f"| {s} | " + " | ".join(f"{rows[s][k]:.4g}" if k in rows[s] else "" for k in present) + " |")
    return "Training signals (metrics.jsonl, means over each log interval):\n\n" + "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# Studies
# ----------------------------------------------------------------------------------------------
def dreamer_walker_stand(args) -> str:
    run = args.runs / "dreamer_walker_stand"
    words = [*COMMON, "task=stand", f"embodiments={STAND_ID}", f"env.eval_embodiments={STAND_ID}",
             "train.frames=100000", "train.eval_every=10000", "train.eval_episodes=5", *STAND_SCHEDULE,
             "train.snapshot_frames=[]", f"seed={args.seed}", *args.set]
    wall = train_run("train", words, run) if not args.analyse else time_of(run)
    evals = read_jsonl(run / "eval.jsonl")
    by_frame: Dict[int, List[float]] = {}
    for r in evals:
        by_frame.setdefault(int(r["frame"]), []).extend(float(x) for x in r["returns"])
    frames = sorted(by_frame)
    import numpy as np

    means = [float(np.mean(by_frame[f])) for f in frames]
    stds = [float(np.std(by_frame[f])) for f in frames]
    rows = [dict(frame=f, return_mean=m, return_std=s, episodes=len(by_frame[f])) for f, m, s in zip(frames, means, stds)]
    metrics = read_jsonl(run / "metrics.jsonl")
    ent = metric_rows(metrics, ["actor_entropy", "imag_return", "image_nll"])
    write_csv(args.docs / "learning" / "dreamer_walker_stand.csv", rows)
    es = sorted(ent)
    plot(args.docs / "learning" / "dreamer_walker_stand.png", [
        dict(ylabel="eval return (mass 1.0, stand)", series=[("DreamerV2, preset=cpu", frames, means)],
             hlines=[(600, "goal 600"), (RANDOM_STAND, "random ~135")]),
        dict(ylabel="actor entropy", series=[("actor_entropy", [s for s in es if "actor_entropy" in ent[s]],
                                              [ent[s]["actor_entropy"] for s in es if "actor_entropy" in ent[s]])]),
    ], "dreamer_walker_stand: plain DreamerV2 from 64x64 pixels, walker mass 1.0")
    final = means[-1] if means else float("nan")
    ok = bool(frames) and frames[-1] >= 100000 and final >= 600
    verdict = (f"{'PASS' if ok else 'MISS'}: mean eval return {final:.0f} at {frames[-1] if frames else 0} frames "
               f"(goal >= 600; random ~{RANDOM_STAND:.0f}); curve " + ", ".join(f"{f // 1000}k:{m:.0f}" for f, m in zip(frames, means)))
    table = "| frames | mean return | std | episodes |\n|---|---|---|---|\n" + "\n".join(
        f"| {r['frame']} | {r['return_mean']:.1f} | {r['return_std']:.1f} | {r['episodes']} |" for r in rows)
    append_results(args.docs, "dreamer_walker_stand", verdict, args.command, words, wall,
                   table + "\n\n" + diagnosis(metrics), not finished(run))
    return verdict


def heldout_discriminator(snapshot: Path, episodes: int, max_steps: int, seed: int) -> dict:
    """Held-out accuracy and mean R_CE of a PEAC snapshot's discriminator on fresh episodes (module doc)."""
    import numpy as np
    import torch

    from dreamer_peac.analysis.snapshot_eval import load_agent
    from dreamer_peac.analysis.tsne import collect_features
    from dreamer_peac.driver import acting_threads
    from dreamer_peac.methods.peac import r_ce

    agent, cfg, suite, make_env, device, state = load_agent(str(snapshot))
    ids = list(suite.train_ids)
    with acting_threads(device):
        feats, labels, _ = collect_features(agent, lambda eid, s: make_env(eid), ids, episodes, max_steps,
                                            False, device, seed=seed)
    with torch.no_grad():
        logits = agent.method.disc(torch.as_tensor(feats, device=device)).float()   # (P, N)
        lab = torch.as_tensor(labels, device=device).long()                         # (P,)
        hit = (logits.argmax(-1) == lab).float().cpu().numpy()
        rce = r_ce(logits, lab).cpu().numpy()
    per = {int(e): float(hit[labels == e].mean()) for e in ids}
    return dict(frame=int(state.get("frame", 0)), acc=float(hit.mean()), r_ce=float(rce.mean()), points=int(len(hit)),
                chance=1.0 / len(ids), **{f"acc_e{e}": a for e, a in per.items()})


def peac_disc_pixels(args) -> str:
    run = args.runs / "peac_disc_pixels"
    words = [*COMMON, "method=peac_lbs", "train.frames=30000", "train.train_every=30",
             "train.snapshot_frames=[4000,10000,20000]", f"seed={args.seed}", *args.set]
    wall = train_run("pretrain", words, run) if not args.analyse else time_of(run)
    out = run / "heldout.jsonl"
    done = {r["frame"] for r in read_jsonl(out)}
    t0 = time.time()
    for snap in sorted((run / "snapshots").glob("*.pt"), key=lambda p: int(p.stem)):
        if int(snap.stem) in done:
            continue
        rec = heldout_discriminator(snap, episodes=2, max_steps=250, seed=777_000 + args.seed)
        with open(out, "a") as f:
            f.write(json.dumps(rec) + "\n")
    eval_s = time.time() - t0
    rows = sorted(read_jsonl(out), key=lambda r: r["frame"])
    metrics = read_jsonl(run / "metrics.jsonl")
    train_acc = metric_rows(metrics, ["disc_acc", "disc_ce"])
    ts = sorted(train_acc)
    write_csv(args.docs / "learning" / "peac_disc_pixels.csv", rows)
    plot(args.docs / "learning" / "peac_disc_pixels.png", [
        dict(ylabel="discriminator accuracy (5 masses)",
             series=[("held-out episodes", [r["frame"] for r in rows], [r["acc"] for r in rows]),
                     ("training batches", [s for s in ts if "disc_acc" in train_acc[s]],
                      [train_acc[s]["disc_acc"] for s in ts if "disc_acc" in train_acc[s]])],
             hlines=[(0.2, "chance 0.2")]),
        dict(ylabel="mean R_CE = -log q(e|h,s) (held-out)",
             series=[("held-out", [r["frame"] for r in rows], [r["r_ce"] for r in rows])],
             hlines=[(float(__import__("math").log(5)), "log 5 (uniform q)")]),
    ], "peac_disc_pixels: PEAC-LBS pre-training from 64x64 pixels on walker_mass (5 training masses)")
    last = rows[-1] if rows else dict(frame=0, acc=float("nan"), r_ce=float("nan"))
    ok = bool(rows) and last["acc"] >= 0.3
    verdict = (f"{'PASS' if ok else 'MISS'}: held-out discriminator accuracy {last['acc']:.3f} at {last['frame']} frames "
               f"(chance 0.2; 'clearly above' taken as >= 0.3), mean R_CE {last['r_ce']:.3f} (log 5 = 1.609); "
               "curve " + ", ".join(f"{r['frame'] // 1000}k:{r['acc']:.2f}" for r in rows))
    ids = sorted(int(k[5:]) for k in (rows[-1] if rows else {}) if k.startswith("acc_e"))
    head = "| frames | held-out acc | mean R_CE | " + " | ".join(f"acc e{e}" for e in ids) + " | points |"
    table = "\n".join([head, "|---" * (4 + len(ids)) + "|"] + [
        f"| {r['frame']} | {r['acc']:.3f} | {r['r_ce']:.3f} | " + " | ".join(f"{r[f'acc_e{e}']:.2f}" for e in ids)
        + f" | {r['points']} |" for r in rows])
    body = (table + f"\n\nHeld-out: 2 fresh episodes of 500 frames per training mass (env seeds 777000+, never used "
            f"by the trainer's SeedSequence seeds), the snapshot's eval policy; held-out evaluation of the "
            f"snapshots not evaluated before: {eval_s / 60:.1f} min.\n\n" + diagnosis(metrics))
    append_results(args.docs, "peac_disc_pixels", verdict, args.command, words, wall, body, not finished(run))
    return verdict


def eval_curve(run: Path) -> Dict[int, float]:
    """eval.jsonl -> {frame: mean return over all embodiments and episodes}."""
    import numpy as np

    by: Dict[int, List[float]] = {}
    for r in read_jsonl(run / "eval.jsonl"):
        by.setdefault(int(r["frame"]), []).extend(float(x) for x in r["returns"])
    return {f: float(np.mean(v)) for f, v in sorted(by.items())}


ARMS = {"finetune": "fine-tuned", "scratch": "from scratch"}


def pretrain_helps_figure(rows: List[dict], pretrain_frames: int, path: Path) -> None:
    """The pretrain_helps figure from its CSV rows (frame, <arm>_s<seed>, <arm>_mean): per seed and arm
    the eval curve, per arm the mean over seeds."""
    def num(v):
        return None if v in ("", None) else float(v)

    seeds = sorted({int(k[len("finetune_s"):]) for r in rows for k in r
                    if k.startswith("finetune_s") and k[len("finetune_s"):].isdigit()})
    series = []
    for key, arm in ARMS.items():
        for s in seeds:
            pts = [(int(r["frame"]), num(r.get(f"{key}_s{s}"))) for r in rows]
            pts = [(f, v) for f, v in pts if v is not None]
            series.append(dict(arm=arm, seed=s, xs=[f for f, _ in pts], ys=[v for _, v in pts]))
        pts = [(int(r["frame"]), num(r.get(f"{key}_mean"))) for r in rows]
        pts = [(f, v) for f, v in pts if v is not None]
        series.append(dict(arm=arm, mean=True, xs=[f for f, _ in pts], ys=[v for _, v in pts]))
    plot(path, [dict(ylabel="eval return (mass 1.0, stand)", series=series, hlines=[(RANDOM_STAND, "random ~135")])],
         f"pretrain_helps: PEAC-LBS pre-trained {pretrain_frames // 1000}k frames then fine-tuned, against "
         f"DreamerV2 from scratch; walker_mass stand, 20k frames, seeds {seeds}")


def read_csv(path: Path) -> List[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def replot(args) -> str:
    """Redraw a study's figure from docs/learning/NAME.csv (no run folders needed)."""
    learning = args.docs / "learning"
    if args.name != "pretrain_helps":
        raise SystemExit(f"--replot: the {args.name} figure also draws metrics.jsonl values that its CSV does not "
                         f"hold; run `python benchmarks/learning.py {args.name} --analyse` on its run folder")
    rows = read_csv(learning / "pretrain_helps.csv")
    # the fine-tuning starts from the final peac_disc_pixels snapshot: the last frame of that study's CSV
    pre = read_csv(learning / "peac_disc_pixels.csv")
    pretrain_helps_figure(rows, max(int(r["frame"]) for r in pre), learning / "pretrain_helps.png")
    return f"redrew {learning / 'pretrain_helps.png'} from {learning / 'pretrain_helps.csv'}"


def pretrain_helps(args) -> str:
    """Fine-tune the peac_disc_pixels pre-training (its final snapshot) on stand for 20k frames, against
    plain DreamerV2 from scratch for 20k frames with the same seed, env and schedule. Each --seed has its own
    pair of run folders; the analysis reports every seed present and the means over seeds."""
    import numpy as np

    pre = args.runs / "peac_disc_pixels"
    snaps = sorted((pre / "snapshots").glob("*.pt"), key=lambda p: int(p.stem)) if (pre / "DONE").exists() else []
    if not snaps:
        raise SystemExit(f"pretrain_helps fine-tunes the peac_disc_pixels pre-training: run "
                         f"`python benchmarks/learning.py peac_disc_pixels` first (no finished run in {pre})")
    snap = snaps[-1]
    sched = [*COMMON, "task=stand", "env.embodiments=train", f"env.eval_embodiments={STAND_ID}",
             "train.frames=20000", "train.eval_every=5000", "train.eval_episodes=3", *STAND_SCHEDULE,
             "train.snapshot_frames=[]", f"seed={args.seed}", *args.set]
    ft_words = [*sched, f"snapshot={snap}"]
    sc_words = [*sched, "method=dreamer"]
    ft_run, sc_run = (args.runs / f"pretrain_helps_finetune_s{args.seed}", args.runs / f"pretrain_helps_scratch_s{args.seed}")
    if not args.analyse:
        train_run("finetune", ft_words, ft_run)
        train_run("train", sc_words, sc_run)
    # Every seed with both runs finished (or, with --analyse, started) goes into the table and the means.
    seeds = sorted(int(d.name.rsplit("_s", 1)[1]) for d in args.runs.glob("pretrain_helps_finetune_s*")
                   if (args.runs / d.name.replace("finetune", "scratch")).exists())
    ft = {s: eval_curve(args.runs / f"pretrain_helps_finetune_s{s}") for s in seeds}
    sc = {s: eval_curve(args.runs / f"pretrain_helps_scratch_s{s}") for s in seeds}
    walls = {s: (time_of(args.runs / f"pretrain_helps_finetune_s{s}"), time_of(args.runs / f"pretrain_helps_scratch_s{s}"))
             for s in seeds}
    incomplete = not all(finished(args.runs / f"pretrain_helps_{k}_s{s}") for s in seeds for k in ("finetune", "scratch"))
    frames = sorted({f for s in seeds for f in (*ft[s], *sc[s])})

    def mean_at(curves, f):
        vals = [c[f] for c in curves.values() if f in c]
        return (float(np.mean(vals)), len(vals)) if vals else (float("nan"), 0)

    rows = []
    for f in frames:
        r = dict(frame=f)
        for s in seeds:
            r[f"finetune_s{s}"], r[f"scratch_s{s}"] = ft[s].get(f, ""), sc[s].get(f, "")
        r["finetune_mean"], r["finetune_seeds"] = mean_at(ft, f)
        r["scratch_mean"], r["scratch_seeds"] = mean_at(sc, f)
        rows.append(r)
    write_csv(args.docs / "learning" / "pretrain_helps.csv", rows)
    pretrain_helps_figure(rows, int(snap.stem), args.docs / "learning" / "pretrain_helps.png")
    last = max(frames) if frames else 0
    f_m, f_n = mean_at(ft, last)
    s_m, s_n = mean_at(sc, last)
    per_seed = ", ".join(f"seed {s}: {ft[s].get(last, float('nan')):.0f} vs {sc[s].get(last, float('nan')):.0f}" for s in seeds)
    verdict = (f"at {last} frames fine-tuned {f_m:.0f} (mean of {f_n} seeds) vs scratch {s_m:.0f} ({s_n} seeds), mass 1.0 "
               f"stand, pre-training {int(snap.stem)} frames: fine-tuned {'above' if f_m > s_m else 'not above'} scratch "
               f"({per_seed}; 3 eval episodes per point, {len(seeds)} seed(s): no significance claimed)")

    def fmt(v):
        return "" if v == "" else f"{v:.1f}"

    cols = [k for s in seeds for k in (f"finetune_s{s}", f"scratch_s{s}")] + ["finetune_mean", "scratch_mean"]
    table = ("| frames | " + " | ".join(cols) + " |\n" + "|---" * (len(cols) + 1) + "|\n" + "\n".join(
        f"| {r['frame']} | " + " | ".join(fmt(r[k]) for k in cols) + " |" for r in rows))
    body = (table + f"\n\nSnapshot: {snap} (the peac_disc_pixels run, seed 0; every fine-tuning seed starts from it). "
            + "Wall-clock per seed (fine-tune, scratch): "
            + ", ".join(f"seed {s}: {w[0] / 60:.1f} + {w[1] / 60:.1f} min" for s, w in walls.items())
            + f". Fine-tuning command words (seed {args.seed}): `{' '.join(ft_words)}`; scratch: `{' '.join(sc_words)}`.\n")
    wall = sum(a + b for a, b in walls.values())
    append_results(args.docs, "pretrain_helps", verdict, args.command, sc_words, wall, body, incomplete)
    return verdict


STUDIES = {"dreamer_walker_stand": dreamer_walker_stand, "peac_disc_pixels": peac_disc_pixels,
           "pretrain_helps": pretrain_helps}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("name", choices=sorted(STUDIES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "learning", help="run folders (default runs/learning)")
    p.add_argument("--docs", type=Path, default=ROOT / "docs", help="where results.md and learning/ go")
    p.add_argument("--analyse", action="store_true", help="only analyse the existing run folders")
    p.add_argument("--replot", action="store_true",
                   help="only redraw the study's figure from docs/learning/NAME.csv (pretrain_helps)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides applied last to every run of the study (e.g. a quick smoke run); "
                        "they are listed in the results section")
    args = p.parse_args(argv)
    args.command = "python benchmarks/learning.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    args.runs, args.docs = args.runs.resolve(), args.docs.resolve()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    verdict = replot(args) if args.replot else STUDIES[args.name](args)
    print(verdict)
    return 0


if __name__ == "__main__":
    sys.exit(main())
