"""Fig. 8-style plot of an estimation run: each joint's estimate with its spread
against the truth over the iterations, and the largest error (when known).

One legend for the figure (in the panel the joints leave free, else below the
panels), integer iteration ticks, a log axis labelled in plain numbers (0.01, 0.1),
and the run's status (converged, not converged, model mismatch) in the title.
matplotlib (Agg backend) is imported inside :func:`estimation_figure` only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from handcli.files import atomic_output, plot_format

STATUS_WORDS = {"converged": "converged", "not_converged": "not converged",
                "model_mismatch": "model mismatch"}
"""The title's word for each :attr:`EstimateResult.status`."""


def _plain_number(v: float, _pos: Any = None) -> str:
    """A log-axis tick as a plain number: 0.01, 0.1, 1 (not 10^-2 or 6x10^-2)."""
    return f"{v:g}"


def estimation_figure(result: Any):  # -> matplotlib.figure.Figure
    """The figure of :func:`plot_estimation` (for a caller, or a test, to inspect).

    Panels: one per joint (estimate and the band estimate +- 2 std, truth when known),
    then the largest |error|, the largest std (the bands') and the largest filter std
    (the one that judges convergence, :attr:`IterationRecord.max_std`) per iteration on
    a log axis ticked at 1, 2 and 5 of every decade, with the convergence threshold.
    Returns the matplotlib Figure (the caller closes it).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

    recs = [r for r in result.per_iteration if r.mean is not None]
    names = result.hand.joint_names
    n = len(names)
    it = np.array([r.iteration for r in recs], dtype=int)
    mean = np.array([r.mean for r in recs]) if recs else np.zeros((0, n))
    std = np.array([r.std for r in recs]) if recs else np.zeros((0, n))
    truth = np.array([r.truth if r.truth is not None else np.full(n, np.nan) for r in recs]) \
        if recs else np.zeros((0, n))
    cols = 2
    rows = (n + 1) // cols + 1
    fig, axes = plt.subplots(rows, cols, figsize=(10, 2.3 * rows), sharex=True,
                             layout="constrained")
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
    bottom = axes[-1, 0]
    err = [r.max_abs_error_rad for r in recs]
    if any(e is not None for e in err):
        bottom.plot(it, [np.nan if e is None else e for e in err], "o-", color="tab:red",
                    label="largest |error|")
    bottom.plot(it, std.max(axis=1) if len(std) else [], "s-", color="tab:blue",
                label="largest std (the bands)")
    bottom.plot(it, [r.max_std for r in recs], "^--", color="tab:purple", ms=5,
                label="largest filter std (judges convergence)")
    bottom.axhline(result.settings.converge_std, color="gray", ls="--", lw=0.8,
                   label=f"convergence ({result.settings.converge_std:g} rad)")
    bottom.set_yscale("log")
    bottom.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    bottom.yaxis.set_major_formatter(FuncFormatter(_plain_number))
    bottom.yaxis.set_minor_formatter(NullFormatter())
    bottom.set_ylabel("rad")
    bottom.set_title("largest error and std", fontsize=9)
    for ax in axes.flat:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in axes[-1]:
        ax.set_xlabel("iteration")
        ax.tick_params(labelbottom=True)
    for k in range(n, (rows - 1) * cols):
        axes[k // cols, k % cols].axis("off")
    # one legend for the figure: every panel's entries once, where a panel is free
    handles: dict[str, Any] = {}
    for ax in axes.flat:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    spare = axes[-1, 1]
    spare.axis("off")
    spare.legend(list(handles.values()), list(handles), loc="center", fontsize=8,
                 frameon=False)
    status = STATUS_WORDS.get(getattr(result, "status", ""),
                              "converged" if result.converged else "not converged")
    fig.suptitle(f"{result.hand.name}: {status} after {result.iterations} iterations",
                 fontsize=10)
    return fig


def plot_estimation(result: Any, path: str | Path) -> None:
    """Write the figure of :func:`estimation_figure` as a PNG to ``path``."""
    fig = estimation_figure(result)   # selects the Agg backend first
    import matplotlib.pyplot as plt

    try:
        with atomic_output(path) as tmp:  # whole or not at all
            fig.savefig(tmp, dpi=110, format=plot_format(path))
    finally:
        plt.close(fig)
