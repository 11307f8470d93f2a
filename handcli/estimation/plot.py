"""Fig. 8-style plot of an estimation run: each joint's estimate with its spread
against the truth over the iterations, and the largest error (when known)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from handcli.files import atomic_output, plot_format


def plot_estimation(result: Any, path: str | Path) -> None:
    """Write a PNG: one panel per joint (estimate +- 2 std, truth, bound when known) and a
    bottom panel with the largest |error| and the largest std per iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [r for r in result.per_iteration if r.mean is not None]
    names = result.hand.joint_names
    n = len(names)
    it = np.array([r.iteration for r in recs])
    mean = np.array([r.mean for r in recs]) if recs else np.zeros((0, n))
    std = np.array([r.std for r in recs]) if recs else np.zeros((0, n))
    truth = np.array([r.truth if r.truth is not None else np.full(n, np.nan) for r in recs]) \
        if recs else np.zeros((0, n))
    cols = 2
    rows = (n + 1) // cols + 1
    fig, axes = plt.subplots(rows, cols, figsize=(10, 2.2 * rows), sharex=True)
    axes = np.atleast_2d(axes)
    for j, name in enumerate(names):
        ax = axes[j // cols, j % cols]
        ax.fill_between(it, mean[:, j] - 2 * std[:, j], mean[:, j] + 2 * std[:, j],
                        color="tab:blue", alpha=0.25, label="estimate +- 2 std")
        ax.plot(it, mean[:, j], color="tab:blue", label="estimate")
        if np.any(np.isfinite(truth[:, j])):
            ax.plot(it, truth[:, j], color="tab:red", label="truth")
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("rad")
        if j == 0:
            ax.legend(fontsize=7, loc="best")
    bottom = axes[-1, 0]
    err = [r.max_abs_error_rad for r in recs]
    if any(e is not None for e in err):
        bottom.plot(it, [np.nan if e is None else e for e in err], "o-", color="tab:red",
                    label="max |error|")
    bottom.plot(it, std.max(axis=1) if len(std) else [], "s-", color="tab:blue",
                label="max std")
    bottom.axhline(result.settings.converge_std, color="gray", ls="--", lw=0.8,
                   label="convergence (0.01 rad)")
    bottom.set_yscale("log")
    bottom.set_xlabel("iteration")
    bottom.legend(fontsize=7)
    for k in range(n, (rows - 1) * cols):
        axes[k // cols, k % cols].axis("off")
    axes[-1, 1].axis("off")
    fig.suptitle(f"{result.hand.name}: {'converged' if result.converged else 'not converged'} "
                 f"after {result.iterations} iterations", fontsize=10)
    fig.tight_layout()
    try:
        with atomic_output(path) as tmp:  # whole or not at all
            fig.savefig(tmp, dpi=110, format=plot_format(path))
    finally:
        plt.close(fig)
