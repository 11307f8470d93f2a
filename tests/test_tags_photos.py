"""Detection and pose on the real photos of ../shared/data/apriltag_photos (skipped when
absent). Ground truth there: the tag ids in each photo, and the relative rotation of the
tag between the rotation photos (see test_rotation_photos)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from handcli.devices.intrinsics import Intrinsics, load_intrinsics
from handcli.devices.tags import TagDetector
from handcli.model.se3 import geodesic_angle, matrix_from_rotvec, rotvec_from_matrix

SIZE = 0.065


@pytest.fixture(scope="module")
def detector() -> TagDetector:
    return TagDetector()


def _load(photos, name, group):
    intr = load_intrinsics(photos / f"test_info.yaml#{group}")
    gray = cv2.imread(str(photos / name), cv2.IMREAD_GRAYSCALE)
    assert gray.shape == (intr.height, intr.width)
    return gray, intr


def test_sample_image_tag_ids(apriltag_photos, detector):
    gray, intr = _load(apriltag_photos, "test_image.png", "sample_test")
    assert intr.width == 640 and intr.height == 480
    found = detector.detect(gray, intr, SIZE)
    assert [d.id for d in found] == [60, 82, 318, 328, 387]
    for d in found:
        assert d.reprojection_error_px < 1.0
        assert 0.3 < d.tag_in_camera[2, 3] < 3.0  # in front of the camera, plausible range
        # the tag faces the camera: its z axis points back toward the camera
        assert d.tag_in_camera[:3, 2] @ d.tag_in_camera[:3, 3] < 0


@pytest.mark.parametrize("index", [1, 2, 3])
def test_multiple_images_ids_subset(apriltag_photos, detector, index):
    gray, intr = _load(apriltag_photos, f"test_image_multiple_0{index}.png",
                       "multiple_tags_test")
    ids = {d.id for d in detector.detect(gray, intr, SIZE)}
    assert len(ids) >= 5 and ids <= {22, 24, 58, 85, 144, 198}


def _rotation_poses(photos, detector, intr=None):
    poses = {}
    for deg in (0, 20, -20):
        gray, base = _load(photos, f"test_image_rotation_{deg}.png", "rotation_test")
        found = detector.detect(gray, intr or base, SIZE)
        assert [d.id for d in found] == [76]
        poses[deg] = found[0].tag_in_camera
    return poses


def test_rotation_photos(apriltag_photos, detector):
    """The tag turned by -20, 0, +20 deg on its stand between the shots (about its own
    vertical axis; the photos show the stand turning, not the camera rolling).

    Measured with the K of test_info.yaml: 17.5, 17.3 and 34.7 deg (pupil-apriltags' own
    pose gives the same), so that K is not quite right for these photos: with it the tag
    is 0.204 m away, where the yaml says 0.30 m. Scaling the focal length so that the
    distance matches (x 1.49, K otherwise unchanged) gives 19.6, 20.7 and 38.5 deg. The
    test checks what does not depend on that: equal and opposite turns about one axis,
    the tag's own y (vertical) axis, and the magnitudes within those bounds.
    """
    poses = _rotation_poses(apriltag_photos, detector)
    R0 = poses[0][:3, :3]
    # relative rotation in the tag frame (tag_k = tag_0 * rel)
    rel_p = rotvec_from_matrix(R0.T @ poses[20][:3, :3])
    rel_m = rotvec_from_matrix(R0.T @ poses[-20][:3, :3])
    a_p, a_m = np.degrees(np.linalg.norm(rel_p)), np.degrees(np.linalg.norm(rel_m))
    assert abs(a_p - a_m) < 1.0  # equal turns
    axis_p, axis_m = rel_p / np.linalg.norm(rel_p), rel_m / np.linalg.norm(rel_m)
    assert np.degrees(np.arccos(np.clip(-axis_p @ axis_m, -1, 1))) < 10.0  # opposite turns
    assert abs(axis_p[1]) > 0.95  # about the tag's vertical (y) axis
    a_pm = np.degrees(geodesic_angle(poses[20][:3, :3], poses[-20][:3, :3]))
    assert 16.5 < a_p < 20.5 and 16.5 < a_m < 20.5 and 33.5 < a_pm < 40.5
    # with the focal length set from the documented 0.30 m distance: within 1 deg of 20
    # for the single turns, 2 deg of 40 for the double turn
    base = load_intrinsics(apriltag_photos / "test_info.yaml#rotation_test")
    scale = 0.30 / np.linalg.norm(poses[0][:3, 3])
    K = base.K.copy()
    K[0, 0] *= scale
    K[1, 1] *= scale
    scaled = _rotation_poses(apriltag_photos, detector,
                             Intrinsics(K=K, width=base.width, height=base.height))
    for a, b, expected, tol in ((0, 20, 20, 1.0), (0, -20, 20, 1.0), (20, -20, 40, 2.0)):
        got = np.degrees(geodesic_angle(scaled[a][:3, :3], scaled[b][:3, :3]))
        assert abs(got - expected) < tol, (a, b, got)


@pytest.mark.parametrize("name,group", [("test_image.png", "sample_test"),
                                        ("test_image_rotation_0.png", "rotation_test")])
def test_camera_rolled_about_optical_axis(apriltag_photos, detector, name, group):
    """A real photo re-imaged by a camera rolled by +-20 deg about its optical axis (the
    exact homography K Rz K^-1): the relative rotations are 20 and 40 deg within 1 deg and
    about the camera's z axis."""
    gray, intr = _load(apriltag_photos, name, group)
    h, w = gray.shape
    base = {d.id: d.tag_in_camera for d in detector.detect(gray, intr, SIZE)}
    rolled = {}
    for deg in (20, -20):
        Rz = matrix_from_rotvec(np.array([0.0, 0.0, np.radians(deg)]))
        H = intr.K @ Rz @ np.linalg.inv(intr.K)  # new camera = old rotated by Rz^T
        img = cv2.warpPerspective(gray, H, (w, h), flags=cv2.INTER_LINEAR)
        rolled[deg] = {d.id: d.tag_in_camera for d in detector.detect(img, intr, SIZE)}
    checked = 0
    for tag_id, T0 in base.items():
        if tag_id not in rolled[20] or tag_id not in rolled[-20]:
            continue  # rolled out of the frame
        for deg in (20, -20):
            R_rel = rolled[deg][tag_id][:3, :3] @ T0[:3, :3].T  # in the camera frame
            v = rotvec_from_matrix(R_rel)
            assert abs(np.degrees(np.linalg.norm(v)) - 20.0) < 1.0
            assert np.degrees(v[2]) == pytest.approx(deg, abs=1.0)
        a40 = np.degrees(geodesic_angle(rolled[20][tag_id][:3, :3], rolled[-20][tag_id][:3, :3]))
        assert abs(a40 - 40.0) < 1.0
        # the tag's position rotates with the camera too
        p_expected = matrix_from_rotvec(np.array([0.0, 0.0, np.radians(20)])) @ T0[:3, 3]
        assert np.linalg.norm(rolled[20][tag_id][:3, 3] - p_expected) < 0.01 * np.linalg.norm(
            T0[:3, 3])
        checked += 1
    assert checked >= (3 if group == "sample_test" else 1)
