"""``handcli tags``: JSON shape, poses against rendered truth, exit codes."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.devices.intrinsics import Intrinsics
from handcli.devices.render import look_at_pose, render_tags
from handcli.model.se3 import pose_error, pose_from_pq

runner = CliRunner()
INTR = Intrinsics(K=[[600.0, 0, 320.3], [0, 601.0, 240.7], [0, 0, 1]], width=640, height=480)


@pytest.fixture
def scene(tmp_path):
    poses = {5: look_at_pose([-0.05, 0.01, 0.3], roll=0.3, tilt_x=0.2),
             33: look_at_pose([0.05, -0.02, 0.32], roll=-0.5, tilt_y=0.3)}
    img = tmp_path / "two.png"
    cv2.imwrite(str(img), render_tags(INTR, list(poses.items()), 0.05))
    empty = tmp_path / "empty.png"
    cv2.imwrite(str(empty), np.full((480, 640), 200, np.uint8))
    intr = tmp_path / "cam.yaml"
    INTR.save(intr)
    return poses, img, empty, intr


def test_json_shape_and_poses(scene):
    poses, img, empty, intr = scene
    res = runner.invoke(app, ["tags", str(img), str(empty), "--intrinsics", str(intr),
                              "--tag-size", "0.05", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)["images"]
    assert [o["image"] for o in out] == [str(img), str(empty)]
    assert out[1]["tags"] == []
    tags = out[0]["tags"]
    assert [t["id"] for t in tags] == [5, 33]
    for t in tags:
        assert set(t) == {"id", "position", "quaternion_xyzw"}
        assert len(t["position"]) == 3 and len(t["quaternion_xyzw"]) == 4
        est = pose_from_pq(t["position"], t["quaternion_xyzw"])
        dp, da = pose_error(est, poses[t["id"]])
        assert dp < 1e-3 and np.degrees(da) < 1.0


def test_text_output_and_id_filter(scene):
    _, img, _, intr = scene
    res = runner.invoke(app, ["tags", str(img), "-i", str(intr), "--tag-size", "0.05",
                              "--id", "33"])
    assert res.exit_code == 0
    assert "id  33" in res.stdout and "id   5" not in res.stdout and "1 tag(s)" in res.stdout


def test_real_photo_json(apriltag_photos):
    res = runner.invoke(app, ["tags", str(apriltag_photos / "test_image.png"), "--intrinsics",
                              f"{apriltag_photos / 'test_info.yaml'}#sample_test",
                              "--tag-size", "0.065", "--json"])
    assert res.exit_code == 0, res.output
    assert [t["id"] for t in json.loads(res.stdout)["images"][0]["tags"]] == [60, 82, 318, 328, 387]


@pytest.mark.parametrize("case,message", [
    ("missing_image", "not found"),
    ("unreadable_image", "not a readable image"),
    ("bad_intrinsics", "key K"),
    ("missing_intrinsics", "not found"),
    ("size_zero", "--tag-size: expected a tag edge length"),
    ("size_huge", "--tag-size: expected a tag edge length"),
    ("size_mismatch", "does not match the intrinsics"),
])
def test_exit_codes(scene, tmp_path, case, message):
    _, img, _, intr = scene
    args = {"image": str(img), "intr": str(intr), "size": "0.05"}
    if case == "missing_image":
        args["image"] = str(tmp_path / "nope.png")
    elif case == "unreadable_image":
        (tmp_path / "junk.png").write_bytes(b"\x89PNG garbage")
        args["image"] = str(tmp_path / "junk.png")
    elif case == "bad_intrinsics":
        (tmp_path / "bad.yaml").write_text("K: [1, 2]\nwidth: 640\nheight: 480\n")
        args["intr"] = str(tmp_path / "bad.yaml")
    elif case == "missing_intrinsics":
        args["intr"] = str(tmp_path / "none.yaml")
    elif case == "size_zero":
        args["size"] = "0"
    elif case == "size_huge":
        args["size"] = "3"
    elif case == "size_mismatch":
        small = tmp_path / "small.png"
        cv2.imwrite(str(small), np.zeros((240, 320), np.uint8))
        args["image"] = str(small)
    res = runner.invoke(app, ["tags", args["image"], "--intrinsics", args["intr"],
                              "--tag-size", args["size"], "--json"])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("handcli: error:")
    assert json.loads(res.stdout)["error"] == lines[0].removeprefix("handcli: error: ")
