"""Fig. 10-like plot: commanded waypoints against the path the POM really took.

matplotlib (Agg backend) is imported inside :func:`plot_writing` only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from handcli.files import atomic_output, plot_format

Array = NDArray[np.float64]
DPI = 110
"""The figure's resolution, dots per inch: the labels are placed at the size saved."""
SHARED_LABEL_PX = 6.0
"""Waypoints drawn closer than this (pixels) share one number label ("2,4")."""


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

    span = np.ptp(w2, axis=0) if n else np.ones(2)
    if span[0] > 2.5 * max(span[1], 1e-9) and n > 20:   # a long text: the panels stacked
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(11, 8.5), layout="constrained",
                                     dpi=DPI, gridspec_kw={"height_ratios": [1, 1]})
    else:
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5.2), layout="constrained",
                                     dpi=DPI, gridspec_kw={"width_ratios": [1.1, 1]})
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
    if n:
        bx.axhline(float(np.mean(err)) * 1e3, color="k", lw=0.8, ls="--",
                   label=f"mean error {np.mean(err) * 1e3:.3f} mm")
    bx.xaxis.set_major_locator(MaxNLocator(integer=True))
    bx.set_xlabel("waypoint")
    bx.set_ylabel("error at the end (mm)")
    bx.set_title("error per waypoint" + (" (hatched: after a pen-up move)" if pen.any()
                                         else ""), fontsize=10)
    bx.grid(alpha=0.3, axis="y")
    from matplotlib.patches import Patch

    handles: dict[str, object] = {}
    for a in (ax, bx):
        for h, label in zip(*a.get_legend_handles_labels(), strict=True):
            if not label.startswith("_"):
                handles.setdefault(label, h)
    for label, colour in (("error (reached)", "tab:blue"), ("error (not reached)", "tab:red")):
        if label in handles:     # a plain colour: the first bar of a kind may be hatched
            handles[label] = Patch(color=colour)
    if pen.any():
        handles["after a pen-up move (hatched)"] = Patch(facecolor="white", edgecolor="k",
                                                         hatch="//")
    fig.legend(list(handles.values()), list(handles), loc="outside lower center",
               ncols=3, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10, wrap=True)
    # the labels last, on the final layout (they take no part in it): placed where their
    # rendered boxes overlap no other label and no waypoint marker, else left out
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    _number_waypoints(ax, w2, pen, renderer)
    if iterations is not None:
        moves = np.asarray(iterations)
        shown = _label_bars(bx, number, err * 1e3, moves, renderer)
        bx.set_xlabel("waypoint (above a bar: its moves" + (
            ", where there is room)" if shown < n else ")"))
    return fig


def _free(box, taken: list) -> bool:
    """Whether ``box`` (display Bbox), padded by 1 px, overlaps none of ``taken``."""
    padded = box.padded(1.0)
    return not any(padded.overlaps(t) for t in taken)


def _number_waypoints(ax, w2: Array, pen: NDArray[np.bool_], renderer) -> None:
    """Number the waypoints from 1 (as stderr counts) in the letter-plane panel ``ax``.

    Waypoints drawn on top of each other (closer than SHARED_LABEL_PX) share one label
    ("2,4"). Each label tries sixteen places around its waypoint (eight directions, the
    one away from the letter's centre first, at two distances), and is
    left out when every place overlaps a label already placed or a waypoint marker;
    the first waypoint of every stroke is placed first. ``w2``: (n, 2) waypoints in the
    plot's plane, mm; ``pen``: (n,) pen-up flags.
    """
    n = len(w2)
    if n == 0:
        return
    from matplotlib.transforms import Bbox

    px = ax.transData.transform(w2)
    groups: list[list[int]] = []
    for i in range(n):
        for g in groups:
            if np.linalg.norm(px[g[0]] - px[i]) < SHARED_LABEL_PX:
                g.append(i)
                break
        else:
            groups.append([i])
    marker_r = 3.5 * ax.figure.dpi / 72.0        # a waypoint marker's radius, px
    taken = [Bbox.from_bounds(x - marker_r, y - marker_r, 2 * marker_r, 2 * marker_r)
             for x, y in px]
    centre = w2.mean(axis=0)
    order = sorted(groups, key=lambda g: (not pen[g].any(), g[0]))
    for g in order:
        x, y = w2[g[0]]
        d = np.array([x, y]) - centre
        start = np.arctan2(d[1], d[0]) if np.linalg.norm(d) > 1e-9 else np.pi / 4
        label = ax.annotate(",".join(str(i + 1) for i in g), (x, y), xytext=(0, 0),
                            textcoords="offset points", ha="center", va="center",
                            fontsize=7, color="tab:green")
        label.set_in_layout(False)
        for r, k in ((r, k) for r in (8, 12) for k in range(8)):
            a = start + k * np.pi / 4
            label.xyann = (r * np.cos(a), r * np.sin(a))
            box = label.get_window_extent(renderer)
            if _free(box, taken):
                taken.append(box.padded(1.0))
                break
        else:
            label.remove()


def _label_bars(bx, number: NDArray[np.int64], heights: Array, moves: NDArray[np.int64],
                renderer) -> int:
    """Each waypoint's moves above its bar in ``bx``, left to right, a label left out
    where it would overlap one already placed. ``number``: (n,) waypoint numbers;
    ``heights``: (n,) bar heights, mm; ``moves``: (n,) moves per waypoint. Returns the
    number of labels shown."""
    taken: list = []
    for k, h, m in zip(number, heights, moves, strict=True):
        label = bx.annotate(str(int(m)), (k, h), textcoords="offset points", xytext=(0, 2),
                            ha="center", va="bottom", fontsize=7)
        label.set_in_layout(False)
        box = label.get_window_extent(renderer)
        if _free(box, taken):
            taken.append(box.padded(1.0))
        else:
            label.remove()
    return len(taken)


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
            fig.savefig(tmp, dpi=DPI, format=plot_format(out))
    finally:
        plt.close(fig)
    return out
