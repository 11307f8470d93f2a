"""The live-hardware options shared by every live command.

One declaration each, reused as the default of every command's parameter, so the
commands cannot drift apart. A lab's setup file (``--setup``, or ``handcli.yaml`` in
the working directory; docs/setup.md) provides defaults for all of them.
"""

from __future__ import annotations

import typer

PORT = typer.Option(None, "--port", help="Live hardware: servo bus port, or virtual (the "
                    "servo emulator on the simulated hand).")
CAMERA = typer.Option(None, "--camera", help="Live hardware: camera index, video file, image "
                      "folder, or virtual (rendered frames).")
SETUP = typer.Option(None, "--setup", help="Live: setup file (default ./handcli.yaml when "
                     "present; see docs/setup.md).")
CALIBRATION = typer.Option(None, "--calibration", help="Hand calibration YAML: its safe "
                           "range bounds every move.")
BAUD = typer.Option(None, "--baud", help="Live: bus baud rate (default 57600).")
INTRINSICS = typer.Option(None, "--intrinsics", "-i", help="Live: camera intrinsics YAML (FILE or "
                          "FILE#GROUP).")
EXTRINSICS = typer.Option(None, "--extrinsics", help="Live: camera_in_hand from `calibrate "
                          "extrinsics` (default: from the palm tag).")
POM_TAG_ID = typer.Option(None, "--pom-tag-id", help="Live: POM tag id.")
POM_TAG_SIZE = typer.Option(None, "--pom-tag-size", help="Live: POM tag size, m.")
PALM_TAG_ID = typer.Option(None, "--palm-tag-id", help="Live: palm tag id.")
PALM_TAG_SIZE = typer.Option(None, "--palm-tag-size", help="Live: palm tag size, m.")
SAFE_STATE = typer.Option(None, "--safe-state", help="Live: hold (default) or release: the "
                          "motors' state on Ctrl-C or a fault.")

ALL = (PORT, CAMERA, SETUP, CALIBRATION, BAUD, INTRINSICS, EXTRINSICS, POM_TAG_ID,
       POM_TAG_SIZE, PALM_TAG_ID, PALM_TAG_SIZE, SAFE_STATE)
"""Every option of a command that runs the hand and the camera (twiddle, estimate,
track, write)."""
