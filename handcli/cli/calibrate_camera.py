"""``handcli calibrate camera`` and ``handcli calibrate extrinsics``.

``calibrate camera``: intrinsics and distortion from views of a ChArUco board or a plain
chessboard (a folder of images, or views captured from a camera), written as YAML with the
RMS reprojection error; every ``--intrinsics`` option reads the file.

``calibrate extrinsics``: the camera-to-hand transform from the tag fixed on the palm:
``camera_in_hand = palm_in_hand @ inv(palm_in_camera)``, with palm_in_camera averaged over
the views on SE(3).

The commands are plain functions; handcli/cli/calibrate.py registers them on its sub-app.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import typer
import yaml

from handcli.cli.common import (
    check_output_path,
    cli_errors,
    from_old_spelling,
    old_spelling,
    print_json,
    sigint_as_keyboard_interrupt,
)
from handcli.cli.tags import check_tag_size
from handcli.devices.camera import IMAGE_SUFFIXES, open_source, read_gray
from handcli.devices.intrinsics import (
    BoardDetector,
    BoardSpec,
    calibrate_intrinsics,
    load_intrinsics,
    parse_squares,
    pose_from_mapping,
    save_camera_in_hand,
)
from handcli.devices.tags import TagDetector
from handcli.errors import DeviceError, InputError
from handcli.model.se3 import average_poses, inv, pose_error, pose_from_pq, pq_from_pose


def _images(images: list[Path] | None, folder: Path | None) -> list[Path]:
    """Image paths from positional files and/or a folder (sorted)."""

    out: list[Path] = []
    if folder is not None:
        if not folder.is_dir():
            raise InputError(f"--images {folder}: not found (expected a folder of images)")
        out += sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not out:
            raise InputError(f"--images {folder}: no images found (expected files ending in "
                             f"{', '.join(IMAGE_SUFFIXES)})")
    out += list(images or [])
    return out


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


@cli_errors
def camera(
    images: Path = typer.Option(None, "--images", help="Folder of board images."),
    camera_index: str = typer.Option(None, "--camera", help="Capture views from this camera "
                                     "instead: a camera index, a video file or a folder of "
                                     "images (as the live commands take it)."),
    board: str = typer.Option("charuco", "--board", help="The board in the views (charuco "
                              "needs --marker-size)."),
    squares: str = typer.Option("9x6", "--squares", help="Board size in squares, COLSxROWS."),
    square_size: float = typer.Option(..., "--square-size", help="Side of a square, m."),
    marker_size: float = typer.Option(None, "--marker-size", help="Side of an ArUco marker "
                                      "of the ChArUco board, m (required with --board "
                                      "charuco: print sizes vary, e.g. 0.75 x the square)."),
    dictionary: str = typer.Option("DICT_5X5_100", "--dictionary",
                                   help="OpenCV ArUco dictionary of the ChArUco "
                                   "board: DICT_NxN_M, e.g. DICT_4X4_50."),
    output: Path = typer.Option(..., "-o", "--output", help="Intrinsics YAML to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing -o file."),
    views: int = typer.Option(20, "--views", help="With --camera: views to capture."),
    interval: float = typer.Option(1.0, "--interval", help="With --camera: least time "
                                   "between two captured views, s."),
    min_views: int = typer.Option(5, "--min-views", help="Fewest usable views accepted."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Calibrate camera intrinsics and distortion from board views.

    Writes: -o FILE, the intrinsics YAML (every --intrinsics option reads it); stdout,
    the fit and its RMS reprojection error.
    """

    if (images is None) == (camera_index is None):
        raise InputError("calibrate camera: give exactly one of --images DIR or --camera "
                         "CAMERA")
    check_output_path(output, "-o", overwrite)
    if board == "charuco" and marker_size is None:
        raise InputError("--marker-size: expected the side of the ChArUco board's ArUco "
                         f"markers in m (0 < size < --square-size {square_size}), found "
                         "none; measure it on the print (or use --board chessboard)")
    marker_size = 0.0 if marker_size is None else marker_size
    for name, v in (("--min-views", min_views), ("--views", views)):
        if v < 1:
            raise InputError(f"{name}: expected a number of views >= 1, found {v}")
    spec = BoardSpec(board, parse_squares(squares), square_size, marker_size, dictionary)
    detector = BoardDetector(spec)
    found: list = []
    size: tuple[int, int] | None = None
    if images is not None:
        paths = _images(None, images)
        source = f"--images {images}"
        for path in paths:
            gray = read_gray(path)
            if size is None:
                size = (gray.shape[1], gray.shape[0])
            elif (gray.shape[1], gray.shape[0]) != size:
                raise InputError(f"image {path}: size {gray.shape[1]}x{gray.shape[0]}, expected "
                                 f"{size[0]}x{size[1]} like the first image")
            view = detector.detect(gray)
            _progress(f"{path.name}: {'board found' if view else 'no board'}"
                      + (f" ({len(view[0])} corners)" if view else ""))
            if view is not None:
                found.append(view)
    else:
        source = f"--camera {camera_index}"
        with sigint_as_keyboard_interrupt(), open_source(camera_index) as cam:
            found, size = capture_board_views(cam, detector, views, interval)
    assert size is not None
    intr = calibrate_intrinsics(found, size[0], size[1], min_views=min_views, source=source)
    intr.save(output, extra={"board": {"kind": spec.kind, "squares": list(spec.squares),
                                       "square_size": spec.square_size,
                                       "marker_size": spec.marker_size,
                                       "dictionary": spec.dictionary},
                             "views": len(found)})
    if json_out:
        print_json({"output": str(output), "views": len(found), **intr.to_dict()})
    else:
        print(f"wrote {output}: fx {intr.fx:.2f} fy {intr.fy:.2f} cx {intr.cx:.2f} "
              f"cy {intr.cy:.2f} px, dist {[round(float(v), 5) for v in intr.dist]}, "
              f"RMS {intr.rms_px:.3f} px over {len(found)} views")


def capture_board_views(source, detector, n_views: int, interval_s: float,
                        max_frames: int = 100_000) -> tuple[list, tuple[int, int]]:
    """Read frames from a FrameSource and keep up to ``n_views`` in which the board is seen,
    at least ``interval_s`` apart (source timestamps) and with the board moved by at least
    5 percent of the image width since the last kept view. Returns (views, (width, height)).
    """

    views: list = []
    size: tuple[int, int] | None = None
    last_t: int | None = None
    last_centre = None
    for _ in range(max_frames):
        frame = source.read()
        if frame is None:
            break
        t_ns, gray = frame
        size = (gray.shape[1], gray.shape[0])
        if last_t is not None and t_ns - last_t < interval_s * 1e9:
            continue
        view = detector.detect(gray)
        if view is None:
            continue
        centre = view[1].mean(0)
        if last_centre is not None and np.linalg.norm(centre - last_centre) < 0.05 * size[0]:
            continue
        views.append(view)
        last_t, last_centre = t_ns, centre
        _progress(f"view {len(views)}/{n_views}: {len(view[0])} corners")
        if len(views) >= n_views:
            break
    if size is None:

        raise DeviceError("camera: no frames received")
    return views, size


def parse_pose_arg(text: str, option: str = "--palm-tag-in-hand"):  # -> (4, 4) array
    """A pose from a YAML file (``position`` + ``quaternion_xyzw`` or ``matrix``, at the top
    or under ``palm_tag``, as in a hand description) or 7 numbers ``x y z qx qy qz qw``."""


    path = Path(text)
    if path.is_file():

        try:
            data = yaml.safe_load(path.read_text())
        except (yaml.YAMLError, ValueError, RecursionError):  # incl. UnicodeDecodeError
            raise InputError(f"{option} {path}: not valid YAML") from None
        key = "palm_tag" if isinstance(data, dict) and "palm_tag" in data else "(top level)"
        node = data["palm_tag"] if key == "palm_tag" else data
        return pose_from_mapping(f"{option} {path}", node, key)
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        values = []
    if len(values) != 7 or not np.all(np.isfinite(values)) or \
            np.linalg.norm(values[3:]) < 1e-9:
        raise InputError(f"{option} {text!r}: expected a YAML file or 7 numbers "
                         f"'x y z qx qy qz qw' (m, non-zero quaternion)")
    return pose_from_pq(values[:3], values[3:])


def palm_tag_defaults(text: str) -> tuple[int | None, float | None]:
    """(id, size) of the palm tag in a YAML file's ``palm_tag`` block, when present."""
    path = Path(text)
    if not path.is_file():
        return None, None

    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, ValueError, RecursionError):
        return None, None
    node = data.get("palm_tag", data) if isinstance(data, dict) else {}
    if not isinstance(node, dict):
        return None, None
    tag_id, size = node.get("id"), node.get("size")
    return (int(tag_id) if isinstance(tag_id, int) else None,
            float(size) if isinstance(size, int | float) else None)


@cli_errors
def extrinsics(
    images: list[Path] = typer.Argument(None, help="Images of the palm tag."),
    folder: Path = typer.Option(None, "--images", help="Folder of images of the palm tag."),
    camera_index: str = typer.Option(None, "--camera", help="Capture from this camera: an "
                                     "index, a video file or a folder of images."),
    frames: int = typer.Option(30, "--views", help="With --camera: views (frames) to "
                               "average."),
    frames_old: int = old_spelling("--frames", "--views", "N"),
    intrinsics: str = typer.Option(..., "--intrinsics", "-i", help="Camera intrinsics YAML "
                                   "(FILE or FILE#GROUP)."),
    palm_tag_in_hand: str = typer.Option(..., "--palm-tag-in-hand",
                                         help="Palm tag pose in the hand frame: a YAML file "
                                         "(position + quaternion_xyzw, e.g. a hand "
                                         "description's palm_tag) or 'x y z qx qy qz qw'."),
    palm_tag_id: int = typer.Option(None, "--palm-tag-id", help="Palm tag id (default: from "
                                    "the --palm-tag-in-hand YAML)."),
    palm_tag_size: float = typer.Option(None, "--palm-tag-size", help="Palm tag size, m "
                                        "(default: from the --palm-tag-in-hand YAML)."),
    output: Path = typer.Option(..., "-o", "--output", help="Extrinsics YAML to write."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing -o file."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Camera-to-hand transform from the tag on the palm, averaged over the views.

    Writes: -o FILE, the extrinsics YAML (camera_in_hand, for --extrinsics); stdout, the
    pose and its spread over the views.
    """
    check_output_path(output, "-o", overwrite)
    frames = from_old_spelling(frames, frames_old, "calibrate extrinsics", "--frames",
                               "--views")
    palm_in_hand = parse_pose_arg(palm_tag_in_hand)
    default_id, default_size = palm_tag_defaults(palm_tag_in_hand)
    tag_id = palm_tag_id if palm_tag_id is not None else default_id
    size = palm_tag_size if palm_tag_size is not None else default_size
    if tag_id is None or size is None:
        raise InputError("calibrate extrinsics: expected --palm-tag-id and --palm-tag-size "
                         "(or a --palm-tag-in-hand YAML with palm_tag id and size)")
    check_tag_size(size, "--palm-tag-size")
    intr = load_intrinsics(intrinsics)
    paths = _images(images, folder) if (images or folder) else []
    if bool(paths) == (camera_index is not None):
        raise InputError("calibrate extrinsics: give images (or --images DIR) or --camera "
                         "CAMERA, not both or neither")
    detector = TagDetector()
    seen = []
    if paths:
        for path in paths:
            gray = read_gray(path)
            if gray.shape != (intr.height, intr.width):
                raise InputError(f"image {path}: size {gray.shape[1]}x{gray.shape[0]} does not "
                                 f"match the intrinsics ({intr.width}x{intr.height})")
            found = detector.detect(gray, intr, size, ids=[tag_id])
            _progress(f"{path.name}: {'palm tag found' if found else 'no palm tag'}")
            seen += [d.tag_in_camera for d in found]
        source = "images"
    else:
        with sigint_as_keyboard_interrupt(), open_source(camera_index) as cam:
            for _ in range(frames):
                frame = cam.read()
                if frame is None:
                    break
                seen += [d.tag_in_camera for d in detector.detect(frame[1], intr, size,
                                                                   ids=[tag_id])]
        source = f"--camera {camera_index}"
    if not seen:
        raise InputError(f"{source}: palm tag {tag_id} not seen in any view (check the id, "
                         f"lighting and that the palm is in view)")
    palm_in_camera_all = np.asarray(seen)
    palm_in_camera = average_poses(palm_in_camera_all)
    dp, da = pose_error(palm_in_camera_all, palm_in_camera[None])
    camera_in_hand = palm_in_hand @ inv(palm_in_camera)
    spread = {"position_std_m": float(np.sqrt(np.mean(dp**2))),
              "angle_std_rad": float(np.sqrt(np.mean(da**2)))}
    save_camera_in_hand(output, camera_in_hand, extra={
        "palm_tag": {"id": int(tag_id), "size": float(size)}, "views": len(seen),
        "spread": spread})
    p, q = pq_from_pose(camera_in_hand)
    if json_out:
        print_json({"output": str(output), "views": len(seen), "position": p,
                    "quaternion_xyzw": q, **spread})
    else:
        print(f"wrote {output}: camera_in_hand position [{p[0]:+.4f} {p[1]:+.4f} {p[2]:+.4f}] m "
              f"quaternion_xyzw [{q[0]:+.4f} {q[1]:+.4f} {q[2]:+.4f} {q[3]:+.4f}] from "
              f"{len(seen)} view(s) (spread {spread['position_std_m'] * 1000:.2f} mm, "
              f"{np.degrees(spread['angle_std_rad']):.2f} deg)")
