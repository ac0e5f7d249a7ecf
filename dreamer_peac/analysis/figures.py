"""Figures: rliable interval estimates per arm, and learning curves with seed bands (matplotlib, Agg).

Arms are drawn in the paper's row order and named 'PAPER-NAME [variant]' (layout.arm_label).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional

import pandas as pd

from .aggregates import METRICS, RAW_METRICS
from .layout import arm_label, sort_arms
from .runs import SPLITS


def headless_matplotlib() -> None:
    """Select the Agg backend unless the caller already imported pyplot (then leave their choice)."""
    import sys
    import matplotlib
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")


def save_figure(fig, path: Path, dpi: int = 120, bbox_inches: Optional[str] = "tight") -> Path:
    """Write fig to path (creating its folder) and close it."""
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches=bbox_inches)
    plt.close(fig)
    return path


def plot_aggregates(points: Mapping, cis: Mapping, path: Path, title: str, raw: bool = False) -> Path:
    """rliable's interval-estimate figure: one row per arm, one panel per metric."""
    headless_matplotlib()
    from rliable import plot_utils
    arms = sort_arms(points)
    labels = [arm_label(a) for a in arms]
    pts = {arm_label(a): points[a] for a in arms}
    ivs = {arm_label(a): cis[a] for a in arms}
    names = list(RAW_METRICS if raw else METRICS)
    row_height = max(0.45, 1.5 / len(labels))
    height = row_height * len(labels)
    # rliable draws the first algorithm at the bottom: reversed, the paper's order reads top-down
    fig, _ = plot_utils.plot_interval_estimates(pts, ivs, metric_names=names, algorithms=labels[::-1],
                                                xlabel="Return" if raw else "Expert Normalized Score",
                                                row_height=row_height, xlabel_y_coordinate=-0.55 / height)
    fig.suptitle(title, y=1 + 0.6 / height, fontsize="x-large")
    return save_figure(fig, path)


def plot_curves(curves: pd.DataFrame, suite: str, task: str, path: Path) -> Path:
    """Eval return vs fine-tuning frames of one task, one panel per split: mean over seeds +- 1 std."""
    headless_matplotlib()
    import matplotlib.pyplot as plt
    d = curves[(curves["suite"] == suite) & (curves["task"] == task)]
    splits = [s for s in SPLITS if (d["split"] == s).any()]
    fig, axes = plt.subplots(1, len(splits), figsize=(5.2 * len(splits), 3.6), squeeze=False)
    arms = sort_arms(zip(d["method"], d["variant"]))
    colors = {a: plt.get_cmap("tab10")(i % 10) for i, a in enumerate(arms)}
    for ax, split in zip(axes[0], splits):
        for a in arms:
            c = d[(d["split"] == split) & (d["method"] == a[0]) & (d["variant"] == a[1])].sort_values("frame")
            if c.empty:
                continue
            x, y, s = c["frame"].to_numpy(), c["mean"].to_numpy(), c["std"].to_numpy()
            n = int(c["n_seeds"].max())
            ax.plot(x, y, color=colors[a], label=f"{arm_label(a)} (n={n})", marker="o" if len(x) < 3 else None)
            ax.fill_between(x, y - s, y + s, color=colors[a], alpha=0.2, linewidth=0)
        ax.set_title(f"{suite} {task}: {split} embodiments")
        ax.set_xlabel("fine-tuning frames")
        ax.set_ylabel("eval return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.text(0.5, -0.04, "line: mean over seeds; band: +-1 std over seeds", ha="center", fontsize="small")
    fig.tight_layout()
    return save_figure(fig, path)
