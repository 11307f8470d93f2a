"""Fig. 10-like plot: commanded waypoints against the path the POM really took.

matplotlib (Agg backend) is imported inside :func:`plot_writing` only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from handcli.files import atomic_output, plot_format

Array = NDArray[np.float64]


def writing_figure(waypoints_in_hand: Array, pom_path_in_hand: Array, errors_m: Array,
                   pen_up: NDArray[np.bool_] | None = None, iterations: Array | None = None,
                   reached: NDArray[np.bool_] | None = None, plane_axes: Array | None = None,
                   title: str = "", steered_errors_m: Array | None = None,
                   tol_m: float | None = None):  # -> matplotlib.figure.Figure
    """The figure of :func:`plot_writing` (for a caller, or a test, to inspect).

    Left: the letter plane: pen-down strokes solid, pen-up moves dotted (and the
    waypoints they lead to drawn hollow), waypoints numbered from 1 as on stderr, the
    POM's path. Right: the error per waypoint (bars; red when not reached, hatched
    after a pen-up move), the steered error (the estimate the controller steers by)
    as markers and the tolerance as a line, each waypoint's moves above its bar. One
    legend for the figure, below the panels. Args as :func:`plot_writing`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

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
    number = np.arange(1, n + 1)

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5.2), layout="constrained",
                                 gridspec_kw={"width_ratios": [1.1, 1]})
    for i in range(1, n):
        up = bool(pen[i])
        ax.plot(w2[i - 1:i + 1, 0], w2[i - 1:i + 1, 1], ls=":" if up else "-",
                color="tab:gray" if up else "tab:green", lw=1.2, alpha=0.8,
                label="pen-up move" if up else "stroke (pen down)")
    if len(p2):
        ax.plot(p2[:, 0], p2[:, 1], "-", color="tab:blue", lw=1.0, label="POM path")
        ax.plot(p2[:1, 0], p2[:1, 1], "s", color="tab:blue", ms=5, label="POM start")
    down = ~pen
    ax.plot(w2[down, 0], w2[down, 1], "o", color="tab:green", ms=6, mew=1.5,
            label="waypoint")
    if pen.any():
        ax.plot(w2[pen, 0], w2[pen, 1], "o", color="tab:gray", ms=7, mfc="none", mew=1.5,
                label="waypoint after a pen-up move")
    # numbers from 1 (as stderr counts), offset away from the letter's centre
    centre = w2.mean(axis=0) if n else np.zeros(2)
    for k, (x, y) in zip(number, w2, strict=True):
        d = np.array([x, y]) - centre
        d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else np.array([1.0, 1.0])
        ax.annotate(str(k), (x, y), textcoords="offset points", xytext=tuple(7 * d),
                    ha="center", va="center", fontsize=7, color="tab:green")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x in plane (mm)")
    ax.set_ylabel("y in plane (mm)")
    ax.grid(alpha=0.3)
    ax.set_title("waypoints and the POM path", fontsize=10)

    ok = np.ones(n, bool) if reached is None else np.asarray(reached, bool)
    for sel, colour, label in ((ok, "tab:blue", "error (reached)"),
                               (~ok, "tab:red", "error (not reached)")):
        if sel.any():
            bars = bx.bar(number[sel], err[sel] * 1e3, color=colour, label=label)
            for b, up in zip(bars, pen[sel], strict=True):
                if up:
                    b.set_hatch("//")
    if steered_errors_m is not None:
        st = np.asarray(steered_errors_m, float).reshape(-1) * 1e3
        bx.plot(number, st, "D", color="k", ms=4, ls="none",
                label="steered error (the estimate it steers by)")
    if tol_m is not None:
        bx.axhline(tol_m * 1e3, color="tab:orange", lw=1.0, ls="-",
                   label=f"tolerance {tol_m * 1e3:g} mm")
    if iterations is not None:
        for k, e, m in zip(number, err, np.asarray(iterations), strict=True):
            bx.annotate(str(int(m)), (k, e * 1e3), textcoords="offset points",
                        xytext=(0, 2), ha="center", fontsize=7)
    if n:
        bx.axhline(float(np.mean(err)) * 1e3, color="k", lw=0.8, ls="--",
                   label=f"mean error {np.mean(err) * 1e3:.3f} mm")
    bx.xaxis.set_major_locator(MaxNLocator(integer=True))
    bx.set_xlabel("waypoint" + (" (above a bar: its moves)" if iterations is not None
                                else ""))
    bx.set_ylabel("error at the end (mm)")
    bx.set_title("error per waypoint" + (" (hatched: after a pen-up move)" if pen.any()
                                         else ""), fontsize=10)
    bx.grid(alpha=0.3, axis="y")
    handles: dict[str, object] = {}
    for a in (ax, bx):
        for h, label in zip(*a.get_legend_handles_labels(), strict=True):
            if not label.startswith("_"):
                handles.setdefault(label, h)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center",
               ncols=3, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10, wrap=True)
    return fig


def plot_writing(path_png: str | Path, waypoints_in_hand: Array, pom_path_in_hand: Array,
                 errors_m: Array, pen_up: NDArray[np.bool_] | None = None,
                 iterations: Array | None = None, reached: NDArray[np.bool_] | None = None,
                 plane_axes: Array | None = None, title: str = "",
                 steered_errors_m: Array | None = None, tol_m: float | None = None) -> Path:
    """Write a PNG: the letter plane (left) and the error per waypoint (right).

    Args:
        path_png: output file.
        waypoints_in_hand: (n, 3) commanded waypoints, m.
        pom_path_in_hand: (m, 3) every POM position the loop saw, in order, m.
        errors_m: (n,) final position error per waypoint (true when known), m.
        pen_up: (n,) True where the move into waypoint i was a pen-up transit (drawn
            dotted); default: only the first.
        iterations: (n,) moves per waypoint (annotated on the bars).
        reached: (n,) reached flags (unreached bars drawn in red).
        plane_axes: (2, 3) hand-frame directions of the plot's x and y axes (default
            the hand's x and y: the plane normal to the hand's z axis).
        title: figure title (the caller puts the status in it).
        steered_errors_m: (n,) the error of the estimate the controller steers by, m.
        tol_m: the tolerance a waypoint is reached within, m.
    Returns:
        The PNG path.
    """
    fig = writing_figure(waypoints_in_hand, pom_path_in_hand, errors_m, pen_up, iterations,
                         reached, plane_axes, title, steered_errors_m, tol_m)
    import matplotlib.pyplot as plt

    out = Path(path_png)
    try:
        with atomic_output(out) as tmp:  # whole or not at all
            fig.savefig(tmp, dpi=110, format=plot_format(out))
    finally:
        plt.close(fig)
    return out
