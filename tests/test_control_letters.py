"""Handwriting waypoints: Fig. 10 letters, Hershey text, the letter plane, the plot."""

from __future__ import annotations

import numpy as np
import pytest

from handcli.control.letters import (
    Path2D,
    lay_in_plane,
    letter_stroke,
    letter_waypoints,
    resample_stroke,
    text_waypoints,
)
from handcli.model.se3 import make_pose, matrix_from_rotvec


def _steps(p):
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


def test_I_is_a_vertical_stroke_at_6_mm():
    p = letter_stroke("I")
    np.testing.assert_allclose(_steps(p), 0.006, atol=1e-12)
    assert np.ptp(p[:, 0]) == 0 and np.ptp(p[:, 1]) == pytest.approx(0.018)
    assert p[0, 1] > p[-1, 1]  # written top to bottom


def test_J_has_a_12_mm_long_edge_and_a_6_mm_hook():
    p = letter_stroke("J")
    s = _steps(p)
    assert s[0] == pytest.approx(0.012, abs=1e-12)          # the long edge
    np.testing.assert_allclose(s[1:], 0.006, atol=1e-12)    # the hook, 3 chords of 6 mm
    assert p[0, 0] == p[1, 0] and p[0, 1] - p[1, 1] == pytest.approx(0.012)
    # the hook's chords skip the very bottom of the half circle (radius 6 mm)
    assert 0.017 < np.ptp(p[:, 1]) <= 0.018
    np.testing.assert_allclose(np.linalg.norm(p[1:] - [0.006, 0.006], axis=1), 0.006)


def test_R_spacing_and_shape():
    p = letter_stroke("R")
    s = _steps(p)
    assert np.all(np.abs(s - 0.006) <= 0.1 * 0.006)
    np.testing.assert_allclose(s[:3], 0.006, atol=1e-12)     # the stem
    np.testing.assert_allclose(s[-2:], 0.006, atol=1e-12)    # the leg
    assert p[0].tolist() == [0.0, 0.0] and p[-1, 1] == pytest.approx(0.0)
    assert p[-1, 0] > 0.005                                  # leg ends bottom right


@pytest.mark.parametrize("letter", ["I", "J", "R"])
def test_letters_scale_with_height_and_keep_spacing_bounded(letter):
    for h in (0.012, 0.03):
        p = letter_stroke(letter, height=h)
        assert 0.95 * h < np.ptp(p[:, 1]) <= h + 1e-15
        s = _steps(p)
        long = 0.012 if letter == "J" else 0.006
        assert s.max() <= 1.5 * long and s.min() >= 0.5 * 0.006 * min(1.0, h / 0.018)


def test_letter_anchor_and_single_stroke_pen_flags():
    w = letter_waypoints("R")
    assert len(w.strokes) == 1
    assert w.pen_up.tolist() == [True] + [False] * (len(w.points) - 1)
    centre = (w.points.min(0) + w.points.max(0)) / 2
    np.testing.assert_allclose(centre, 0.0, atol=1e-15)
    s = letter_waypoints("I", anchor="start")
    np.testing.assert_allclose(s.points[0], 0.0, atol=1e-15)
    with pytest.raises(ValueError, match="letter"):
        letter_stroke("Q")


def test_text_ab_has_strokes_with_pen_up_between_them():
    t = text_waypoints("ab", height=0.02, spacing=0.004)
    assert len(t.strokes) == 4                     # a: stem + bowl, b: stem + bowl
    assert t.pen_up.sum() == len(t.strokes)
    starts = np.cumsum([len(s) for s in t.strokes[:-1]]).tolist()
    assert np.flatnonzero(t.pen_up).tolist() == [0, *starts]
    assert t.stroke_index.max() == 3
    for s in t.strokes:
        assert len(s) >= 2 and np.all(_steps(s) <= 0.004 + 1e-12)
    # "b" is to the right of "a", and its ascender reaches the cap height
    assert t.strokes[2][:, 0].min() > t.strokes[0][:, 0].min()
    assert np.ptp(t.points[:, 1]) == pytest.approx(0.02, rel=0.1)


def test_text_height_is_the_cap_height():
    t = text_waypoints("H", height=0.015, anchor="none")
    assert np.ptp(t.points[:, 1]) == pytest.approx(0.015)
    assert t.points[:, 1].min() == pytest.approx(0.0)


def test_resample_keeps_ends_and_spacing():
    poly = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.013]])
    r = resample_stroke(poly, 0.004)
    np.testing.assert_allclose(r[[0, -1]], poly[[0, -1]])
    s = _steps(r)
    assert s.max() <= 0.004 + 1e-12 and len(r) == 7   # 23 mm -> 6 pieces


def test_lay_in_plane_default_and_tilted():
    pom = make_pose(matrix_from_rotvec([0.3, -0.2, 1.0]), [0.01, 0.02, 0.1])
    pts = np.array([[0.0, 0.0], [0.006, 0.0], [0.0, 0.006]])
    w = lay_in_plane(pts, pom)
    np.testing.assert_allclose(w[0], pom[:3, 3])
    np.testing.assert_allclose(w[1] - w[0], [0.006, 0, 0], atol=1e-15)
    np.testing.assert_allclose(w[2] - w[0], [0, 0.006, 0], atol=1e-15)
    n = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
    wt = lay_in_plane(pts, pom, normal=n)
    np.testing.assert_allclose((wt - pom[:3, 3]) @ n, 0.0, atol=1e-15)   # in the plane
    np.testing.assert_allclose(np.linalg.norm(wt[1:] - wt[0], axis=1), 0.006)
    assert (wt[1] - wt[0]) @ (wt[2] - wt[0]) == pytest.approx(0.0, abs=1e-15)


def test_plot_renders_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    from matplotlib.image import imread

    from handcli.control.plot import plot_writing

    letter = letter_waypoints("J")
    wps = lay_in_plane(letter.points, np.eye(4))
    rng = np.random.default_rng(0)
    path = np.concatenate([[[0.0, 0.0, 0.0]], wps + rng.normal(0, 3e-4, wps.shape)])
    err = np.linalg.norm(path[1:] - wps, axis=1)
    out = plot_writing(tmp_path / "j.png", wps, path, err, letter.pen_up,
                       iterations=np.array([2, 3, 2, 1, 4]), reached=err < 5e-4, title="J")
    assert out.exists() and out.stat().st_size > 20_000
    img = imread(out)
    assert img.shape[0] > 400 and img.shape[1] > 800
    assert img[..., :3].std() > 0.05   # not a blank canvas


def test_path2d_empty():
    p = Path2D([])
    assert p.points.shape == (0, 2) and p.pen_up.shape == (0,)
