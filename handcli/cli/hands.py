"""``handcli hands``: list, show and check hand descriptions.

- ``handcli hands [--json]`` lists the shipped hands (name, fingers, description).
- ``handcli hands show NAME_OR_PATH [--motor U ...] [--json]`` prints the parsed
  description and what follows from it: joint and motor names, pulleys, springs,
  limits, the free-swing configuration (eq. 15-16, no contact) at given finger-motor
  positions, the contact points there (hand frame, mm) and the grasp frame (eq. 5).
- ``handcli hands check PATH [--json]`` validates a hand description file.
- ``handcli hands urdf NAME_OR_PATH -o hand.urdf [--overwrite] [--json]`` writes the
  hand's URDF (:mod:`handcli.viz.urdf`): links, revolute joints with their limits,
  boxes, cylinders and spheres to draw and collide, the abduction as fixed joints, and
  frames for the contacts, the grasp, the POM and the palm tag. ``-o -`` prints it.

A hand is named by a shipped name (``model_o``, ``t42``) or by a path to a YAML file.
An invalid description is one line on stderr and exit code 2.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
import typer

from handcli.cli.common import check_output_path, cli_errors, print_json
from handcli.description import load_hand, shipped_hands
from handcli.errors import InputError
from handcli.files import atomic_write_text
from handcli.model.grasp_frame import grasp_frame, grasp_frame_is_degenerate
from handcli.model.kinematics import contacts
from handcli.model.se3 import pq_from_pose
from handcli.viz.urdf import hand_tree, hand_urdf

app = typer.Typer(
    name="hands",
    help="List, show and check hand descriptions (shipped names or YAML paths).",
    invoke_without_command=True,
    no_args_is_help=False,
    add_completion=False,
    rich_markup_mode=None,
)

DEFAULT_MOTOR_RAD = 1.0


def list_hands() -> list[dict[str, Any]]:
    """The shipped hands: name, number of fingers, description, file (plain JSON types)."""

    out = []
    for name in shipped_hands():
        hand = load_hand(name)
        out.append({"name": hand.name, "fingers": hand.n_fingers,
                    "description": hand.raw.get("description", ""), "path": hand.source})
    return out


def _print_list(rows: list[dict[str, Any]]) -> None:
    if not rows:
        print("no shipped hand descriptions found")
        return
    w = max(len(r["name"]) for r in rows)
    print(f"{'name':<{w}}  fingers  description")
    for r in rows:
        print(f"{r['name']:<{w}}  {r['fingers']:>7}  {r['description']}")


@app.callback()
@cli_errors
def hands(
    ctx: typer.Context,
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout "
                                  "({\"hands\": [...]})."),
) -> None:
    """List the shipped hands (name, fingers, description); see also show and check."""
    if ctx.invoked_subcommand is not None:
        return
    rows = list_hands()
    if json_out:
        print_json({"hands": rows})
    else:
        _print_list(rows)


@app.command("list")
@cli_errors
def list_cmd(
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout "
                                  "({\"hands\": [...]})."),
) -> None:
    """List the shipped hands (the same as plain "handcli hands")."""
    rows = list_hands()
    if json_out:
        print_json({"hands": rows})
    else:
        _print_list(rows)


def parse_motor_positions(entries: list[str] | None, finger_motors: tuple[str, ...],
                          default: float = DEFAULT_MOTOR_RAD) -> list[float]:
    """Finger-motor positions (F,) in rad from ``--motor`` entries.

    Entries may be repeated and each may be a comma list. Either all are plain numbers
    (one value for every finger motor, or exactly one per finger motor in finger order)
    or all are ``NAME=VALUE`` (motors not named keep ``default``). Raises InputError.
    """


    names = list(finger_motors)
    items = [s.strip() for e in (entries or []) for s in e.split(",") if s.strip()]
    if not items:
        return [default] * len(names)
    expect = (f"{len(names)} finger-motor positions in rad ({', '.join(names)}), one value "
              "for all, or NAME=VALUE")
    named = ["=" in s for s in items]
    if any(named) and not all(named):
        raise InputError(f"--motor: expected {expect}, found a mix of plain and NAME=VALUE "
                         f"entries: {', '.join(items)}")

    def number(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise InputError(f"--motor: expected {expect}, found {text!r}") from None
        if not math.isfinite(v):
            raise InputError(f"--motor: expected a finite position in rad, found {text!r}")
        return v

    if all(named):
        out = {n: default for n in names}
        for s in items:
            key, _, val = s.partition("=")
            key = key.strip()
            if key not in out:
                raise InputError(f"--motor: expected a finger motor name ({', '.join(names)}), "
                                 f"found {key!r}")
            out[key] = number(val.strip())
        return [out[n] for n in names]
    values = [number(s) for s in items]
    if len(values) == 1:
        return values * len(names)
    if len(values) != len(names):
        raise InputError(f"--motor: expected {expect}, found {len(values)} values: "
                         f"{', '.join(items)}")
    return values


def describe(hand: Any, u: list[float]) -> dict[str, Any]:
    """Everything ``hands show`` prints, as plain JSON types.

    Args:
        hand: a HandModel.
        u: (F,) finger-motor positions from the calibrated zero, rad (closing positive).
    Units are in the key names: ``_m``, ``_mm``, ``_rad``, ``_deg``.
    """


    u_arr = np.asarray(u, dtype=float)
    c = hand.free_swing(u_arr[None])                       # (1, 2F) rad
    p = contacts(hand, c)                                  # (1, N, 3) m
    tendon_u = hand.tendon_motor(c)[0]                     # (F,) rad, eq. 16
    lo, hi = hand.limits[:, 0], hand.limits[:, 1]
    at_limit = []
    for j, name in enumerate(hand.joint_names):
        k = j % 2
        if abs(c[0, j] - lo[k]) < 1e-12 or abs(c[0, j] - hi[k]) < 1e-12:
            at_limit.append(name)
    degenerate = bool(np.asarray(grasp_frame_is_degenerate(p))[0])
    frame: dict[str, Any] | None = None
    if not degenerate:
        G = grasp_frame(p)[0]                              # grasp_in_hand (4, 4)
        pos, quat = pq_from_pose(G)
        frame = {"origin_mm": pos * 1e3, "quaternion_xyzw": quat,
                 "x_axis": G[:3, 0], "y_axis": G[:3, 1], "z_axis": G[:3, 2],
                 "grasp_in_hand": G}
    raw = hand.raw
    fingers = []
    for i, name in enumerate(hand.finger_names):
        fingers.append({
            "name": name,
            "base_mm": hand.base[i] * 1e3,
            "flexion_axis": hand.axis[i],
            "extension": hand.up[i],
            "inward": hand.inward[i],
            "swivel": raw["fingers"][i].get("swivel", 0),
            "motor": hand.finger_motor[i],
            "contact_mm": hand.contact_st[i] * 1e3,
        })
    palm = None
    if hand.palm_tag is not None:
        pos, quat = pq_from_pose(hand.palm_tag.tag_in_hand)
        palm = {"id": hand.palm_tag.id, "size_m": hand.palm_tag.size, "position_m": pos,
                "quaternion_xyzw": quat}
    return {
        "hand": hand.name,
        "description": raw.get("description", ""),
        "source": hand.source,
        "fingers": fingers,
        "d_c": hand.d_c,
        "d_a": hand.d_a,
        "joint_names": hand.joint_names,
        "motors": [{"name": m.name, "id": m.id, "direction": m.direction, "kind": m.kind}
                   for m in hand.motors],
        "finger_motors": list(hand.finger_motor),
        "links_m": {"proximal": hand.link_proximal, "distal": hand.link_distal},
        "pulleys_m": {"motor": hand.r_m, "proximal": hand.r_p, "distal": hand.r_d},
        "springs": {"proximal": hand.k_p, "distal": hand.k_d},
        "joint_limits_rad": {"proximal": hand.limits[0], "distal": hand.limits[1]},
        "abduction_deg": hand.abduction_deg,
        "contacts": [{"finger": hand.finger_names[f], "lateral_m": float(lat)}
                     for f, lat in zip(hand.contact_finger, hand.contact_lateral, strict=True)],
        "palm_tag": palm,
        "free_swing": {
            "motor_rad": dict(zip(hand.finger_motor, u_arr.tolist(), strict=True)),
            "joints_rad": dict(zip(hand.joint_names, c[0].tolist(), strict=True)),
            "at_limit": at_limit,
            "tendon_motor_rad": dict(zip(hand.finger_motor, tendon_u.tolist(), strict=True)),
            "contacts_mm": p[0] * 1e3,
            "grasp_frame": frame,
        },
    }


def _vec(v: Any, fmt: str = "{:8.3f}") -> str:
    return "[" + ", ".join(fmt.format(float(x)) for x in v) + "]"


def _print_description(d: dict[str, Any]) -> None:
    fs = d["free_swing"]
    lines = [
        f"hand:        {d['hand']}",
        f"description: {d['description']}",
        f"source:      {d['source']}",
        f"dimensions:  d_c = {d['d_c']} joint angles, d_a = {d['d_a']} finger motors",
        f"links:       proximal {d['links_m']['proximal'] * 1e3:g} mm, "
        f"distal {d['links_m']['distal'] * 1e3:g} mm",
        f"pulleys:     r_m {d['pulleys_m']['motor'] * 1e3:g} mm, "
        f"r_p {d['pulleys_m']['proximal'] * 1e3:g} mm, "
        f"r_d {d['pulleys_m']['distal'] * 1e3:g} mm",
        f"springs:     k_p {d['springs']['proximal']:g}, k_d {d['springs']['distal']:g}",
        "limits:      proximal [{:g}, {:g}] rad, distal [{:g}, {:g}] rad".format(
            *d["joint_limits_rad"]["proximal"], *d["joint_limits_rad"]["distal"]),
        "abduction:   " + ("none" if d["abduction_deg"] is None
                           else f"{d['abduction_deg']:g} deg (fixed, symmetric swivel)"),
        "fingers:",
    ]
    w = max(len(f["name"]) for f in d["fingers"])
    for f in d["fingers"]:
        lines.append(f"  {f['name']:<{w}}  base {_vec(f['base_mm'], '{:6.1f}')} mm  "
                     f"axis {_vec(f['flexion_axis'], '{:6.3f}')}  "
                     f"extension {_vec(f['extension'], '{:6.3f}')}  motor {f['motor']}  "
                     f"contact {_vec(f['contact_mm'], '{:.1f}')} mm")
    lines.append("motors:")
    for m in d["motors"]:
        lines.append(f"  {m['name']:<{max(len(x['name']) for x in d['motors'])}}  "
                     f"id {m['id']:>3}  direction {m['direction']:+d}  {m['kind']}")
    lines.append("joints:      " + ", ".join(d["joint_names"]))
    lines.append("contacts:    " + ", ".join(
        f"p{i + 1} {c['finger']}" + (f" (lateral {c['lateral_m'] * 1e3:+g} mm)"
                                     if c["lateral_m"] else "")
        for i, c in enumerate(d["contacts"])))
    if d["palm_tag"] is not None:
        t = d["palm_tag"]
        lines.append(f"palm tag:    id {t['id']}, {t['size_m'] * 1e3:g} mm, at "
                     f"{_vec([x * 1e3 for x in t['position_m']], '{:.1f}')} mm, quaternion "
                     f"xyzw {_vec(t['quaternion_xyzw'], '{:.3f}')}")
    lines.append("free swing at motors " + ", ".join(
        f"{k} = {v:g}" for k, v in fs["motor_rad"].items()) + " rad (no contact):")
    jw = max(len(n) for n in fs["joints_rad"])
    for n, v in fs["joints_rad"].items():
        lines.append(f"  {n:<{jw}}  {v:8.4f} rad" + ("  (at limit)" if n in fs["at_limit"]
                                                     else ""))
    lines.append("  contacts (hand frame, mm):")
    for i, (c, p) in enumerate(zip(d["contacts"], fs["contacts_mm"], strict=True)):
        lines.append(f"    p{i + 1} {c['finger']:<{w}}  {_vec(p)}")
    g = fs["grasp_frame"]
    if g is None:
        lines.append("  grasp frame: degenerate (p1, p2, p3 colinear)")
    else:
        lines.append(f"  grasp frame (eq. 5): origin {_vec(g['origin_mm'])} mm, "
                     f"quaternion xyzw {_vec(g['quaternion_xyzw'], '{:.4f}')}")
        for ax in ("x", "y", "z"):
            lines.append(f"    {ax} axis {_vec(g[ax + '_axis'], '{:7.4f}')}")
    print("\n".join(lines))


@app.command("show")
@cli_errors
def show(
    hand_name: str = typer.Argument(..., metavar="NAME_OR_PATH",
                                    help="A shipped hand (model_o, t42) or a YAML path."),
    motor: list[str] = typer.Option(
        None, "--motor", "-u", metavar="U",
        help="Finger-motor positions from the calibrated zero, rad, for the free-swing "
        "configuration: repeat or comma-separate, one per finger motor in finger order, one "
        f"value for all, or NAME=VALUE (default {DEFAULT_MOTOR_RAD:g} each)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Print a hand description and its derived facts (joints, motors, free swing, contacts)."""

    hand = load_hand(hand_name)
    u = parse_motor_positions(motor, hand.finger_motor)
    d = describe(hand, u)
    if json_out:
        print_json(d)
    else:
        _print_description(d)


@app.command("check")
@cli_errors
def check(
    path: str = typer.Argument(..., metavar="PATH",
                               help="A hand description YAML file (or a shipped name)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Validate a hand description: 'ok: PATH (...)' and exit 0, or one error line, exit 2."""

    hand = load_hand(path)
    if json_out:
        print_json({"ok": True, "path": path, "source": hand.source, "hand": hand.name,
                    "fingers": hand.n_fingers, "contacts": hand.n_contacts})
    else:
        print(f"ok: {path} (hand {hand.name}, {hand.n_fingers} fingers)")


@app.command("urdf")
@cli_errors
def urdf(
    hand_name: str = typer.Argument(..., metavar="NAME_OR_PATH",
                                    help="A shipped hand (model_o, t42) or a YAML path."),
    output: str = typer.Option(..., "-o", "--output", metavar="FILE",
                               help="The URDF file to write ('-': print it on stdout)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing file."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout "
                                  "(the file, links, joints)."),
) -> None:
    """Write the hand's URDF, generated from its description (joint names as the estimator's).

    Writes: -o FILE, the URDF ('-o -': on stdout); stdout, the file, links and joints.
    """
    if output == "-" and json_out:
        raise InputError("-o -: prints the URDF on stdout, which --json needs; give a file")
    if output != "-":
        check_output_path(output, "-o", overwrite)
    hand = load_hand(hand_name)
    text = hand_urdf(hand)
    if output == "-":
        sys.stdout.write(text)
        return
    atomic_write_text(output, text)
    tree = hand_tree(hand)
    if json_out:
        print_json({"path": output, "hand": hand.name, "links": len(tree.links),
                    "joints": {k: sum(j.kind == k for j in tree.joints)
                               for k in ("revolute", "fixed", "floating")}})
    else:
        print(f"wrote {output}: hand {hand.name}, {len(tree.links)} links, "
              f"{len(tree.revolute)} revolute joints ({', '.join(hand.joint_names)})")
