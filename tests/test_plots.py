"""The plots, rendered (matplotlib Agg) and read back artist by artist: lines,
labels, legend entries, tick values, titles."""

from __future__ import annotations

import dataclasses
import io
import re
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.control.plot import plot_writing, writing_figure
from handcli.description import load_hand
from handcli.estimation.filter import FilterSettings
from handcli.estimation.plot import estimation_figure, plot_estimation
from handcli.estimation.session import IterationRecord
from handcli.logs.reader import read_log
from handcli.run.recorded import plot_prediction, predict_log, prediction_figure
from handcli.run.synthetic_recording import make_recording, true_hand_of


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


# ------------------------------------------------------------------ predict


@pytest.fixture(scope="module")
def predicted_log(tmp_path_factory):
    """``predict`` on a generated log: 20 s of continuous twiddles in the model world of
    the described Model O, imported by ``log import`` as a lab's CSV would be."""
    hand = load_hand("model_o")
    rec = make_recording(true_hand_of(hand, 0.0, 1.0), seconds=20.0, seed=3,
                         tag_pos_sigma=0.0001, tag_rot_sigma=0.002, window=0.4,
                         amplitude=0.1)
    d = tmp_path_factory.mktemp("predict")
    (d / "rec.csv").write_text(rec.csv_text)
    args = ["log", "import", str(d / "rec.csv"), "--hand", "model_o", "-o",
            str(d / "rec.mcap")]
    t = rec.truth
    for name, zero, sign in zip(t["motor_names"], t["motor_zero_ticks"], t["motor_sign"],
                                strict=True):
        args += ["--motor", f"{name}=motor_{name}", "--motor-zero", f"{name}={zero}",
                 "--motor-sign", f"{name}={sign}"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return predict_log(read_log(d / "rec.mcap"), hand, sigma_p=0.0001, sigma_r=0.002)


def _said(js: dict, what: str) -> str:
    """The verdict in ``what`` as predict's JSON says it (the title's words)."""
    lost = [b for b in ("still", "linear") if not js[f"model_beats_{b}_{what}"]]
    return {(): "beats both baselines", ("still",): "LOSES to the object staying still",
            ("linear",): "LOSES to the linear map",
            ("still", "linear"): "LOSES to both baselines"}[tuple(lost)]


def _check_prediction_figure(p) -> None:
    import matplotlib.pyplot as plt

    js = p.to_json()
    for b in ("still", "linear"):                    # the JSON's verdict is the RMS order
        for what, key in (("position", "rms_position_mm"),
                          ("rotation", "rms_rotation_deg")):
            assert js[f"model_beats_{b}_{what}"] == (js["model"][key] < js[b][key])
    pos, rot = _said(js, "position"), _said(js, "rotation")
    verdict = " ".join(p.verdict)
    assert ("LOSES to the linear map in position" in verdict) == \
        (not js["model_beats_linear_position"])
    assert ("LOSES to the object staying still in rotation" in verdict) == \
        (not js["model_beats_still_rotation"])
    fig = prediction_figure(p)
    try:
        fig.savefig(io.BytesIO(), format="png", dpi=110)      # the layout as saved
        title = fig._suptitle.get_text()
        assert title == (f"{p.hand}: the model {pos} in position and rotation" if pos == rot
                         else f"{p.hand}: the model {pos} in position, {rot} in rotation")
        axes = fig.axes
        assert len(axes) == 2
        legends = [a.get_legend() for a in axes if a.get_legend() is not None]
        assert len(legends) + len(fig.legends) == 1              # one legend
        assert [t.get_text() for t in legends[0].get_texts()] == [
            "model (Gamma from the motor moves)", "object stays still",
            "linear map (motor to pose)"]
        for a, k, scale, unit, key in ((axes[0], 0, 1e3, "mm", "rms_position_mm"),
                                       (axes[1], 1, None, "deg", "rms_rotation_deg")):
            lines = {ln.get_label(): ln for ln in a.get_lines()}
            for name, label in (("model", "model (Gamma from the motor moves)"),
                                ("still", "object stays still"),
                                ("linear", "linear map (motor to pose)")):
                e = p.errors[name][k]
                want = e * scale if scale else np.degrees(e)
                np.testing.assert_allclose(lines[label].get_ydata(), want)
                np.testing.assert_allclose(lines[label].get_xdata(), p.t_s)
            assert a.get_ylabel().endswith(f"error, {unit}")
            shown = a.get_title()
            for name in ("model", "still", "linear map"):
                b = js["linear" if name == "linear map" else name][key]
                assert f"{name} {b:.3g}" in shown, shown
            assert a.get_ylim()[0] == 0.0                 # errors read from zero
            labels = [t.get_text() for t in a.get_yticklabels() if t.get_text()]
            assert len(labels) >= 3 and all(re_plain(s) for s in labels), labels
        bottom = axes[1]
        assert bottom.get_xlabel() == "time from the log's start, s"
        lo, hi = bottom.get_xlim()
        ticks = [t for t in bottom.get_xticks() if lo <= t <= hi]
        assert len(ticks) >= 3 and all(float(t).is_integer() for t in ticks), ticks
        labels = [t.get_text() for t in bottom.get_xticklabels() if t.get_text()]
        assert labels and all(re.fullmatch(r"[0-9]+", s) for s in labels), labels
    finally:
        plt.close(fig)


def test_prediction_figure_on_a_generated_log(predicted_log) -> None:
    """The model describes this world: the title says it beats both baselines, as the
    JSON's verdict does."""
    js = predicted_log.to_json()
    assert all(js[f"model_beats_{b}_{w}"] for b in ("still", "linear")
               for w in ("position", "rotation"))
    _check_prediction_figure(predicted_log)


def _rms(ep, er) -> dict[str, float]:
    """A summary as predict's (RMS and worst errors, mm and deg) of errors in m, rad."""
    return {"rms_position_mm": float(np.sqrt(np.mean(ep**2)) * 1e3),
            "max_position_mm": float(np.max(ep) * 1e3),
            "rms_rotation_deg": float(np.degrees(np.sqrt(np.mean(er**2)))),
            "max_rotation_deg": float(np.degrees(np.max(er)))}


def test_prediction_figure_says_where_the_model_loses(predicted_log) -> None:
    """The same prediction with the baselines' errors rescaled below the model's, one
    each way: the title names each loss in the words of predict's verdict."""
    p = predicted_log
    em_p, em_r = p.errors["model"]
    still = (0.5 * em_p, p.errors["still"][1])              # still wins in position
    linear = (p.errors["linear"][0], 0.5 * em_r)            # linear wins in rotation
    q = dataclasses.replace(p, still=_rms(*still), linear=_rms(*linear),
                            errors={"model": (em_p, em_r), "still": still,
                                    "linear": linear}, verdict=[])
    js = q.to_json()
    assert not js["model_beats_still_position"] and js["model_beats_still_rotation"]
    assert js["model_beats_linear_position"] and not js["model_beats_linear_rotation"]
    import matplotlib.pyplot as plt

    fig = prediction_figure(q)
    try:
        assert fig._suptitle.get_text() == ("model_o: the model LOSES to the object "
                                            "staying still in position, LOSES to the "
                                            "linear map in rotation")
    finally:
        plt.close(fig)


def test_plot_prediction_writes_the_figure(predicted_log, tmp_path) -> None:
    from matplotlib.image import imread

    out = tmp_path / "p.png"
    plot_prediction(predicted_log, str(out))
    assert imread(out).shape[1] > 800
