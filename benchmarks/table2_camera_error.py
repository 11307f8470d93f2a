"""How much of Table 2's letter error is the lab's camera calibration error.

One letter trial of ``table2.py`` (the same write pipeline, seeds and settings), run
twice: in the default model world with a lab's errors, and in the same world with a
perfectly calibrated camera (``Mismatch.camera_pos_error`` and ``camera_rot_error_deg``
zero, everything else as it is). Table 2's errors are true positions in the hand
frame; the camera-to-hand error shifts every observed waypoint, and a controller
steering on that camera cannot see it.

    python benchmarks/table2_camera_error.py [--letter I] [--trial 1] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import table2
from _results import STDOUT, add_json_option, emit  # benchmarks/_results.py

from handcli.control.controller import WRITE_TOL
from handcli.sim.world import Mismatch


def letter_errors(a: argparse.Namespace, mismatch: Mismatch) -> dict:
    """The waypoints' true errors (mm) of one letter trial in worlds of ``mismatch``."""
    _seed, grasp, outcomes = table2.write_trial(a.letter, a.trial, "dls", a, mismatch)
    e = [1e3 * o.error_m for o in outcomes]
    return {"status": grasp.estimate.status, "regrasps": grasp.regrasps,
            "errors_mm": e, "mean_error_mm": float(np.mean(e))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--letter", choices=list("IJR"), default="I")
    ap.add_argument("--trial", type=int, default=1)
    add_json_option(ap, "one JSON object on stdout")
    a = ap.parse_args()
    for k, v in {"seed": 0, "object": "C", "window": 1.0, "particles": 10_000,
                 "tol": WRITE_TOL, "height": 0.012, "place": "auto", "regrasps": 3}.items():
        setattr(a, k, v)
    lab = Mismatch()
    res = {"letter": a.letter, "trial": a.trial,
           "lab_errors": letter_errors(a, lab),
           "camera_calibrated": letter_errors(a, dataclasses.replace(
               lab, camera_pos_error=0.0, camera_rot_error_deg=0.0))}
    if a.json != STDOUT:
        for k in ("lab_errors", "camera_calibrated"):
            r = res[k]
            print(f"{k:18s} {r['status']}, {r['regrasps']} regrasps, waypoint errors "
                  f"{np.round(r['errors_mm'], 2).tolist()} mm, mean {r['mean_error_mm']:.2f}")
    emit(a.json, __file__, res)


if __name__ == "__main__":
    main()
