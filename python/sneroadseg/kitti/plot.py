"""Precision-recall curves of an evaluation, one line per category.

>>> import numpy as np, tempfile, os
>>> from sneroadseg.kitti import Accumulator
>>> acc = Accumulator(); road = np.arange(100).reshape(10, 10) >= 40
>>> acc.add(np.linspace(0, 1, 100).reshape(10, 10), road)
>>> path = os.path.join(tempfile.mkdtemp(), "pr.png")
>>> plot_pr_curves({"um_road": acc.result()}, path)
>>> os.path.getsize(path) > 0
True
"""
from __future__ import annotations

import os

from ..io import atomic_path
from .metrics import Metrics


def plot_pr_curves(results: dict[str, Metrics], path: str | os.PathLike, title: str | None = None) -> None:
    """Write a PNG with the precision-recall curve of each category, MaxF points marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not results:
        raise ValueError("no results to plot")
    fig, ax = plt.subplots(figsize=(6, 5), dpi=100)
    for cat, m in results.items():
        line, = ax.plot(m.recall_curve * 100, m.precision_curve * 100,
                        label=f"{cat} (MaxF {100 * m.maxf:.2f}, AP {100 * m.ap:.2f})")
        ax.plot([100 * m.recall], [100 * m.precision], "o", color=line.get_color())
    ax.set_xlabel("recall [%]")
    ax.set_ylabel("precision [%]")
    ax.set_xlim(0, 100.5)
    ax.set_ylim(0, 100.5)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(title or "KITTI road: precision-recall")
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
