"""Regenerate the shipped sample tag image and its intrinsics (deterministic).

    python samples/make_sample_tags.py

Renders, with handcli's own renderer (:mod:`handcli.devices.render`), what a 640x480
camera sees of a Model O setup: the POM tag (tag36h11 id 0, 20 mm, on the object) and
the palm tag (id 1, 30 mm), with a little sensor noise from a fixed seed. Writes:

- ``tags_model_o.png``: the image;
- ``tags_model_o.yaml``: the camera's intrinsics (handcli's YAML form).

``handcli tags --sample tags_model_o`` detects both (it passes ``--tag-size 0.02``,
so the palm tag's reported distance is scaled by 0.02/0.03, as on a real setup where
the tags differ in size: ``--id 1 --tag-size 0.03`` measures it). The poses it should
find are in :data:`TAGS`.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from handcli.devices.intrinsics import Intrinsics
from handcli.devices.render import look_at_pose, render_planes, tag_plane

HERE = Path(__file__).resolve().parent
INTRINSICS = Intrinsics(K=[[615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, 1.0]],
                        width=640, height=480)
TAGS = (  # (id, size m, position in camera m, roll rad, tilt_x rad)
    (0, 0.02, (0.015, -0.02, 0.25), 0.3, 0.35),
    (1, 0.03, (-0.03, 0.045, 0.28), -0.1, -0.5),
)
"""The rendered tags: tag_in_camera = look_at_pose(position, roll, tilt_x)."""


def main() -> None:
    planes = [tag_plane(i, s, look_at_pose(p, roll=r, tilt_x=t)) for i, s, p, r, t in TAGS]
    img = render_planes(INTRINSICS, planes, noise_std=2.0, rng=np.random.default_rng(0),
                        supersample=4)
    cv2.imwrite(str(HERE / "tags_model_o.png"), img)
    INTRINSICS.save(HERE / "tags_model_o.yaml", extra={
        "source": "samples/make_sample_tags.py (a rendered camera)"})


if __name__ == "__main__":
    main()
