"""``handcli tags``: the AprilTags (tag36h11) found in images, with their poses.

For checking a setup: intrinsics, tag size and lighting. Poses are tag_in_camera in the
tag frame of :mod:`handcli.devices.tags` (docs/tag-frame.md: origin at the tag centre, x
right, y up on the official AprilTag layout printed upright, z out of the printed face
toward the camera), metres, quaternions xyzw. ``--decimate 2`` finds the tags on a
half-size image (about 4x faster on large photos; the corners are still refined on the
full image). A 16-bit image is scaled by the bits its values use, with a note on stderr
when that is fewer than 16 (12-bit camera data in a 16-bit PNG).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import typer

from handcli.cli.common import cli_errors, err_console, out_console, print_json
from handcli.cli.samples import sample
from handcli.devices.camera import read_gray_noted
from handcli.devices.intrinsics import load_intrinsics
from handcli.devices.tags import TagDetector
from handcli.errors import InputError
from handcli.model.se3 import pq_from_pose

MAX_TAG_SIZE_M = 2.0


def check_tag_size(tag_size: float, option: str = "--tag-size") -> float:
    """InputError unless 0 < tag_size <= 2 m."""


    if not math.isfinite(tag_size) or tag_size <= 0 or tag_size > MAX_TAG_SIZE_M:
        raise InputError(f"{option} {tag_size}: expected the side of the tag's black square in "
                         f"metres, 0 < size <= {MAX_TAG_SIZE_M:g}")
    return tag_size


@cli_errors
def tags(
    images: list[Path] = typer.Argument(None, metavar="IMAGE", help="Image files to look "
                                        "for tags in (or --sample)."),
    sample_name: str = typer.Option(None, "--sample", metavar="NAME", help="The shipped "
                                    "sample tag image (tags_model_o) with its intrinsics "
                                    "and POM tag size, in place of IMAGE, -i and --tag-size "
                                    "(each may still be given)."),
    intrinsics: str = typer.Option(None, "--intrinsics", "-i",
                                   help="Camera intrinsics YAML (ours, or plain K + width + "
                                        "height; FILE#GROUP picks a group); required "
                                        "without --sample."),
    tag_size: float = typer.Option(None, "--tag-size", help="Side of the tag's black "
                                   "square, m; required without --sample."),
    ids: list[int] = typer.Option(None, "--id", help="Only these tag ids (repeatable)."),
    decimate: float = typer.Option(1.0, "--decimate", metavar="FACTOR",
                                   help="Find the tags on an image this many times smaller "
                                   "(>= 1; 2 is about 4x faster; corners are refined on "
                                   "the full image)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout: "
                                  "{images: [{image, tags: [{id, position, "
                                  "quaternion_xyzw}]}]}."),
) -> None:
    """Print the tag36h11 tags found in IMAGE... with their poses in the camera frame.

    Writes: stdout, each image's tags.
    """
    if sample_name is not None:
        s = sample(sample_name, "tag image")
        images = list(images or []) or [s.paths()[0]]
        intrinsics = intrinsics if intrinsics is not None else str(s.paths()[1])
        tag_size = tag_size if tag_size is not None else s.tag_size
    if not images:
        raise InputError("IMAGE: expected at least one image file (or --sample NAME), "
                         "found none")
    if intrinsics is None:
        raise InputError("--intrinsics: expected the camera's intrinsics YAML (or "
                         "--sample NAME), found none")
    if tag_size is None:
        raise InputError("--tag-size: expected the side of the tag's black square in m "
                         "(or --sample NAME), found none")
    check_tag_size(tag_size)
    if not (math.isfinite(decimate) and 1.0 <= decimate <= 16.0):
        raise InputError(f"--decimate {decimate}: expected a factor from 1 to 16")
    intr = load_intrinsics(intrinsics)
    # read every image first so that a bad path fails before any output
    frames, notes = [], []
    for path in images:
        gray, note = read_gray_noted(path)
        frames.append((path, gray))
        if note:
            notes.append(f"handcli: note: image {path}: {note}")
    for line in notes:
        print(line, file=sys.stderr, flush=True)
    for path, gray in frames:
        if gray.shape != (intr.height, intr.width):
            raise InputError(f"image {path}: size {gray.shape[1]}x{gray.shape[0]} does not match "
                             f"the intrinsics ({intr.width}x{intr.height}, {intrinsics})")
    detector = TagDetector(quad_decimate=decimate)
    results = []
    for path, gray in frames:
        found = []
        for d in detector.detect(gray, intr, tag_size, ids or None):
            p, q = pq_from_pose(d.tag_in_camera)
            found.append({"id": d.id, "position": [float(v) for v in p],
                          "quaternion_xyzw": [float(v) for v in q],
                          "reprojection_error_px": d.reprojection_error_px,
                          "decision_margin": d.decision_margin})
        results.append({"image": str(path), "tags": found})
    if json_out:
        print_json({"images": [{"image": r["image"],
                                "tags": [{k: t[k] for k in ("id", "position",
                                                            "quaternion_xyzw")}
                                         for t in r["tags"]]} for r in results]})
        return
    out = out_console()
    for r in results:
        out.print(f"{r['image']}: {len(r['tags'])} tag(s)")
        for t in r["tags"]:
            x, y, z = t["position"]
            qx, qy, qz, qw = t["quaternion_xyzw"]
            out.print(f"  id {t['id']:3d}  position [{x:+.4f} {y:+.4f} {z:+.4f}] m  "
                      f"quaternion_xyzw [{qx:+.4f} {qy:+.4f} {qz:+.4f} {qw:+.4f}]  "
                      f"reprojection {t['reprojection_error_px']:.2f} px  "
                      f"margin {t['decision_margin']:.0f}")
    if not any(r["tags"] for r in results):
        err_console().print("no tags found (tag36h11; check focus, lighting and --tag-size)")
