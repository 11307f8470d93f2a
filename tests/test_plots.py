"""The plots, rendered (matplotlib Agg) and read back artist by artist: lines,
labels, legend entries, tick values, titles."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from handcli.control.plot import plot_writing, writing_figure
from handcli.description import load_hand
from handcli.estimation.filter import FilterSettings
from handcli.estimation.plot import estimation_figure, plot_estimation
from handcli.estimation.session import IterationRecord


def _result(status: str, n_iter: int = 7, seed: int = 0):
    hand = load_hand("model_o")
    rng = np.random.default_rng(seed)
    truth = rng.uniform(0.2, 1.0, 6)
    recs = []
    for k in range(1, n_iter + 1):
        std = np.full(6, 0.1 / k)
        mean = truth + rng.normal(0, 0.5, 6) * std
        recs.append(IterationRecord(k, 500.0, float(std.max()), float(np.max(np.abs(
            mean - truth))), float(std.max()), 1, 0, True, False, mean=mean, std=std,
            truth=truth))
    return SimpleNamespace(per_iteration=recs, hand=hand, settings=FilterSettings(),
                           iterations=n_iter, converged=status == "converged",
                           status=status)


@pytest.mark.parametrize("status, word", [("converged", "converged"),
                                          ("not_converged", "not converged"),
                                          ("model_mismatch", "model mismatch")])
def test_estimation_figure_contents(status: str, word: str) -> None:
    import matplotlib.pyplot as plt

    res = _result(status)
    fig = estimation_figure(res)
    try:
        fig.canvas.draw()
        assert fig._suptitle.get_text() == f"model_o: {word} after 7 iterations"
        axes = fig.axes
        legends = [ax.get_legend() for ax in axes if ax.get_legend() is not None]
        assert len(legends) == 1                                 # one legend for the figure
        entries = [t.get_text() for t in legends[0].get_texts()]
        assert entries == ["estimate +- 2 std", "estimate", "truth", "largest |error|",
                           "largest std", "convergence (0.01 rad)"]
        titles = [ax.get_title() for ax in axes]
        assert titles[:6] == res.hand.joint_names
        for ax in axes[:6]:                        # estimate and truth lines per joint
            lines = ax.get_lines()
            np.testing.assert_allclose(lines[0].get_ydata(),
                                       [r.mean[titles.index(ax.get_title())]
                                        for r in res.per_iteration])
        bottom = next(ax for ax in axes if ax.get_yscale() == "log")
        ticks = [t for t in bottom.get_xticks() if bottom.get_xlim()[0] <= t
                 <= bottom.get_xlim()[1]]
        assert ticks and all(float(t).is_integer() for t in ticks)   # integer iterations
        labels = [t.get_text() for t in bottom.get_yticklabels() if t.get_text()]
        assert labels and all(re_plain(s) for s in labels), labels   # 0.01, 0.1: no 10^x
        assert bottom.get_xlabel() == "iteration"
    finally:
        plt.close(fig)


def re_plain(label: str) -> bool:
    import re

    return re.fullmatch(r"[0-9.e+-]+", label.replace("\u2212", "-")) is not None \
        and "x" not in label


def test_plot_estimation_writes_the_figure(tmp_path) -> None:
    from matplotlib.image import imread

    out = tmp_path / "e.png"
    plot_estimation(_result("converged"), out)
    assert imread(out).shape[1] > 800


def _writing(n: int = 6):
    rng = np.random.default_rng(1)
    wps = np.c_[rng.uniform(-0.006, 0.006, (n, 2)), np.zeros(n)]
    path = np.concatenate([[[0.0, 0.0, 0.0]], wps + rng.normal(0, 3e-4, wps.shape)])
    err = np.linalg.norm(path[1:] - wps, axis=1)
    pen = np.zeros(n, bool)
    pen[[0, 3]] = True
    return wps, path, err, pen


def test_writing_figure_contents() -> None:
    import matplotlib.pyplot as plt

    wps, path, err, pen = _writing()
    steered = err / 3
    reached = np.array([True, True, False, True, True, True])
    fig = writing_figure(wps, path, err, pen, iterations=np.array([2, 3, 10, 1, 4, 2]),
                         reached=reached, title="'R' (dls), estimate converged: 5/6",
                         steered_errors_m=steered, tol_m=3e-4)
    try:
        fig.canvas.draw()
        ax, bx = fig.axes[:2]
        assert fig._suptitle.get_text() == "'R' (dls), estimate converged: 5/6"
        # waypoints numbered from 1, as on stderr
        numbers = sorted(int(t.get_text()) for t in ax.texts)
        assert numbers == [1, 2, 3, 4, 5, 6]
        # pen-up moves dotted (the move into waypoint 4), strokes solid
        styles = {ln.get_label(): ln.get_linestyle() for ln in ax.get_lines()}
        assert styles["pen-up move"] == ":" and styles["stroke (pen down)"] == "-"
        assert sum(ln.get_label() == "pen-up move" for ln in ax.get_lines()) == 1
        # one legend for the figure, naming every kind of artist
        assert all(a.get_legend() is None for a in (ax, bx)) and len(fig.legends) == 1
        entries = {t.get_text() for t in fig.legends[0].get_texts()}
        assert {"pen-up move", "stroke (pen down)", "POM path", "waypoint",
                "waypoint after a pen-up move", "error (reached)", "error (not reached)",
                "tolerance 0.3 mm", "steered error (the estimate it steers by)"} <= entries
        # bars at waypoints 1..6 with the errors in mm; hatched after a pen-up move
        bars = sorted((p for p in bx.patches), key=lambda p: p.get_x())
        np.testing.assert_allclose([b.get_x() + b.get_width() / 2 for b in bars],
                                   np.arange(1, 7))
        np.testing.assert_allclose([b.get_height() for b in bars], err * 1e3)
        assert [bool(b.get_hatch()) for b in bars] == pen.tolist()
        assert all(float(t).is_integer() for t in bx.get_xticks())
        steered_line = next(ln for ln in bx.get_lines() if ln.get_label().startswith(
            "steered"))
        np.testing.assert_allclose(steered_line.get_ydata(), steered * 1e3)
        # labels do not overlap: the waypoint numbers' boxes are disjoint
        r = fig.canvas.get_renderer()
        boxes = [t.get_window_extent(r) for t in ax.texts]
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                assert not boxes[i].overlaps(boxes[j]), (ax.texts[i].get_text(),
                                                         ax.texts[j].get_text())
    finally:
        plt.close(fig)


def test_plot_writing_writes_the_figure(tmp_path) -> None:
    wps, path, err, pen = _writing()
    out = plot_writing(tmp_path / "w.png", wps, path, err, pen)
    assert out.exists() and out.stat().st_size > 10_000
