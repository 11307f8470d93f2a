"""Live runs: the hand and the camera of a setup opened as one backend.

:func:`open_live` opens the servo bus and the camera named by a
:class:`~handcli.devices.setup.Setup` and yields a :class:`LiveRun` around a
:class:`~handcli.devices.live.LiveBackend`. ``virtual`` for both composes the
emulated hardware: the model world (:class:`~handcli.sim.world.SimWorld`) served on a
pseudo-terminal by the XM430 emulator through :class:`~handcli.run.virtual.SimPlant`,
and a camera that renders the world's tags and detects them like a real one. This
is the one place where the simulator and the devices meet.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from handcli.devices.calibration import load_calibration
from handcli.devices.camera import VirtualCamera, open_source
from handcli.devices.dynamixel import DynamixelHand, open_port
from handcli.devices.intrinsics import Intrinsics, load_camera_in_hand, load_intrinsics
from handcli.devices.live import (
    DEFAULT_VIRTUAL_INTRINSICS,
    VIRTUAL_FALLBACK,
    LiveBackend,
    LiveTiming,
    SimulatedClock,
    prepare_motors,
    safe_stop,
)
from handcli.devices.servo_emulator import running_bus
from handcli.devices.setup import Setup, TagSpec, apply_motor_ids
from handcli.errors import InputError
from handcli.logs.writer import LogWriter
from handcli.model.se3 import inv
from handcli.run.virtual import SimPlant, sim_calibration
from handcli.sim.world import Mismatch, NoiseModel, SimWorld

Array = NDArray[np.float64]


_VIRTUAL_MISMATCH = Mismatch.idealised()
"""The virtual backend's world: the model world before its calibration errors (one
factor per hand, contacts 0.5 mm, a grasp screened to follow the twiddles). The virtual
backend has imperfections of its own (rendering, tag detection, servo dynamics), does
not use the world's camera error or motor zeros (it renders with the reported camera,
and the servo emulator moves the true motors), and cannot afford an unscreened grasp:
each refused move costs Gamma's continuation retries (up to about 100 ms) inside the
servo emulator's bus thread, where dynamixel_sdk's status timeout is about 20 ms, and
the servos then time out (a simulation artefact, not a hand's behaviour)."""

@dataclass
class VirtualScene:
    """The virtual camera's view of a SimWorld (snapshots taken under the bus lock).

    poses(t_ns) -> {pom id: tag_in_camera, palm id: tag_in_camera}; the true joint
    angles of the same instant are kept in ``c`` (2F,) and the poses in ``last``.
    """

    world: Any
    lock: Any
    pom_id: int
    palm_id: int | None
    c: Array | None = None
    last: dict[int, Array] | None = None

    def poses(self, t_ns: int) -> dict[int, Array]:

        with self.lock:
            w = self.world
            hand_in_camera = inv(w.camera_in_hand)
            out = {self.pom_id: hand_in_camera @ w.pom_in_hand}
            if self.palm_id is not None and w.palm_tag_in_hand is not None:
                out[self.palm_id] = hand_in_camera @ w.palm_tag_in_hand
            self.c = np.asarray(w.c, dtype=float).copy()
        self.last = out
        # painter's order: the renderer draws later planes on top, so the nearer tag
        # (the POM on the object) hides the palm tag behind it, as the object would
        return dict(sorted(out.items(), key=lambda kv: -float(kv[1][2, 3])))

    def truth(self) -> Array:
        if self.c is None:
            raise RuntimeError("virtual scene: no frame rendered yet")
        return self.c


@dataclass
class LiveRun:
    """What :func:`open_live` yields: the backend plus what a log should store."""

    backend: LiveBackend
    setup: Setup
    calibration_yaml: str | None
    sim_model: dict[str, Any] | None
    motors: str
    world: Any = None
    scene: VirtualScene | None = None
    port_path: str = ""

    @property
    def backend_name(self) -> str:
        return "virtual" if self.world is not None else "live"

    def metadata(self) -> dict[str, str]:
        """Run metadata for the log (str -> str)."""

        return {"backend": self.backend_name,
                "port": str(self.setup.port), "camera": str(self.setup.camera),
                "setup": str(self.setup.source), "motors": self.motors, "live": json.dumps(
                    self.setup.to_dict() | self.backend.describe())}

    def safe_stop(self, writer: Any = None) -> dict[str, str]:
        """Put the motors in the safe state now and note it in the log (best effort:
        for ``finally`` blocks, also after Ctrl-C)."""
        try:
            report = self.backend.stop()
        except Exception as exc:  # the stop itself failed: say so, keep closing
            report = {"error": f"{type(exc).__name__}: {exc}"}
            self.backend.stopped = report
        if writer is not None:
            with contextlib.suppress(Exception):
                writer.event(self.backend.clock(), "note", text="safe stop", motors=report)
        return report

    def describe_stop(self) -> str:
        """'holding: abduction, right, ...' (what the safe stop left the motors in)."""
        report = self.backend.stopped or {}
        groups: dict[str, list[str]] = {}
        for name, state in report.items():
            groups.setdefault(state, []).append(name)
        return "; ".join(f"{s}: {', '.join(n)}" for s, n in groups.items()) or "not stopped"


def live_log_writer(run: LiveRun, path: Any, hand: Any, metadata: dict[str, str] | None = None,
                    overwrite: bool = False) -> Any:
    """A LogWriter for a live run: the hand YAML, the calibration, the simulator model
    (virtual only) and the run metadata (:meth:`LiveRun.metadata` plus ``metadata``)."""


    p = Path(path)
    hand_yaml = Path(hand.source).read_text(encoding="utf-8") if hand.source else ""
    return LogWriter(p, hand_yaml=hand_yaml, metadata=run.metadata() | (metadata or {}),
                     overwrite=overwrite, calibration_yaml=run.calibration_yaml,
                     sim_model=run.sim_model)


def _tag_specs(setup: Setup, hand: Any, default_pom_size: float | None
               ) -> tuple[TagSpec, TagSpec | None, Array | None]:
    palm_in_hand = hand.palm_tag.tag_in_hand if hand.palm_tag is not None else None
    palm = setup.palm_tag
    if palm is None and hand.palm_tag is not None:
        palm = TagSpec(int(hand.palm_tag.id), float(hand.palm_tag.size))
    pom = setup.pom_tag
    if pom is None:
        if default_pom_size is None:
            raise InputError("pom_tag: expected the POM tag's id and size (setup key pom_tag "
                             "{id, size}, or --pom-tag-id and --pom-tag-size), found none")
        pom_id = 0 if palm is None or palm.id != 0 else 2
        pom = TagSpec(pom_id, default_pom_size)
    if palm is not None and palm.id == pom.id:
        raise InputError(f"palm_tag.id: expected an id other than the POM tag's ({pom.id}), "
                         f"found {palm.id}")
    return pom, palm, palm_in_hand


@contextlib.contextmanager
def open_live(setup: Setup, hand: Any, *, timing: LiveTiming | None = None, seed: int = 0,
              object_name: str | None = None, no_mismatch: bool = False,
              window: float = 0.3, camera_noise_std: float = 1.5,
              camera_blur_px: float = 0.5, camera_supersample: int = 2
              ) -> Iterator[LiveRun]:
    """Open the hand and the camera of ``setup`` and yield a :class:`LiveRun`.

    Both ``port`` and ``camera`` must be given; ``virtual`` must be used for both or
    neither (a real camera cannot see the simulated hand). On exit (normal, error or
    Ctrl-C) the motors are put in the safe state (``setup.safe_state``: holding by
    default), the port and the camera are closed and the emulator (virtual) stopped.

    Virtual only: the emulated servos and the camera run on a
    :class:`~handcli.devices.live.SimulatedClock` (one frame period per frame), so the
    run depends on the seed alone. seed, object_name, no_mismatch and window shape the
    SimWorld (as ``--sim``); camera_noise_std (grey levels), camera_blur_px and camera_supersample
    (anti-aliasing factor; 2 renders 640 x 480 in about 11 ms) the rendering.
    """

    timing = timing if timing is not None else LiveTiming()
    hand = apply_motor_ids(hand, setup)
    if setup.port is None or setup.camera is None:
        missing = "--port" if setup.port is None else "--camera"
        raise InputError(f"{missing}: expected a value for live hardware (or `virtual`; or "
                         f"the setup file key {missing[2:]}), found none")
    vport, vcam = setup.port == "virtual", setup.camera == "virtual"
    if vport != vcam:
        raise InputError(f"--port {setup.port} --camera {setup.camera}: expected both virtual "
                         "or neither (a real camera cannot see the simulated hand, and the "
                         "virtual camera renders only the simulated one)")
    cal = load_calibration(setup.calibration) if setup.calibration is not None else None
    cal_yaml = setup.calibration.read_text(encoding="utf-8") if setup.calibration else None
    cam_in_hand = load_camera_in_hand(setup.extrinsics) if setup.extrinsics else None
    intr = load_intrinsics(setup.intrinsics) if setup.intrinsics is not None else None

    with contextlib.ExitStack() as stack:
        world = plant = scene = None
        sim_model = None
        clock = None
        if vport:

            noise = NoiseModel(tag_pos_sigma=0.0, tag_rot_sigma=0.0, motor_sigma=0.0,
                               frame_rate=timing.frame_rate, settle_s=timing.settle_s,
                               dwell_s=timing.dwell_s, motion_s=min(0.2, timing.settle_s))
            world = SimWorld(hand, object_name, seed=seed, noise=noise,
                             mismatch=Mismatch.none() if no_mismatch else _VIRTUAL_MISMATCH,
                             window=window)
            if cal is None:
                cal = sim_calibration(world)
            plant = SimPlant(world, cal)
            if intr is None:
                w, h, fov = DEFAULT_VIRTUAL_INTRINSICS
                intr = Intrinsics.from_fov(w, h, fov)
            if vcam and camera_supersample < 1:
                raise InputError(f"camera supersample: expected >= 1, found "
                                 f"{camera_supersample}")
            pom, palm, palm_in_hand = _tag_specs(setup, hand, world.object.tag_size)
            clock = SimulatedClock()
            port_path = stack.enter_context(open_port("virtual", hand.motors, plant=plant,
                                                       baud=setup.baud, clock=clock.seconds))
            bus = running_bus(port_path)
            clock.follow(bus.lock, bus.emulator.tick)
            scene = VirtualScene(world, bus.lock, pom.id, None if palm is None else palm.id)
            rng = np.random.default_rng([seed, 7])
            source: Any = VirtualCamera(scene.poses, intr, {pom.id: pom.size} | (
                {palm.id: palm.size} if palm is not None else {}), rng=rng,
                blur_sigma_px=camera_blur_px, noise_std=camera_noise_std,
                supersample=camera_supersample)
            sim_model = world.sim_model() | {
                "backend": "virtual (servo emulator + SimPlant, rendered camera + detection)",
                "camera": {"K": intr.K.tolist(), "width": intr.width, "height": intr.height,
                           "noise_std_grey": camera_noise_std, "blur_sigma_px": camera_blur_px,
                           "note": "tag noise comes from rendering and detection; the "
                                   "world's tag and motor noise are not used"}}
            camera_name = "camera virtual"
        else:

            if cal is None:
                raise InputError("--calibration: expected the hand calibration file for live "
                                 "hardware (`handcli calibrate hand`; or the setup key "
                                 "calibration), found none")
            if intr is None:
                raise InputError("--intrinsics: expected the camera intrinsics file for live "
                                 "hardware (`handcli calibrate camera`; or the setup key "
                                 "intrinsics), found none")
            pom, palm, palm_in_hand = _tag_specs(setup, hand, None)
            port_path = stack.enter_context(open_port(setup.port, hand.motors))
            source = open_source(setup.camera)
            camera_name = f"camera {setup.camera}"
        stack.callback(source.close)
        dyn = DynamixelHand(port_path, hand.motors, cal, baud=setup.baud,
                            safe_state=setup.safe_state)
        stack.enter_context(dyn)
        # from here on, whatever happens, the motors end in the safe state
        stack.callback(safe_stop, dyn)
        motors = prepare_motors(dyn, hand.name)
        backend = LiveBackend(hand, dyn, source, intr, pom, palm, palm_in_hand, cam_in_hand,
                              timing, truth=None if scene is None else scene.truth,
                              clock=clock, camera_name=camera_name,
                              fallback_camera_in_hand=None if world is None else (
                                  world.camera_in_hand, VIRTUAL_FALLBACK))
        yield LiveRun(backend, setup, cal_yaml if setup.calibration else
                      _cal_text(cal), sim_model, motors, world, scene, port_path)


def _cal_text(cal: Any) -> str | None:

    if cal is None:
        return None
    return yaml.safe_dump(cal.to_dict(), sort_keys=False)


