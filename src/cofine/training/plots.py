"""Training-curve figure of a run: loss terms, δ, accuracy and M_cal set size per epoch."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

from cofine.io import atomic_open


def plot_curves(log: Sequence[dict], path: str | Path, title: str = "") -> None:
    """Write ``curves.png`` (matplotlib Agg) from the per-epoch records of ``log.jsonl``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in log]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    ax = axes[0]
    for key in ("loss", "ce", "cp", "ui"):
        if any(key in r for r in log):
            ax.plot(epochs, [r.get(key) for r in log], marker=".", label=key)
    ax.set_title("loss terms")
    ax.legend()
    ax = axes[1]
    ax.plot(epochs, [r["delta"] for r in log], marker=".", color="C3")
    ax.set_title("δ (Alg. 1 threshold)")
    ax.set_ylim(bottom=0)
    ax = axes[2]
    ax.plot(epochs, [r.get("train_acc") for r in log], marker=".", label="train top-1")
    cal = [(r["epoch"], r["cal"]) for r in log if r.get("cal")]
    if cal:
        ax.plot([e for e, _ in cal], [c["top1_step_accuracy"] for _, c in cal], "s-", label="M_cal top-1")
        ax2 = ax.twinx()
        ax2.plot([e for e, _ in cal], [c["set_size"] for _, c in cal], "^--", color="C2", label="M_cal set size")
        ax2.set_ylabel("mean set size")
        ax2.legend(loc="lower right")
    ax.set_ylim(0, 1)
    ax.set_title("accuracy / set size")
    ax.legend(loc="upper left")
    for ax in axes:
        ax.set_xlabel("epoch")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    with atomic_open(path, "wb") as f:
        f.write(buf.getvalue())
