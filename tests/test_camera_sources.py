"""Frame sources and intrinsics files."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from handcli.devices.camera import (
    CameraDevice,
    FrameSource,
    ImageFolder,
    VideoFile,
    VirtualCamera,
    open_source,
    read_gray,
)
from handcli.devices.intrinsics import Intrinsics, load_intrinsics
from handcli.devices.render import look_at_pose
from handcli.devices.tags import TagDetector
from handcli.errors import DeviceError, InputError, IntrinsicsError
from handcli.model.se3 import pose_error

INTR = Intrinsics.from_fov(640, 480, 60.0)


def test_image_folder_sorted_gray_and_timestamps(tmp_path):
    for name, value in (("b.png", 20), ("a.png", 10), ("c.jpg", 30)):
        cv2.imwrite(str(tmp_path / name), np.full((4, 6, 3), value, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    with ImageFolder(tmp_path, period_ns=1000) as src:
        assert isinstance(src, FrameSource)
        frames = list(src)
    assert [int(f[1][0, 0]) for f in frames] == [10, 20, 30]
    assert [f[0] for f in frames] == [0, 1000, 2000]
    assert all(f[1].shape == (4, 6) and f[1].dtype == np.uint8 for f in frames)


def test_missing_inputs(tmp_path):
    with pytest.raises(InputError, match="not found"):
        ImageFolder(tmp_path / "nope")
    with pytest.raises(InputError, match="no images"):
        ImageFolder(tmp_path)
    with pytest.raises(InputError, match="not found"):
        VideoFile(tmp_path / "nope.avi")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="not a readable image"):
        read_gray(tmp_path / "junk.png")
    with pytest.raises(InputError, match="camera /x/y"):
        open_source("/x/y")


def test_missing_camera_device_is_a_device_error():
    with pytest.raises(DeviceError, match="no camera at index 97"):
        CameraDevice(97)
    with pytest.raises(DeviceError, match="no camera at index 97"):
        open_source("97")


def test_video_file_round_trip(tmp_path):
    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for k in range(5):
        writer.write(np.full((48, 64, 3), 40 * k, np.uint8))
    writer.release()
    with open_source(path) as src:
        frames = list(src)
    assert len(frames) == 5
    assert [round(float(f[1].mean()) / 40) for f in frames] == [0, 1, 2, 3, 4]
    t = [f[0] for f in frames]
    assert all(b > a for a, b in itertools.pairwise(t))


def test_virtual_camera_renders_true_poses():
    def poses(t_ns):
        x = 0.02 * np.sin(t_ns * 1e-9)
        return {4: look_at_pose([x, 0.0, 0.3], roll=0.2), 9: look_at_pose([0.08, 0.05, 0.35])}

    clock = iter([0, 500_000_000, 1_000_000_000])
    cam = VirtualCamera(poses, INTR, {4: 0.05, 9: 0.04}, rng=np.random.default_rng(0),
                        clock=lambda: next(clock))
    det = TagDetector()
    for _ in range(3):
        t_ns, gray = cam.read()
        assert gray.shape == (480, 640)
        found = det.detect(gray, INTR, {4: 0.05, 9: 0.04})
        truth = poses(t_ns)
        assert [d.id for d in found] == [4, 9]
        for d in found:
            assert pose_error(d.tag_in_camera, truth[d.id])[0] < 1e-3
    cam.close()
    assert cam.read() is None


# --- intrinsics files ---


def test_intrinsics_round_trip(tmp_path):
    intr = Intrinsics(K=[[600.5, 0.1, 320], [0, 601, 240], [0, 0, 1]],
                      dist=[-0.1, 0.01, 0.001, 0.0, 0.002], width=640, height=480, rms_px=0.2)
    intr.save(tmp_path / "i.yaml")
    back = load_intrinsics(tmp_path / "i.yaml")
    np.testing.assert_array_equal(back.K, intr.K)
    np.testing.assert_array_equal(back.dist, intr.dist)
    assert (back.width, back.height, back.rms_px) == (640, 480, 0.2)


def test_intrinsics_plain_and_grouped_forms(tmp_path):
    p = tmp_path / "info.yaml"
    p.write_text("a:\n  K: [300, 0, 160, 0, 301, 120, 0, 0, 1]\n  width: 320\n  height: 240\n"
                 "b:\n  K: [600, 0, 320, 0, 600, 240, 0, 0, 1]\n  width: 640\n  height: 480\n"
                 "  tag_size: 0.065\n")
    assert load_intrinsics(f"{p}#b").fx == 600
    assert load_intrinsics(p, group="a").width == 320
    with pytest.raises(IntrinsicsError, match=r"several groups.*a, b"):
        load_intrinsics(p)
    with pytest.raises(IntrinsicsError, match="group 'c' not found"):
        load_intrinsics(f"{p}#c")
    single = tmp_path / "single.yaml"
    single.write_text("cam:\n  K: [300, 0, 160, 0, 301, 120, 0, 0, 1]\n  width: 320\n"
                      "  height: 240\n")
    assert load_intrinsics(single).fy == 301
    ros = tmp_path / "ros.yaml"
    ros.write_text("image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
                   "  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_coefficients:\n"
                   "  rows: 1\n  cols: 5\n  data: [0.1, 0, 0, 0, 0]\n")
    r = load_intrinsics(ros)
    assert r.fx == 500 and r.dist[0] == 0.1 and r.height == 480


def test_intrinsics_shared_test_info(apriltag_photos):
    intr = load_intrinsics(apriltag_photos / "test_info.yaml#sample_test")
    assert intr.fx == pytest.approx(336.7755634193813) and (intr.width, intr.height) == (640, 480)
    assert not intr.has_distortion


@pytest.mark.parametrize("text,message", [
    ("K: [1, 2, 3]\nwidth: 640\nheight: 480\n", "key K: expected 9 numbers"),
    ("K: [600, 0, 320, 0, 600, 240, 0, 0, 2]\nwidth: 640\nheight: 480\n", "key K: expected"),
    ("K: [-600, 0, 320, 0, 600, 240, 0, 0, 1]\nwidth: 640\nheight: 480\n", "fx, fy > 0"),
    ("K: [600, 0, 320, 0, 600, 240, 0, 0, 1]\nheight: 480\n", "key width: expected"),
    ("K: [600, 0, 320, 0, 600, 240, 0, 0, 1]\nwidth: 64.5\nheight: 480\n", "positive integer"),
    ("K: [600, 0, 320, 0, 600, 240, 0, 0, 1]\nwidth: 640\nheight: 480\ndist: [1, 2]\n",
     "key dist: expected 0, 4, 5"),
    ("K: [a, 0, 320, 0, 600, 240, 0, 0, 1]\nwidth: 640\nheight: 480\n", "key K"),
    ("width: 640\n", "key K: expected a camera matrix"),
    ("- 1\n- 2\n", "expected a mapping"),
    ("K: [600, 0\n", "not valid YAML"),
])
def test_intrinsics_errors_name_file_and_key(tmp_path, text, message):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(IntrinsicsError) as info:
        load_intrinsics(p)
    msg = str(info.value)
    assert message in msg and str(p) in msg and "\n" not in msg
    with pytest.raises(IntrinsicsError, match="not found"):
        load_intrinsics(tmp_path / "missing.yaml")
