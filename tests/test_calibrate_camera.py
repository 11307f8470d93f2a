"""calibrate camera / calibrate extrinsics on rendered images of known intrinsics and pose."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from handcli.cli.app import app
from handcli.cli.calibrate_camera import capture_board_views, parse_pose_arg
from handcli.devices.camera import VirtualCamera
from handcli.devices.intrinsics import (
    BoardDetector,
    BoardSpec,
    Intrinsics,
    load_camera_in_hand,
    load_intrinsics,
)
from handcli.devices.render import (
    board_plane,
    chessboard_image,
    look_at_pose,
    render_board_image,
    render_planes,
    render_tags,
)
from handcli.errors import InputError
from handcli.model.se3 import inv, make_pose, matrix_from_rotvec, pose_error, pose_from_pq

TRUTH = Intrinsics(K=[[610.0, 0, 318.2], [0, 605.5, 243.9], [0, 0, 1]],
                   dist=[-0.12, 0.05, 0.0008, -0.0004, 0.0], width=640, height=480)
SPECS = {"charuco": BoardSpec("charuco", (9, 6), 0.03, 0.022, "DICT_5X5_100"),
         "chessboard": BoardSpec("chessboard", (9, 6), 0.03)}
BOARD_ARGS = {"charuco": ["--board", "charuco", "--squares", "9x6", "--square-size", "0.03",
                          "--marker-size", "0.022", "--dictionary", "DICT_5X5_100"],
              "chessboard": ["--board", "chessboard", "--squares", "9x6",
                             "--square-size", "0.03"]}
runner = CliRunner()


def _board_pose(rng, spec):
    cols, rows = spec.squares
    half = np.array([cols * spec.square_size / 2, rows * spec.square_size / 2, 0.0])
    R = matrix_from_rotvec(np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6),
                                     rng.uniform(-0.4, 0.4)]))
    centre = np.array([rng.uniform(-0.06, 0.06), rng.uniform(-0.04, 0.04),
                       rng.uniform(0.35, 0.5)])
    return make_pose(R, centre - R @ half)


def _board_frame(spec, board_in_camera, rng):
    cols, rows = spec.squares
    tex = render_board_image(spec.cv_board(), 40) if spec.kind == "charuco" \
        else chessboard_image(spec.squares, 40)
    plane = board_plane(tex, (cols * spec.square_size, rows * spec.square_size),
                        board_in_camera, 0.03)
    return render_planes(TRUTH, [plane], blur_sigma_px=0.5, noise_std=1.0, rng=rng)


@pytest.fixture(scope="module", params=["charuco", "chessboard"])
def board_dir(request, tmp_path_factory):
    spec = SPECS[request.param]
    rng = np.random.default_rng(11)
    d = tmp_path_factory.mktemp(request.param)
    for k in range(12):
        cv2.imwrite(str(d / f"view_{k:02d}.png"), _board_frame(spec, _board_pose(rng, spec), rng))
    return request.param, d


def test_calibrate_camera_recovers_known_intrinsics(board_dir, tmp_path):
    kind, d = board_dir
    out = tmp_path / "cam.yaml"
    res = runner.invoke(app, ["calibrate", "camera", "--images", str(d), *BOARD_ARGS[kind],
                              "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["views"] == 12
    est = load_intrinsics(out)
    for got, want in ((est.fx, TRUTH.fx), (est.fy, TRUTH.fy), (est.cx, TRUTH.cx),
                      (est.cy, TRUTH.cy)):
        assert abs(got / want - 1.0) < 0.005, (kind, got, want)
    assert est.rms_px is not None and est.rms_px < 0.5
    assert (est.width, est.height) == (640, 480)
    # the dominant distortion term is recovered too
    assert est.dist[0] == pytest.approx(TRUTH.dist[0], abs=0.03)


def test_too_few_views_and_unusable_images(board_dir, tmp_path):
    kind, d = board_dir
    few = tmp_path / "few"
    few.mkdir()
    for p in sorted(d.iterdir())[:3]:
        (few / p.name).write_bytes(p.read_bytes())
    res = runner.invoke(app, ["calibrate", "camera", "--images", str(few), *BOARD_ARGS[kind],
                              "-o", str(tmp_path / "x.yaml")])
    assert res.exit_code == 2
    assert "3 usable board view(s), expected at least 5" in res.stderr
    assert not (tmp_path / "x.yaml").exists()
    blank = tmp_path / "blank"
    blank.mkdir()
    for k in range(6):
        cv2.imwrite(str(blank / f"{k}.png"), np.full((480, 640), 128, np.uint8))
    res = runner.invoke(app, ["calibrate", "camera", "--images", str(blank), *BOARD_ARGS[kind],
                              "-o", str(tmp_path / "x.yaml")])
    assert res.exit_code == 2 and "0 usable board view(s)" in res.stderr


@pytest.mark.parametrize("args,message", [
    (["--images", "/nonexistent/dir"], "not found"),
    (["--dictionary", "DICT_NOPE"], "--dictionary DICT_NOPE"),
    (["--squares", "nine"], "--squares nine"),
    (["--marker-size", "0.05"], "--marker-size"),
    ([], "exactly one of --images DIR or --camera CAMERA"),
])
def test_calibrate_camera_bad_options(tmp_path, args, message):
    base = {"--images": str(tmp_path), "--board": "charuco", "--squares": "9x6",
            "--square-size": "0.03", "--marker-size": "0.022", "--dictionary": "DICT_5X5_100"}
    if not args:
        base.pop("--images")
    for i in range(0, len(args), 2):
        base[args[i]] = args[i + 1]
    flat = [x for kv in base.items() for x in kv]
    res = runner.invoke(app, ["calibrate", "camera", *flat, "-o", str(tmp_path / "o.yaml")])
    assert res.exit_code == 2, res.output
    assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_capture_board_views_from_a_frame_source():
    """The --camera path: views taken from a FrameSource, spaced in time and position."""
    spec = SPECS["chessboard"]
    rng = np.random.default_rng(5)
    poses = [_board_pose(rng, spec) for _ in range(8)]
    frames = iter([(k * 500_000_000, _board_frame(spec, poses[k // 2], rng))
                   for k in range(16)])  # each pose shown twice, 0.5 s apart

    class Source:
        def read(self):
            return next(frames, None)

        def close(self):
            pass

    views, size = capture_board_views(Source(), BoardDetector(spec), n_views=20, interval_s=0.9)
    assert size == (640, 480)
    assert 5 <= len(views) <= 8  # one per pose at most (1 s apart), moved boards only


def _palm_setup(rng, n=6):
    palm_in_hand = pose_from_pq([0.01, -0.055, 0.002], [0.02, -0.01, 0.3, 0.95])
    palm_in_camera = look_at_pose([0.02, -0.01, 0.32], roll=0.4, tilt_x=0.35, tilt_y=-0.2)
    frames = [render_tags(Intrinsics(K=TRUTH.K, dist=TRUTH.dist, width=640, height=480),
                          [(1, palm_in_camera)], 0.03, blur_sigma_px=0.6, noise_std=1.5, rng=rng)
              for _ in range(n)]
    return palm_in_hand, palm_in_camera, frames


def test_calibrate_extrinsics(tmp_path):
    rng = np.random.default_rng(8)
    palm_in_hand, palm_in_camera, frames = _palm_setup(rng)
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"palm_{k}.png"), f)
    intr_file = tmp_path / "cam.yaml"
    TRUTH.save(intr_file)
    from handcli.model.se3 import pq_from_pose

    p, q = pq_from_pose(palm_in_hand)
    hand_yaml = tmp_path / "hand.yaml"
    hand_yaml.write_text(yaml.safe_dump({"palm_tag": {"id": 1, "size": 0.03,
                                                      "position": p.tolist(),
                                                      "quaternion_xyzw": q.tolist()}}))
    truth = palm_in_hand @ inv(palm_in_camera)
    imgs = [str(tmp_path / f"palm_{k}.png") for k in range(len(frames))]
    for pose_arg, extra in ((str(hand_yaml), []),
                            (" ".join(f"{v:.12g}" for v in [*p, *q]),
                             ["--palm-tag-id", "1", "--palm-tag-size", "0.03"])):
        out = tmp_path / "ext.yaml"
        res = runner.invoke(app, ["calibrate", "extrinsics", *imgs, "--intrinsics",
                                  str(intr_file), "--palm-tag-in-hand", pose_arg, *extra,
                                  "-o", str(out), "--overwrite", "--json"])
        assert res.exit_code == 0, res.output
        camera_in_hand = load_camera_in_hand(out)
        dp, da = pose_error(camera_in_hand, truth)
        assert dp < 1.5e-3 and np.degrees(da) < 0.5, (dp, np.degrees(da))
        assert json.loads(res.stdout.strip().splitlines()[-1])["views"] == len(frames)
    # wrong id: not seen -> exit 2
    res = runner.invoke(app, ["calibrate", "extrinsics", *imgs, "--intrinsics", str(intr_file),
                              "--palm-tag-in-hand", str(hand_yaml), "--palm-tag-id", "5",
                              "-o", str(tmp_path / "e.yaml")])
    assert res.exit_code == 2 and "palm tag 5 not seen" in res.stderr


def test_extrinsics_from_a_virtual_camera_source_matches_truth():
    """The same composition done through a VirtualCamera and the library pieces."""
    from handcli.devices.tags import TagDetector
    from handcli.model.se3 import average_poses

    palm_in_camera = look_at_pose([-0.03, 0.02, 0.3], roll=-0.7, tilt_x=0.3)
    clock = iter(range(0, 10**10, 33_000_000))
    cam = VirtualCamera(lambda t: {1: palm_in_camera}, TRUTH, 0.03,
                        rng=np.random.default_rng(4), clock=lambda: next(clock))
    det = TagDetector()
    seen = [det.detect(cam.read()[1], TRUTH, 0.03, ids=[1])[0].tag_in_camera for _ in range(5)]
    dp, da = pose_error(average_poses(np.array(seen)), palm_in_camera)
    assert dp < 1e-3 and np.degrees(da) < 0.5


@pytest.mark.parametrize("text", ["1 2 3", "a b c d e f g", "0 0 0 0 0 0 0"])
def test_parse_pose_arg_rejects(text):
    with pytest.raises(InputError, match="palm-tag-in-hand"):
        parse_pose_arg(text)


def test_parse_pose_arg_numbers():
    T = parse_pose_arg("0.1, 0.2, 0.3, 0, 0, 0, 2")
    np.testing.assert_allclose(T, make_pose(np.eye(3), [0.1, 0.2, 0.3]))
