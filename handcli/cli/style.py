"""One look for every command's ``--help``: metavars, usage lines and an example.

:func:`apply_style` runs on each click command as the registry in
:mod:`handcli.cli.app` loads it, so the commands cannot drift apart whoever declares
their options:

- every option that takes a value shows one upper-case metavar: the name of the
  thing for the options every command shares (``--hand HAND``, ``--port PORT``,
  ``--seed SEED``, ``--log FILE``; :data:`METAVARS`), else the unit or kind of its
  type (``N``, ``NUM``, ``FILE``, ``TEXT``); an option's own explicit metavar wins;
- every option that takes one of a fixed set of values lists them, as typed, in
  brackets: ``--board [charuco|chessboard]`` (:data:`CHOICES`; lower-case literals
  where an upper-case name stands for a value of your own);
- every positional argument is shown by its upper-case name, without typer's type
  label, and usage lines read ``LOG``, ``[LOG]``, ``IMAGE...`` (not ``{text}`` or
  ``[[LOG]]``);
- every command's help ends with an ``Example:`` block (:data:`EXAMPLES`).

Kept light: typer only, no numerics, so that ``handcli --help`` stays fast.
"""

from __future__ import annotations

import typing
from pathlib import Path

from typer._click import core as click_core
from typer.core import TyperArgument, TyperGroup, TyperOption

METAVARS: dict[str, str] = {
    "--hand": "HAND", "--port": "PORT", "--camera": "CAMERA", "--baud": "BAUD",
    "--setup": "FILE", "--calibration": "FILE", "--intrinsics": "FILE",
    "--extrinsics": "FILE", "--config": "FILE", "--estimate": "FILE", "--log": "FILE",
    "--output": "FILE", "--plot": "FILE", "--map": "FILE", "--extrinsics-out": "FILE",
    "--images": "DIR", "--pom-tag-id": "ID", "--palm-tag-id": "ID", "--id": "ID",
    "--new-id": "ID", "--new-baud": "BAUD", "--pom-tag-size": "M", "--palm-tag-size": "M",
    "--tag-size": "M", "--square-size": "M", "--marker-size": "M", "--seed": "SEED",
    "--particles": "N", "--steps": "N", "--max-steps": "N",
    "--sample": "NAME", "--font": "FONT", "--dictionary": "DICT",
    "--amplitude": "RAD", "--late-amplitude": "RAD", "--window": "RAD",
    "--sigma-pos": "M", "--sigma-rot": "RAD",
    "--tag-noise-pos": "M", "--tag-noise-rot": "RAD", "--motor-noise": "RAD",
    "--spacing": "M", "--height": "M", "--tol": "M", "--view-port": "PORT",
}
"""The metavar of each option shared by several commands (or naming a unit)."""

CHOICES: dict[str, tuple[str, ...]] = {
    "--world": ("model", "physics"), "--safe-state": ("hold", "release"),
    "--object": ("C", "SC", "TTP", "TP", "DC", "TC", "MC", "LC"),
    "--board": ("charuco", "chessboard"), "--fit": ("all", "model"),
    "--prior": ("tendon", "box"), "--frames": ("all", "first"),
    "--resampling": ("systematic", "stratified", "multinomial", "residual"),
    "--twiddle": ("random", "active"), "--controller": ("dls", "transpose"),
    "--place": ("auto", "centre"),
    "--time-unit": ("s", "ms", "us", "ns"), "--position-unit": ("m", "mm", "cm"),
    "--angle-unit": ("rad", "deg"), "--motor-unit": ("ticks", "rad", "deg"),
    "--orientation-kind": ("euler", "quaternion", "rotvec"),
    "--quaternion-order": ("xyzw", "wxyz"), "--frame": ("tracker", "camera"),
}
"""The values of each option that takes one of a fixed set, shown as its metavar by
:func:`choice_metavar` (the lists the commands check them against, literal here so that
``--help`` imports no numerics; tests/test_cli_help_style.py holds them to those).
The Hershey fonts (32) and OpenCV's ArUco dictionaries are too many to list: ``FONT``
and ``DICT``, their help names them."""


def choice_metavar(values: typing.Sequence[str]) -> str:
    """The metavar of an option taking one of ``values``: ``[charuco|chessboard]``."""
    return "[" + "|".join(values) + "]"


_BY_TYPE: dict[type, str] = {int: "N", float: "NUM", Path: "FILE", str: "TEXT"}

EXAMPLES: dict[str, str] = {
    "calibrate hand": "handcli calibrate hand --port virtual -o calibration.yaml",
    "calibrate camera": "handcli calibrate camera --images views/ --square-size 0.025 "
                        "-o camera.yaml",
    "calibrate extrinsics": "handcli calibrate extrinsics palm.png -i camera.yaml "
                            "--palm-tag-in-hand hands/model_o.yaml -o extrinsics.yaml",
    "hands list": "handcli hands list",
    "hands show": "handcli hands show model_o",
    "hands check": "handcli hands check my_hand.yaml",
    "hands urdf": "handcli hands urdf model_o -o model_o.urdf",
    "tags": "handcli tags --sample tags_model_o",
    "twiddle": "handcli twiddle --sim --steps 30 --log run.mcap",
    "estimate": "handcli estimate --sample model_o_C -o estimate.npz",
    "track": "handcli track --sim --steps 30 --log track.mcap",
    "write": "handcli write R --sim --plot r.png",
    "log info": "handcli log info --sample model_o_C",
    "log import": "handcli log import run.csv --hand model_o --map map.yaml -o run.mcap",
    "predict": "handcli predict --sample model_o_C --hand model_o",
    "view": "handcli view --sample model_o_C",
    "config show": "handcli config show --config my.yaml",
    "scan": "handcli scan --port virtual",
    "motors set-id": "handcli motors set-id --port /dev/ttyUSB0 --id 1 --new-id 3 --yes",
    "motors set-baud": "handcli motors set-baud --port /dev/ttyUSB0 --id 1 "
                       "--new-baud 1000000 --yes",
    "motors home": "handcli motors home --port virtual",
    "grasp": "handcli grasp --port virtual",
    "samples list": "handcli samples list",
    "samples copy": "handcli samples copy model_o_C .",
}
"""An example command line for every command, shown at the end of its --help."""


class StyledArgument(TyperArgument):
    """A positional argument shown as its upper-case metavar only: ``LOG`` when
    required, ``[LOG]`` when not, ``IMAGE...`` when it takes several."""

    def _usage_display_name(self) -> str:
        name = self.display_name_raw
        name = name if self.required else f"[{name}]"
        return name + ("..." if self.nargs != 1 else "")

    def _rich_display_name(self) -> str:
        return self.display_name_raw + ("..." if self.nargs != 1 else "")

    def display_type_rich(self, ctx: click_core.Context) -> str | None:
        return None


def _type_metavar(param: TyperOption) -> str:
    ann = param.type_descriptor.annotation
    args = [a for a in typing.get_args(ann) if a is not type(None)]
    if typing.get_origin(ann) is list or (len(args) == 1):
        ann = args[0] if args else ann
        inner = [a for a in typing.get_args(ann) if a is not type(None)]
        ann = inner[0] if typing.get_origin(ann) is list and inner else ann
    return _BY_TYPE.get(ann, "VALUE") if isinstance(ann, type) else "VALUE"


def apply_style(cmd: click_core.Command, path: str) -> None:
    """Give ``cmd`` (and, for a group, each subcommand, ``path`` its command path
    without ``handcli``) the look described in the module docstring."""
    if isinstance(cmd, TyperGroup):
        for name, sub in cmd.commands.items():
            apply_style(sub, f"{path} {name}")
        return
    for p in cmd.params:
        if isinstance(p, TyperArgument):
            if p.metavar is None:
                p.metavar = p.name.upper()
            p.__class__ = StyledArgument
        elif isinstance(p, TyperOption) and not p.is_flag and p.metavar is None:
            long = [o for o in p.opts if o.startswith("--")]
            name = long[0] if long else ""
            p.metavar = (choice_metavar(CHOICES[name]) if name in CHOICES else
                         METAVARS.get(name) or _type_metavar(p))
    example = EXAMPLES.get(path)
    if example and "Example:" not in (cmd.help or ""):
        cmd.help = (cmd.help or "").rstrip() + f"\n\n\b\nExample:\n  {example}"
