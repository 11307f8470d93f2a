"""The plots, rendered (matplotlib Agg) and read back artist by artist: lines,
labels, legend entries, tick values, titles."""

from __future__ import annotations

import io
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
        # the filter std (judges convergence) below the reported one (the bands)
        recs.append(IterationRecord(k, 500.0, float(std.max()) / 4, float(np.max(np.abs(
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
                           "largest std (the bands)",
                           "largest filter std (judges convergence)",
                           "convergence (0.01 rad)"]
        titles = [ax.get_title() for ax in axes]
        assert titles[:6] == res.hand.joint_names
        for ax in axes[:6]:                        # estimate and truth lines per joint
            lines = ax.get_lines()
            np.testing.assert_allclose(lines[0].get_ydata(),
                                       [r.mean[titles.index(ax.get_title())]
                                        for r in res.per_iteration])
        bottom = next(ax for ax in axes if ax.get_yscale() == "log")
        by_label = {ln.get_label(): ln for ln in bottom.get_lines()}
        np.testing.assert_allclose(by_label["largest filter std (judges convergence)"]
                                   .get_ydata(), [r.max_std for r in res.per_iteration])
        np.testing.assert_allclose(by_label["largest std (the bands)"].get_ydata(),
                                   [r.std.max() for r in res.per_iteration])
        ticks = [t for t in bottom.get_xticks() if bottom.get_xlim()[0] <= t
                 <= bottom.get_xlim()[1]]
        assert ticks and all(float(t).is_integer() for t in ticks)   # integer iterations
        labels = [t.get_text() for t in bottom.get_yticklabels() if t.get_text()]
        assert labels and all(re_plain(s) for s in labels), labels   # 0.01, 0.1: no 10^x
        lo, hi = bottom.get_ylim()
        shown = [t for t in bottom.get_yticks() if lo <= t <= hi]
        assert len(shown) >= 3, shown       # more than one decade's end to read it by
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


def _boxes_disjoint(texts, renderer) -> None:
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in texts]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert not boxes[i][1].overlaps(boxes[j][1]), (boxes[i][0], boxes[j][0])


def test_writing_figure_labels_do_not_overlap_on_a_long_word() -> None:
    """'handwriting' (80 waypoints, 24 strokes, some waypoints coincident): the
    waypoint numbers and the moves above the bars are measured by the renderer and
    never overlap; every stroke's first waypoint is numbered, coincident waypoints share
    one label ('2,4'), each label sits at its waypoints, and most waypoints are
    numbered."""
    import matplotlib.pyplot as plt

    from handcli.control.letters import text_waypoints

    path2d = text_waypoints("handwriting", height=0.012, spacing=0.006)
    w2 = path2d.points
    n = len(w2)
    wps = np.c_[w2, np.zeros(n)]
    rng = np.random.default_rng(3)
    pom = np.concatenate([[[0.0, 0.0, 0.0]], wps + rng.normal(0, 3e-4, wps.shape)])
    err = np.abs(rng.normal(1e-3, 5e-4, n))
    its = rng.integers(0, 11, n)
    fig = writing_figure(wps, pom, err, path2d.pen_up, iterations=its,
                         reached=err < 1e-3, steered_errors_m=err / 3, tol_m=3e-4,
                         title="'handwriting' (dls)")
    try:
        fig.savefig(io.BytesIO(), format="png", dpi=110)   # the layout as saved
        r = fig.canvas.get_renderer()
        ax, bx = fig.axes[:2]
        _boxes_disjoint(ax.texts, r)
        _boxes_disjoint(bx.texts, r)
        numbered: dict[int, object] = {}
        for t in ax.texts:
            for k in t.get_text().split(","):
                assert int(k) not in numbered
                numbered[int(k)] = t
                at = ax.transData.transform([t.xy, (w2[int(k) - 1] - w2[0]) * 1e3])
                assert np.linalg.norm(at[0] - at[1]) < 6.0, (k, t.get_text())
        firsts = np.flatnonzero(path2d.pen_up) + 1
        assert set(firsts.tolist()) <= set(numbered), sorted(set(firsts) - set(numbered))
        assert len(numbered) >= 0.8 * n, len(numbered)
        # the legend's bar entries are plain colours; the hatching has its own entry
        leg = fig.legends[0]
        kinds = {t.get_text(): h for t, h in zip(leg.get_texts(), leg.legend_handles,
                                                strict=True)}
        assert not kinds["error (reached)"].get_hatch()
        assert not kinds["error (not reached)"].get_hatch()
        assert kinds["after a pen-up move (hatched)"].get_hatch() == "//"
        # the moves above the bars: each the count of the bar it sits on
        for t in bx.texts:
            k = round(t.xy[0])
            assert t.get_text() == str(its[k - 1])
    finally:
        plt.close(fig)
