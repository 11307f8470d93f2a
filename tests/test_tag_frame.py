"""The tag frame is defined on the official AprilTag layout: checked against the AprilTag
library's own drawing of tag36h11, a rendered official tag, and real photos of a printed
one; decode_sharpening really reaches the detector; ``handcli tags`` --decimate, 16-bit
images, directories and broken files."""

from __future__ import annotations

import ctypes
import glob
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.devices.camera import gray8, read_gray_noted
from handcli.devices.intrinsics import Intrinsics, load_intrinsics
from handcli.devices.render import look_at_pose, render_tags, tag36h11_texture, tag_frame_figure
from handcli.devices.tags import TagDetector, applied_settings
from handcli.errors import InputError
from handcli.model.se3 import geodesic_angle, pose_from_pq

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()
INTR = Intrinsics(K=[[600.0, 0, 320.3], [0, 601.0, 240.7], [0, 0, 1]], width=640, height=480)
HEAD_ON = np.diag([1.0, -1.0, -1.0])


def official_bits(tag_id: int) -> np.ndarray:
    """The 6 x 6 data cells of tag36h11 ``tag_id`` as the AprilTag library itself draws it
    (``apriltag_to_image`` in the libapriltag that pupil-apriltags ships), 255 = white."""
    import pupil_apriltags

    libs = glob.glob(os.path.join(os.path.dirname(pupil_apriltags.__file__), "lib*",
                                  "libapriltag.so*"))
    if not libs:
        pytest.skip("pupil-apriltags ships no libapriltag.so here")

    class Image(ctypes.Structure):
        _fields_ = [("width", ctypes.c_int32), ("height", ctypes.c_int32),
                    ("stride", ctypes.c_int32), ("buf", ctypes.POINTER(ctypes.c_uint8))]

    lib = ctypes.CDLL(sorted(libs)[0])
    lib.tag36h11_create.restype = ctypes.c_void_p
    lib.apriltag_to_image.restype = ctypes.POINTER(Image)
    lib.apriltag_to_image.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
    im = lib.apriltag_to_image(lib.tag36h11_create(), tag_id).contents
    assert (im.width, im.height) == (10, 10)
    a = np.ctypeslib.as_array(im.buf, shape=(im.height * im.stride,))
    return a.reshape(im.height, im.stride)[2:8, 2:8].copy()


@pytest.mark.parametrize("tag_id", [0, 1, 76, 318, 586])
def test_the_texture_is_the_official_layout(tag_id):
    np.testing.assert_array_equal(tag36h11_texture(tag_id)[2:8, 2:8], official_bits(tag_id))
    # ... and OpenCV's own image is it turned by 180 degrees, not the same
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    opencv = cv2.aruco.generateImageMarker(d, tag_id, 8)[1:7, 1:7]
    np.testing.assert_array_equal(np.rot90(opencv, 2), official_bits(tag_id))


@pytest.mark.parametrize("roll", [0.0, np.pi / 2, np.pi, -0.7])
def test_a_rendered_official_tag_76_head_on(roll):
    """Upright and head-on: diag(1, -1, -1); rolled by a in the image: that rotation."""
    T = look_at_pose([0.0, 0.0, 0.3], roll=roll)
    found = TagDetector().detect(render_tags(INTR, [(76, T)], 0.06, supersample=4), INTR,
                                 0.06)
    assert [d.id for d in found] == [76]
    R = found[0].tag_in_camera[:3, :3]
    assert np.degrees(geodesic_angle(R, T[:3, :3])) < 1.0
    if roll == 0.0:
        np.testing.assert_allclose(R, HEAD_ON, atol=0.02)


def test_the_photographed_tag_76_stands_upright(apriltag_photos):
    """test_image_rotation_0.png: the printed official tag 76 upright on its stand,
    facing the camera: x to the image's right, y up, z toward the camera (within the
    stand's small tilt)."""
    intr = load_intrinsics(apriltag_photos / "test_info.yaml#rotation_test")
    gray = cv2.imread(str(apriltag_photos / "test_image_rotation_0.png"), cv2.IMREAD_GRAYSCALE)
    (d,) = TagDetector().detect(gray, intr, 0.065)
    R = d.tag_in_camera[:3, :3]
    assert np.degrees(geodesic_angle(R, HEAD_ON)) < 20.0
    assert R[0, 0] > 0.9 and R[1, 1] < -0.9          # x right, y up in the image
    # the same in the turned shots: the turn is about the tag's y axis, which stays up
    for deg in (20, -20):
        g = cv2.imread(str(apriltag_photos / f"test_image_rotation_{deg}.png"),
                       cv2.IMREAD_GRAYSCALE)
        (e,) = TagDetector().detect(g, intr, 0.065)
        assert e.tag_in_camera[1, 1] < -0.9


def test_the_photo_ids_and_corner_order(apriltag_photos):
    """The official corner order of AprilTag: bottom-left, bottom-right, top-right,
    top-left; ours (IPPE) is top-left, top-right, bottom-right, bottom-left, so on the
    upright photo the first corner is the top-left one (smallest x + y)."""
    intr = load_intrinsics(apriltag_photos / "test_info.yaml#rotation_test")
    gray = cv2.imread(str(apriltag_photos / "test_image_rotation_0.png"), cv2.IMREAD_GRAYSCALE)
    (d,) = TagDetector().detect(gray, intr, 0.065)
    c = d.corners_px
    assert np.argmin(c.sum(1)) == 0 and np.argmax(c.sum(1)) == 2
    assert c[1, 0] > c[0, 0] and c[3, 1] > c[0, 1]


def test_decode_sharpening_reaches_the_detector():
    """pupil-apriltags' binding writes int(decode_sharpening); the C field is a double."""
    assert applied_settings(TagDetector())["decode_sharpening"] == 0.25
    assert applied_settings(TagDetector(decode_sharpening=0.8))["decode_sharpening"] == 0.8
    assert applied_settings(TagDetector(quad_decimate=2.0))["quad_decimate"] == 2.0
    # it changes what the decoder sees: the decision margins of a blurred small tag
    img = render_tags(INTR, [(5, look_at_pose([0.0, 0.0, 0.9], roll=0.3))], 0.05,
                      blur_sigma_px=1.2)
    m0 = [m for _i, _c, m in TagDetector(decode_sharpening=0.0,
                                         min_decision_margin=0).detect_corners(img)]
    m1 = [m for _i, _c, m in TagDetector(decode_sharpening=1.0,
                                         min_decision_margin=0).detect_corners(img)]
    assert len(m0) == len(m1) == 1 and m0[0] != m1[0]
    with pytest.raises(InputError, match="quad decimate"):
        TagDetector(quad_decimate=0.5)


def test_the_committed_figure_is_the_renderers():
    """docs/tag-frame.png is tag_frame_figure() (regenerate it with that function)."""
    png = cv2.imread(str(REPO / "docs" / "tag-frame.png"), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(png, tag_frame_figure())
    assert (REPO / "docs" / "tag-frame.png").stat().st_size < 8000
    text = (REPO / "docs" / "tag-frame.md").read_text(encoding="utf-8")
    assert "tag-frame.png" in text and "diag(1, -1, -1)" in text


# --- handcli tags: --decimate, 16-bit data, directories, broken files ---


@pytest.fixture
def scene(tmp_path):
    poses = {5: look_at_pose([-0.05, 0.01, 0.3], roll=0.3, tilt_x=0.2),
             33: look_at_pose([0.05, -0.02, 0.32], roll=-0.5, tilt_y=0.3)}
    img = render_tags(INTR, list(poses.items()), 0.05)
    cv2.imwrite(str(tmp_path / "two.png"), img)
    INTR.save(tmp_path / "cam.yaml")
    return poses, img, tmp_path


def _tags(args):
    return runner.invoke(app, ["tags", *args, "--tag-size", "0.05"])


def test_decimate_finds_the_same_poses(scene):
    poses, _img, d = scene
    r = _tags([str(d / "two.png"), "-i", str(d / "cam.yaml"), "--decimate", "2", "--json"])
    assert r.exit_code == 0, r.output
    tags = json.loads(r.stdout)["images"][0]["tags"]
    assert [t["id"] for t in tags] == [5, 33]
    for t in tags:
        est = pose_from_pq(t["position"], t["quaternion_xyzw"])
        assert np.degrees(geodesic_angle(est[:3, :3], poses[t["id"]][:3, :3])) < 1.5
    r = _tags([str(d / "two.png"), "-i", str(d / "cam.yaml"), "--decimate", "0.5"])
    assert r.exit_code == 2
    assert "--decimate: expected a number >= 1 and <= 16, found 0.5" in r.stderr


def test_twelve_bit_data_in_a_16_bit_png_is_scaled_and_said(scene):
    _poses, img, d = scene
    cv2.imwrite(str(d / "d12.png"), (img.astype(np.uint16) * 16))      # 12-bit values
    r = _tags([str(d / "d12.png"), "-i", str(d / "cam.yaml"), "--json"])
    assert r.exit_code == 0, r.output
    assert [t["id"] for t in json.loads(r.stdout)["images"][0]["tags"]] == [5, 33]
    assert "16-bit image whose values stay below 4096 (12-bit data in a 16-bit file?)" \
        in r.stderr and "scaled by 1/16" in r.stderr
    full = img.astype(np.uint16) * 257                                   # true 16-bit
    g, note = gray8(full)
    assert note is None and np.array_equal(g, img)
    g12, note12 = gray8(img.astype(np.uint16) * 16)
    assert np.array_equal(g12, img) and "12-bit" in note12


@pytest.mark.parametrize("case", ["directory", "truncated", "crc"])
def test_broken_inputs_are_one_line(scene, case):
    _poses, _img, d = scene
    good = (d / "two.png").read_bytes()
    if case == "directory":
        target, needle = d, f"image {d}: is a directory, expected an image file"
    elif case == "truncated":                  # libpng says "Read Error" on this one
        noise = np.random.default_rng(0).integers(0, 256, (100, 100), dtype=np.uint8)
        cv2.imwrite(str(d / "noise.png"), noise)
        target = d / "cut.png"
        target.write_bytes((d / "noise.png").read_bytes()[:-20])
        needle = "not a readable image (expected PNG, JPEG, ...) (libpng error: Read Error)"
    else:
        bad = bytearray(good)
        bad[50] ^= 0xFF
        target = d / "crc.png"
        target.write_bytes(bytes(bad))
        needle = "not a readable image"
    r = _tags([str(target), "-i", str(d / "cam.yaml")])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("handcli: error: image ") and needle in lines[0]
    with pytest.raises(InputError):
        read_gray_noted(target)
