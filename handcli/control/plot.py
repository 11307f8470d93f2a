"""Fig. 10-like plot: commanded waypoints against the path the POM really took.

matplotlib (Agg backend) is imported inside :func:`plot_writing` only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from handcli.files import atomic_output, plot_format

Array = NDArray[np.float64]


def plot_writing(path_png: str | Path, waypoints_in_hand: Array, pom_path_in_hand: Array,
                 errors_m: Array, pen_up: NDArray[np.bool_] | None = None,
                 iterations: Array | None = None, reached: NDArray[np.bool_] | None = None,
                 plane_axes: Array | None = None, title: str = "") -> Path:
    """Write a PNG: the letter plane (left) and the error per waypoint (right).

    Args:
        path_png: output file.
        waypoints_in_hand: (n, 3) commanded waypoints, m.
        pom_path_in_hand: (m, 3) every POM position the loop saw, in order, m.
        errors_m: (n,) final position error per waypoint, m.
        pen_up: (n,) True where the move into waypoint i was a pen-up transit (drawn
            dashed); default: only the first.
        iterations: (n,) iterations per waypoint (annotated on the bars).
        reached: (n,) reached flags (unreached bars drawn in red).
        plane_axes: (2, 3) hand-frame directions of the plot's x and y axes (default
            the hand's x and y: the plane normal to the hand's z axis).
        title: figure title.
    Returns:
        The PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    W = np.asarray(waypoints_in_hand, float).reshape(-1, 3)
    P = np.asarray(pom_path_in_hand, float).reshape(-1, 3)
    err = np.asarray(errors_m, float).reshape(-1)
    n = len(W)
    axes = np.array([[1.0, 0, 0], [0, 1.0, 0]]) if plane_axes is None else np.asarray(
        plane_axes, float)
    pen = np.zeros(n, bool) if pen_up is None else np.asarray(pen_up, bool)
    if pen_up is None and n:
        pen[0] = True
    origin = W[0] if n else (P[0] if len(P) else np.zeros(3))
    w2 = (W - origin) @ axes.T * 1e3
    p2 = (P - origin) @ axes.T * 1e3

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.6),
                                 gridspec_kw={"width_ratios": [1.1, 1]})
    # commanded letter: pen-down segments between consecutive waypoints
    for i in range(1, n):
        style = dict(color="tab:green", lw=1.2, alpha=0.6)
        ax.plot(w2[i - 1:i + 1, 0], w2[i - 1:i + 1, 1], ls=":" if pen[i] else "-", **style)
    if len(p2):
        ax.plot(p2[:, 0], p2[:, 1], "-", color="tab:blue", lw=1.0, label="POM path")
        ax.plot(p2[:1, 0], p2[:1, 1], "s", color="tab:blue", ms=5, label="start")
    ax.plot(w2[:, 0], w2[:, 1], "o", color="tab:green", ms=6, mfc="none", mew=1.5,
            label="waypoints")
    for i, (x, y) in enumerate(w2):
        ax.annotate(str(i), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7,
                    color="tab:green")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x in plane (mm)")
    ax.set_ylabel("y in plane (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title("commanded waypoints vs POM path")

    ok = np.ones(n, bool) if reached is None else np.asarray(reached, bool)
    colours = np.where(ok, "tab:blue", "tab:red")
    bx.bar(np.arange(n), err * 1e3, color=colours)
    if iterations is not None:
        for i, (e, k) in enumerate(zip(err, np.asarray(iterations), strict=True)):
            bx.annotate(str(int(k)), (i, e * 1e3), textcoords="offset points", xytext=(0, 2),
                        ha="center", fontsize=7)
    if n:
        bx.axhline(float(np.mean(err)) * 1e3, color="k", lw=0.8, ls="--",
                   label=f"mean {np.mean(err) * 1e3:.3f} mm")
        bx.legend(fontsize=8)
    bx.set_xlabel("waypoint" + (" (numbers: iterations)" if iterations is not None else ""))
    bx.set_ylabel("final position error (mm)")
    bx.set_title("error per waypoint")
    bx.grid(alpha=0.3, axis="y")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path_png)
    try:
        with atomic_output(out) as tmp:  # whole or not at all
            fig.savefig(tmp, dpi=110, format=plot_format(out))
    finally:
        plt.close(fig)
    return out
