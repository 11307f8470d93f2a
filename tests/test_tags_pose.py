"""Tag detection and pose on rendered frames of known pose (the renderer is checked
against OpenCV's own detectors in test_render_tags.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from handcli.devices.intrinsics import Intrinsics
from handcli.devices.render import look_at_pose, render_tags
from handcli.devices.tags import (
    PUPIL_PIXEL_OFFSET,
    PUPIL_TO_OPENCV_ORDER,
    TagDetector,
    detect_tags,
    solve_tag_pose,
    tag_object_corners,
)
from handcli.model.se3 import make_pose, matrix_from_rotvec, pose_error

INTR = Intrinsics(K=[[600.0, 0, 320.3], [0, 601.0, 240.7], [0, 0, 1]], width=640, height=480)
SIZE = 0.065


@pytest.fixture(scope="module")
def detector() -> TagDetector:
    return TagDetector()


def _projected(T, intr=INTR, size=SIZE):
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    proj, _ = cv2.projectPoints(tag_object_corners(size), rvec, T[:3, 3], intr.K,
                                intr.dist if intr.has_distortion else None)
    return proj.reshape(4, 2)


def _random_pose(rng, z=0.3):
    return look_at_pose([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), z],
                        roll=rng.uniform(-np.pi, np.pi), tilt_x=rng.uniform(-0.5, 0.5),
                        tilt_y=rng.uniform(-0.5, 0.5))


def test_pupil_corners_are_shifted_half_a_pixel(detector):
    """Raw pupil-apriltags corners = OpenCV corners + 0.5 px, in the order TR, TL, BL, BR;
    after conversion they sit on the projected corners."""
    T = look_at_pose([0.012, -0.008, 0.3], roll=0.3, tilt_x=0.25, tilt_y=-0.15)
    img = render_tags(INTR, [(11, T)], SIZE, supersample=8)
    raw = detector._detector.detect(img)
    assert [d.tag_id for d in raw] == [11]
    truth = _projected(T)
    raw_cv_order = np.asarray(raw[0].corners)[list(PUPIL_TO_OPENCV_ORDER)]
    offset = raw_cv_order - truth
    np.testing.assert_allclose(offset.mean(0), [PUPIL_PIXEL_OFFSET] * 2, atol=0.1)
    converted = detector.detect_corners(img)[0][1]
    assert np.abs(converted - truth).max() < 0.15
    # without the shift, the pose would be biased: the converted one is not
    T_raw, _ = solve_tag_pose(raw_cv_order, INTR, SIZE)
    T_conv, _ = solve_tag_pose(converted, INTR, SIZE)
    assert pose_error(T_raw, T)[0] > 3 * pose_error(T_conv, T)[0]


def test_frame_convention_head_on_upright_tag(detector):
    """An upright tag seen head-on: x along camera x, y up (-camera y), z toward the
    camera (-camera z): rotation diag(1, -1, -1), as OpenCV's IPPE_SQUARE."""
    T = make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.3])
    d = detector.detect(render_tags(INTR, [(5, T)], SIZE), INTR, SIZE)[0]
    # atol 0.03: the tilt of a frontal tag is ill-conditioned
    np.testing.assert_allclose(d.tag_in_camera[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=0.03)
    np.testing.assert_allclose(d.tag_in_camera[:3, 3], [0.0, 0.0, 0.3], atol=5e-4)
    # the top-left corner (first) is up-left in the image
    c = d.corners_px
    assert c[0, 0] < c[1, 0] and c[0, 1] < c[3, 1]


def test_pose_accuracy_at_30cm_with_blur_and_noise(detector):
    """Position error < 0.5 mm and orientation < 1 deg at 0.3 m (blur 0.6 px, noise 1)."""
    rng = np.random.default_rng(7)
    pos, ang = [], []
    for _ in range(12):
        T = _random_pose(rng)
        tag_id = int(rng.integers(0, 587))
        img = render_tags(INTR, [(tag_id, T)], SIZE, blur_sigma_px=0.6, noise_std=1.0, rng=rng,
                          background="gradient")
        found = detector.detect(img, INTR, SIZE)
        assert [d.id for d in found] == [tag_id]
        assert found[0].reprojection_error_px < 0.3
        dp, da = pose_error(found[0].tag_in_camera, T)
        pos.append(dp)
        ang.append(da)
    assert max(pos) < 0.5e-3, max(pos)
    assert np.degrees(max(ang)) < 1.0 and np.degrees(np.median(ang)) < 0.3


def test_several_tags_ids_filter_and_sizes(detector):
    poses = {3: look_at_pose([-0.06, 0.0, 0.35], roll=0.2),
             17: look_at_pose([0.06, 0.02, 0.35], tilt_x=0.3),
             200: look_at_pose([0.0, -0.06, 0.4], roll=-1.0)}
    sizes = {3: 0.05, 17: 0.065, 200: 0.04}
    img = render_tags(INTR, list(poses.items()), [sizes[i] for i in poses])
    found = detect_tags(img, INTR, sizes)
    assert [d.id for d in found] == [3, 17, 200]
    for d in found:
        assert pose_error(d.tag_in_camera, poses[d.id])[0] < 2e-3  # small tags at 0.4 m
    assert [d.id for d in detect_tags(img, INTR, sizes, ids=[17])] == [17]
    assert [d.id for d in detect_tags(img, INTR, {200: 0.04})] == [200]
    # a wrong size scales the distance by the same factor
    d = detect_tags(img, INTR, 0.08, ids=[200])[0]
    assert d.tag_in_camera[2, 3] == pytest.approx(poses[200][2, 3] * 2.0, rel=0.01)


def test_distortion_is_used(detector):
    intr = Intrinsics(K=INTR.K, dist=[-0.3, 0.1, 0.0, 0.0, 0.0], width=640, height=480)
    T = look_at_pose([0.09, 0.07, 0.3], roll=0.4)
    img = render_tags(intr, [(21, T)], SIZE)
    with_dist = detector.detect(img, intr, SIZE)[0]
    without = detector.detect(img, INTR, SIZE)[0]
    assert pose_error(with_dist.tag_in_camera, T)[0] < 1e-3
    assert pose_error(without.tag_in_camera, T)[0] > 3e-3


def test_blank_and_bad_frames(detector):
    assert detector.detect(np.full((480, 640), 128, np.uint8), INTR, SIZE) == []
    with pytest.raises(ValueError, match="grayscale"):
        detector.detect(np.zeros((480, 640, 3), np.uint8), INTR, SIZE)


def test_solve_tag_pose_exact_corners_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(5):
        R = matrix_from_rotvec(rng.normal(0, 0.3, 3)) @ np.diag([1.0, -1.0, -1.0])
        T = make_pose(R, [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.5])
        est, err = solve_tag_pose(_projected(T), INTR, SIZE)
        dp, da = pose_error(est, T)
        assert dp < 1e-9 and da < 1e-8 and err < 1e-6
