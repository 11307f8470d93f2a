"""The one configuration tree: every setting of a run, typed, validated and recorded.

:class:`Config` gathers the settings each layer declares: the particle filter
(``filter``, :class:`~handcli.estimation.filter.FilterSettings`), the estimate's
refinement and convergence rule (``estimation``), the twiddle policy (``twiddle``),
the controller (``control``), the written text's layout (``writing``), the tracker
(``tracking``) and the simulated world (``world``). The library's defaults and the
command line's are the same: both start from ``Config()``.

A YAML file (``--config FILE``) sets any subset, nested as the tree is::

    particles: 2000
    twiddle:
      amplitude: 0.2
      strategy: random
    filter:
      sigma_p: 0.0008

command-line flags override the file, and every log records the resolved tree in
its metadata (key ``config``, JSON) so that a log says how it was made.
``handcli config show`` prints the defaults with one line of help per field.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from handcli.control.controller import ControlSettings
from handcli.errors import InputError
from handcli.estimation.filter import FilterSettings
from handcli.estimation.session import EstimationSettings
from handcli.model.hand import HandModel
from handcli.run.policy import TwiddleSettings
from handcli.settings import from_mapping, replace_path, setting, to_mapping, validate
from handcli.sim.physics.params import PhysicsParams
from handcli.sim.world import Mismatch, NoiseModel
from handcli.yaml_io import parse_yaml, read_text

CONFIG_METADATA_KEY = "config"
"""The log metadata key under which a run's configuration is stored (JSON)."""


@dataclass(frozen=True)
class WritingSettings:
    """How the text is laid out and where the motors may go while writing."""

    height: float = setting(0.012, lo=1e-3, hi=0.2,
                            doc="letter (cap) height, m; 12 mm fits most Model O grasps "
                            "with a 1 rad window, the paper's 18 mm often does not")
    spacing: float = setting(0.006, lo=1e-4, hi=0.1,
                             doc="distance between waypoints, m (the paper: 6 mm)")
    window: float = setting(1.0, lo=0.0, hi=3.0, lo_open=True,
                            doc="half-width of the safe motor window around each finger "
                            "motor's position at the start of writing, rad")
    font: str = setting("futural", doc="Hershey font for text other than I, J, R")
    place: str = setting("auto", choices=("auto", "centre"),
                         doc="auto: shift the text to where the model predicts it reachable")
    max_regrasps: int = setting(0, lo=0, hi=100, integer=True,
                                doc="re-estimate and retry a text whose waypoints were "
                                "predicted unreachable, at most this many times")
    require_converged: bool = setting(True, doc="refuse to write on an estimate whose "
                                      "status is not converged (a fresh grasp is taken "
                                      "when regrasps remain)")


@dataclass(frozen=True)
class TrackingSettings:
    """The tracker after convergence (Sec. 4)."""

    particles: int = setting(100, lo=2, hi=1_000_000, integer=True,
                             doc="tracking particles (the paper: 100)")


@dataclass(frozen=True)
class WorldSettings:
    """The simulated world (``--sim``): its object, noise and calibration errors."""

    kind: str = setting("model", choices=("model", "physics"),
                        doc="model: the paper's motion model with a lab's calibration "
                        "errors; physics: a MuJoCo hand")
    object: str | None = setting(None, optional=True,
                                 doc="object preset (C, SC, TTP, TP, DC; TC, MC, LC); "
                                 "none: the hand's default")
    noise: NoiseModel = field(default_factory=NoiseModel)
    mismatch: Mismatch = field(default_factory=Mismatch)
    physics: PhysicsParams = field(default_factory=PhysicsParams)


@dataclass(frozen=True)
class Config:
    """Every setting of a run (module doc)."""

    particles: int | None = setting(None, lo=2, hi=2_000_000, integer=True, optional=True,
                                    doc="estimation particles; none: 10,000 on a "
                                    "three-finger hand, 1,000 on a two-finger one (the "
                                    "paper's)")
    filter: FilterSettings = field(default_factory=FilterSettings)
    estimation: EstimationSettings = field(default_factory=EstimationSettings)
    twiddle: TwiddleSettings = field(default_factory=TwiddleSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    writing: WritingSettings = field(default_factory=WritingSettings)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    world: WorldSettings = field(default_factory=WorldSettings)

    def check(self, prefix: str = "") -> None:
        """The filter's own checks (called by :func:`~handcli.settings.validate`), their
        messages naming the field's path."""
        try:
            self.filter.validate()
        except InputError as exc:
            msg = str(exc)
            head, _, rest = msg.partition(":")
            name = head.strip().lstrip("-").replace("-", "_")
            path = "particles" if name == "particles" else f"{prefix}filter.{name}"
            raise InputError(f"{path}:{rest}") from None

    def filter_for(self, hand: HandModel) -> FilterSettings:
        """The filter settings with the particle count resolved for ``hand``."""
        n = self.particles
        if n is None:
            n = 10_000 if hand.n_fingers == 3 else 1_000
        return dataclasses.replace(self.filter, n_particles=int(n))


def default_particles(hand: HandModel) -> int:
    """The paper's particle count for ``hand``: 10,000 (three fingers) or 1,000."""
    return Config().filter_for(hand).n_particles


def load_config(path: str | Path | None, flags: dict[str, Any] | None = None,
                names: dict[str, str] | None = None) -> Config:
    """The configuration of a run: the defaults, then the file, then the flags.

    Args:
        path: a YAML configuration file (module doc), or None.
        flags: dotted path -> value for each command-line flag; None values (a flag
            not given) are skipped.
        names: dotted path -> the flag that set it, so that an error about a value a
            flag gave names the flag (``--amplitude: expected ...``).
    Raises:
        InputError: a file that cannot be read, an unknown key, a value out of range
            (the message names the file and the key path).
    """
    cfg = Config()
    if path is not None:
        p = Path(path)
        data = parse_yaml(read_text(p, InputError, "configuration"), str(p), InputError)
        try:
            cfg = from_mapping(Config, data)
            validate(cfg)
        except InputError as exc:
            raise InputError(f"{p}: {exc}") from None
    given = {k: v for k, v in (flags or {}).items() if v is not None}
    for key, value in given.items():
        try:
            cfg = replace_path(cfg, key, value)
        except InputError as exc:   # a dataclass's own check (e.g. NoiseModel's)
            if names and key in names:
                raise InputError(f"{names[key]}:{str(exc).partition(':')[2]}") from None
            raise InputError(f"{key}:{str(exc).partition(':')[2]}") from None
    try:
        validate(cfg)
    except InputError as exc:
        msg = str(exc)
        head, sep, rest = msg.partition(":")
        if sep and head in given and names and head in names:
            raise InputError(f"{names[head]}:{rest}") from None
        if path is not None and sep and head not in given:
            raise InputError(f"{path}: {msg}") from None
        raise
    return cfg


def config_metadata(cfg: Config) -> dict[str, str]:
    """The log metadata entry that records ``cfg`` (JSON under :data:`CONFIG_METADATA_KEY`)."""
    return {CONFIG_METADATA_KEY: json.dumps(to_mapping(cfg), sort_keys=True)}


def config_from_metadata(metadata: dict[str, str]) -> Config | None:
    """The configuration a log recorded, or None when it recorded none."""
    text = metadata.get(CONFIG_METADATA_KEY)
    if not text:
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"log metadata {CONFIG_METADATA_KEY}: expected JSON, found an "
                         f"error at character {exc.pos}") from None
    return from_mapping(Config, data)


def describe(obj: Any = None, prefix: str = "") -> list[tuple[str, Any, str]]:
    """(dotted path, default, help) for every field of the tree (``config show``)."""
    obj = Config() if obj is None else obj
    rows: list[tuple[str, Any, str]] = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            rows.extend(describe(v, path + "."))
        else:
            rows.append((path, v, f.metadata.get("doc", "") if f.metadata else ""))
    return rows
