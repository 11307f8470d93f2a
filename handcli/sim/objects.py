"""Presets for the paper's eight test objects (Sec. 6.1, Fig. 6).

The paper names the objects but gives no sizes; the sizes below are our choice
(plausible for the hands' fingertip spans) and are stated in docs/simulator.md.
``grasp_width`` is the mean distance between the fingers' contact centres that
:func:`handcli.model.grasps.sample_grasps` aims for: about 0.85 x the diameter for a
round section held by three fingers, half the side for a triangular prism (the
contacts sit near the middles of its faces), and the thickness for a cuboid squeezed
between the T42's two fingers. The POM tag sits on the top face, ``height / 2`` above
the grasp centre (plus a random offset of a few mm, see :class:`~handcli.sim.world.SimWorld`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from handcli.errors import InputError


@dataclass(frozen=True)
class ObjectPreset:
    """A test object: its name, the hand it is used with and its size (m).

    name: short name as in Table 1 (C, SC, ...).
    title: the paper's long name.
    hand: hand description name it is grasped by ("model_o" or "t42").
    shape: "cylinder", "triangular_prism", "twisted_triangular_prism",
        "deformed_cylinder" or "cuboid".
    size: shape parameters (m): cylinder/deformed cylinder (diameter or
        [major, minor] axes), prisms (side), cuboid (thickness, width).
    height: object height, m (the tag is on top, height / 2 above the grasp centre).
    grasp_width: target mean distance between finger contact centres, m.
    tag_size: edge of the POM tag's black square, m.
    """

    name: str
    title: str
    hand: str
    shape: str
    size: tuple[float, ...]
    height: float
    grasp_width: float
    tag_size: float = 0.02

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["size"] = list(self.size)
        return d


OBJECTS: dict[str, ObjectPreset] = {p.name: p for p in (
    # Model O (three fingers)
    ObjectPreset("C", "cylinder", "model_o", "cylinder", (0.040,), 0.100, 0.034),
    ObjectPreset("SC", "short cylinder", "model_o", "cylinder", (0.040,), 0.050, 0.034),
    ObjectPreset("TTP", "twisted triangular prism", "model_o", "twisted_triangular_prism",
                 (0.055,), 0.090, 0.028),
    ObjectPreset("TP", "triangular prism", "model_o", "triangular_prism", (0.060,), 0.080,
                 0.030),
    ObjectPreset("DC", "deformed cylinder", "model_o", "deformed_cylinder", (0.050, 0.038),
                 0.090, 0.037),
    # T42 (two fingers): cuboids squeezed across their thickness
    ObjectPreset("TC", "thin cuboid", "t42", "cuboid", (0.015, 0.040), 0.080, 0.015, 0.015),
    ObjectPreset("MC", "middle cuboid", "t42", "cuboid", (0.030, 0.040), 0.080, 0.030),
    ObjectPreset("LC", "large cuboid", "t42", "cuboid", (0.045, 0.040), 0.080, 0.045),
)}

DEFAULT_OBJECT = {"model_o": "C", "t42": "MC"}


def objects_for(hand_name: str) -> list[str]:
    """Names of the presets used with a hand (in Table 1 order)."""
    return [n for n, p in OBJECTS.items() if p.hand == hand_name]


def default_object(hand_name: str) -> str:
    """The preset used when none is named: C on the Model O, MC on the T42."""
    if hand_name in DEFAULT_OBJECT:
        return DEFAULT_OBJECT[hand_name]
    raise InputError(f"hand {hand_name!r}: no object presets for this hand (presets exist for "
                     f"{', '.join(sorted(DEFAULT_OBJECT))}); name an object explicitly")


def get_object(name: str, hand_name: str | None = None) -> ObjectPreset:
    """The preset called ``name`` (case-insensitive), checked against the hand.

    Raises:
        InputError: unknown name, or an object for another hand; the message lists the
            valid names.
    """
    key = str(name).strip().upper()
    if key not in OBJECTS:
        valid = objects_for(hand_name) if hand_name in DEFAULT_OBJECT else list(OBJECTS)
        raise InputError(f"object: unknown object {name!r}; expected one of "
                         f"{', '.join(valid)}")
    preset = OBJECTS[key]
    if hand_name is not None and preset.hand != hand_name:
        valid = objects_for(hand_name)
        hint = (f"expected one of {', '.join(valid)} for {hand_name}" if valid else
                f"hand {hand_name} has no object presets")
        raise InputError(f"object: {preset.name} ({preset.title}) is a {preset.hand} object, "
                         f"not for hand {hand_name}; {hint}")
    return preset
