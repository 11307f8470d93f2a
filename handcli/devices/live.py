"""Live twiddle backend: a Dynamixel hand and a camera with AprilTag detection.

:class:`LiveBackend` implements :class:`~handcli.run.backend.Backend`, so that
``record_twiddle`` (``handcli twiddle``), ``estimate_online`` (``handcli estimate``)
and the tracker run on hardware exactly as on the simulator and record the same log.

One step (:meth:`LiveBackend.step_frames`):

1. the command ``u_command + du`` (absolute finger-motor positions, rad from the
   calibrated zero) is checked against the calibrated safe range; outside it the step
   is refused (``ok=False``) and nothing is sent;
2. the finger motors get it by one sync write (the abduction motor keeps holding);
3. camera frames are read one after another (a real camera paces itself; the virtual
   camera runs on simulated time, below), each followed by a sync read of every motor,
   until ``settle_s + dwell_s`` after the command; every frame's POM and palm tags are
   detected (pupil-apriltags + IPPE_SQUARE) with the calibrated intrinsics. Frames up
   to ``settle_s`` are "moving" (a motor still turning or more than two ticks from
   its command) or "settling"; later ones are "dwell" (the usable frames).

Times are wall-clock ns since the epoch (monotonic clock plus a fixed offset, so they
never jump), taken when a frame arrives. The virtual hardware runs on a
:class:`SimulatedClock` instead: it starts at the wall clock and advances by exactly one
frame period per frame, the emulated servos move by that time, and nothing sleeps. So
the number of frames per step, the motors' positions at each frame and hence the whole
run are those of the seed, on a loaded machine as on a quiet one, and a virtual run
takes only the time its computation takes.

The camera-to-hand transform comes from an extrinsics file (``calibrate extrinsics``)
or, without one, from the palm tag: at start-up ``register_frames`` frames are read
and ``camera_in_hand = palm_in_hand @ inv(mean palm_in_camera)`` (SE(3) mean).

``--port virtual --camera virtual`` (:func:`open_live`): a
:class:`~handcli.sim.world.SimWorld` is the truth; the XM430 emulator serves it on a
pseudo-terminal through :class:`~handcli.run.virtual.SimPlant`, so every command and
reading goes through ``dynamixel_sdk`` packets; a
:class:`~handcli.devices.camera.VirtualCamera` renders the world's POM and palm tags
at their true poses (blur and pixel noise), and the real detector measures them. The
world's own tag and motor noise are not used (rendering + detection and the servo's
4096-tick quantisation are the noise); frames carry the true joint angles.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handcli.devices.servo_emulator import CURRENT_UNIT_A, MODE_CURRENT_BASED_POSITION
from handcli.devices.setup import TagSpec
from handcli.devices.tags import default_detector
from handcli.errors import DeviceError, InputError
from handcli.frames import Frame, StepTimeline
from handcli.model.se3 import average_poses, geodesic_angle, inv

Array = NDArray[np.float64]

RAD_PER_TICK = 2.0 * math.pi / 4096
MOVING_SPEED_RAD_S = 0.05
"""A motor turning faster than this is "moving"."""
VIRTUAL_FALLBACK = "simulator (exact: the palm tag was hidden behind the object)"
"""camera_source of a virtual run whose palm tag the POM tag hides from the camera."""
DEFAULT_VIRTUAL_INTRINSICS = (640, 480, 60.0)
"""Virtual camera without an intrinsics file: 640 x 480, 60 degrees horizontal field."""


@dataclass(frozen=True)
class LiveTiming:
    """Timing of live steps.

    frame_rate: the virtual camera's rate, Hz (a real camera runs at its own rate).
    settle_s: command to the "settled" event, s. dwell_s: frames after it, s.
    register_frames: frames read at start-up to register the camera on the palm tag
        (and to check that the POM tag is in view).
    """

    frame_rate: float = 30.0
    settle_s: float = 0.3
    dwell_s: float = 0.3
    register_frames: int = 15

    def __post_init__(self) -> None:
        if not (math.isfinite(self.frame_rate) and 0.5 <= self.frame_rate <= 1000):
            raise InputError(f"frame rate: expected 0.5..1000 Hz, found {self.frame_rate}")
        if not (math.isfinite(self.settle_s) and self.settle_s > 0):
            raise InputError(f"settle: expected a time > 0 s, found {self.settle_s}")
        if not (math.isfinite(self.dwell_s) and self.dwell_s >= 0):
            raise InputError(f"dwell: expected a time >= 0 s, found {self.dwell_s}")
        if self.register_frames < 1:
            raise InputError(f"register frames: expected at least 1, found "
                             f"{self.register_frames}")

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.frame_rate)


class SimulatedClock:
    """Simulated time of the virtual hardware: ns since the epoch, starting at the wall
    clock (``start_ns``, default now) and moved only by :meth:`advance`.

    Calling it gives the time in ns (the backend's clock); :meth:`seconds` gives the
    time since the start in s (the servo emulator's clock: differences of exact
    multiples of the frame period, so the emulated motors advance by the same sub-steps
    whatever the start). With :meth:`follow`, every advance also moves the emulated
    hardware to the new time at once.
    """

    def __init__(self, start_ns: int | None = None) -> None:
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.t_ns = self.start_ns
        self._follower: tuple[Any, Callable[[], None]] | None = None

    def follow(self, lock: Any, move: Callable[[], None]) -> None:
        """On every :meth:`advance`, set the new time and call ``move()`` (the servo
        emulator's tick) under ``lock`` (its bus lock), in the advancing thread: so the
        emulator's own thread never sees the new time before the hardware has been
        moved to it, and every move is computed in one thread (numpy's results may
        differ in the last bit between threads)."""
        self._follower = (lock, move)

    def __call__(self) -> int:
        return self.t_ns

    def seconds(self) -> float:
        """Simulated time since the start, s."""
        return (self.t_ns - self.start_ns) * 1e-9

    def advance(self, dt_ns: int) -> None:
        """Move the time on by ``dt_ns`` >= 0 ns."""
        if dt_ns < 0:
            raise ValueError(f"simulated clock: expected a step >= 0 ns, found {dt_ns}")
        if self._follower is None:
            self.t_ns += int(dt_ns)
            return
        lock, move = self._follower
        with lock:
            self.t_ns += int(dt_ns)
            move()


def epoch_clock() -> Callable[[], int]:
    """A clock of wall-clock ns since the epoch that never jumps (monotonic + offset)."""
    offset = time.time_ns() - time.monotonic_ns()
    return lambda: time.monotonic_ns() + offset


def camera_in_hand_from_palm(palm_in_hand: Array, palm_in_camera: Array) -> Array:
    """camera_in_hand (4, 4) from a palm tag pose in the hand (4, 4) and its views
    (K, 4, 4) in the camera: ``palm_in_hand @ inv(mean palm_in_camera)``."""

    views = np.asarray(palm_in_camera, dtype=float).reshape(-1, 4, 4)
    return np.asarray(palm_in_hand, dtype=float) @ inv(average_poses(views))


class LiveBackend:
    """A :class:`~handcli.run.backend.Backend` on a Dynamixel hand and a camera.

    Args:
        hand: the nominal HandModel (motors, fingers, joint names).
        dyn: an open :class:`~handcli.devices.dynamixel.DynamixelHand` with a calibration,
            motors in ``hand.motors`` order, torque on (see :func:`prepare_motors`).
        source: a FrameSource (``read() -> (t_ns, gray) | None``).
        intrinsics: the camera's Intrinsics (image size must match the frames).
        pom_tag: id and size of the POM tag. palm_tag: id and size of the palm tag
            (None: not detected).
        palm_in_hand: (4, 4) palm tag pose in the hand frame (None: unknown).
        camera_in_hand: (4, 4) from an extrinsics file; None: registered on the palm
            tag at construction.
        timing: :class:`LiveTiming`. detector: a TagDetector (default: the shared one).
        truth: for the virtual world, returns the (2F,) true joint angles at the last
            rendered frame; None on hardware.
        clock: ns clock (default :func:`epoch_clock`). A :class:`SimulatedClock` (the
            virtual camera's) is advanced by one frame period before every frame but
            the first, in place of waiting for a camera (a real camera blocks in
            read()).
        camera_name: for messages.
        fallback_camera_in_hand: (pose (4, 4), description) used when there is no
            extrinsics file and the palm tag is not seen (the virtual world's exact
            transform); None: that is an error.

    Attributes (Backend): hand, u0 (F,), u_command (F,), camera_in_hand (4, 4),
    has_truth; plus u_range (F, 2) the calibrated safe range of the finger motors, rad,
    u_all0 (n_motors,) every motor at start, camera_source ("extrinsics" | "palm tag" |
    the fallback's description).
    """

    def __init__(self, hand: Any, dyn: Any, source: Any, intrinsics: Any, pom_tag: TagSpec,
                 palm_tag: TagSpec | None = None, palm_in_hand: Array | None = None,
                 camera_in_hand: Array | None = None, timing: LiveTiming | None = None,
                 detector: Any = None, truth: Callable[[], Array] | None = None,
                 clock: Callable[[], int] | None = None,
                 camera_name: str = "camera",
                 fallback_camera_in_hand: tuple[Array, str] | None = None) -> None:

        self.hand = hand
        self.dyn = dyn
        self.source = source
        self.intrinsics = intrinsics
        self.pom_tag = pom_tag
        self.palm_tag = palm_tag
        self.timing = timing if timing is not None else LiveTiming()
        self.detector = detector if detector is not None else default_detector()
        self._truth = truth
        self.clock = clock if clock is not None else epoch_clock()
        self.camera_name = camera_name
        self._sizes = {pom_tag.id: pom_tag.size}
        if palm_tag is not None:
            self._sizes[palm_tag.id] = palm_tag.size
        names = list(hand.motor_names)
        if list(dyn.motor_names) != names:
            raise InputError(f"live hand: expected the motors {names} of hand {hand.name}, "
                             f"found {list(dyn.motor_names)}")
        self._fi = np.array([names.index(m) for m in hand.finger_motor])
        cal = dyn.calibration
        if cal is None:
            raise InputError("live hand: no calibration (run `handcli calibrate hand` and "
                             "give --calibration)")
        self.u_range = np.array([[cal.motors[m].min_rad, cal.motors[m].max_rad]
                                 for m in hand.finger_motor])
        self._last_frame_ns: int | None = None
        self._last_ids: list[int] = []
        self.frames_read = 0
        self.stopped: dict[str, str] | None = None

        u, _v, _c = dyn.read()
        self.u_all0 = np.asarray(u, dtype=float)
        self._cmd_all = self.u_all0.copy()
        self.u0 = self.u_all0[self._fi].copy()
        self.u_command = self.u0.copy()
        lo, hi = self.u_range[:, 0], self.u_range[:, 1]
        tol = RAD_PER_TICK
        out = (self.u0 < lo - tol) | (self.u0 > hi + tol)
        if out.any():
            k = int(np.flatnonzero(out)[0])
            src = f" ({cal.source})" if cal.source else ""
            raise InputError(f"live hand: motor {hand.finger_motor[k]!r} is at "
                             f"{self.u0[k]:.4f} rad, outside its calibrated safe range "
                             f"[{lo[k]:.4f}, {hi[k]:.4f}] rad{src}; move it back first "
                             "(`handcli motors home`)")
        # within one tick of an edge (a motor holding its zero reads up to half a tick
        # off it): the start is that edge, so every consumer's window contains it
        self.u0 = np.clip(self.u0, lo, hi)
        self.u_command = self.u0.copy()
        self.u_all0[self._fi] = self.u0
        self._cmd_all = self.u_all0.copy()

        # camera registration (and a check that the POM tag is in view)
        self.camera_source = "extrinsics"
        self.registration_spread_rad = 0.0
        palms, seen = [], set()
        pom_seen = 0
        for _ in range(self.timing.register_frames):
            f = self._capture("initial")
            seen.update(self._last_ids)
            pom_seen += f.tag_in_camera is not None
            if f.palm_in_camera is not None:
                palms.append(f.palm_in_camera)
        if camera_in_hand is None:
            if palm_tag is None or palm_in_hand is None:
                raise InputError("camera_in_hand: expected an extrinsics file (`handcli "
                                 "calibrate extrinsics`) or a palm tag in the hand "
                                 f"description, found neither for hand {hand.name}")
            if not palms and fallback_camera_in_hand is not None:
                camera_in_hand, self.camera_source = fallback_camera_in_hand
            elif not palms:
                raise InputError(f"palm tag id {palm_tag.id}: expected it in view of "
                                 f"{camera_name} to register the camera (no extrinsics "
                                 f"file), found it in none of {self.timing.register_frames} "
                                 f"frames (tags seen: {sorted(seen) or 'none'})")

            if palms:
                views = np.array(palms)
                self.camera_in_hand = camera_in_hand_from_palm(palm_in_hand, views)
                mean = np.asarray(palm_in_hand) @ np.linalg.inv(self.camera_in_hand)
                self.registration_spread_rad = float(np.max(geodesic_angle(
                    views[:, :3, :3], np.broadcast_to(mean[:3, :3], views[:, :3, :3].shape))))
                self.camera_source = "palm tag"
        if self.camera_source != "palm tag":
            self.camera_in_hand = np.asarray(camera_in_hand, dtype=float).reshape(4, 4)
        self.registration_views = len(palms)
        if pom_seen == 0:
            raise InputError(f"POM tag id {pom_tag.id}: expected it in view of {camera_name}, "
                             f"found it in none of {self.timing.register_frames} frames "
                             f"(tags seen: {sorted(seen) or 'none'})")

    # -------------------------------------------------------------- Backend

    @property
    def has_truth(self) -> bool:
        return self._truth is not None

    @property
    def u_command_all(self) -> Array:
        """(n_motors,) last commanded positions, hand.motors order (abduction: its start)."""
        out = self._cmd_all.copy()
        out[self._fi] = self.u_command
        return out

    def initial_frames(self, n: int | None = None) -> StepTimeline:
        """n frames (default: one dwell's worth at the frame rate) before any command."""
        t = self.timing
        if n is None:
            n = max(1, math.floor(t.dwell_s * t.frame_rate + 1e-9))
        frames = [self._capture("initial") for _ in range(max(1, int(n)))]
        t_end = frames[-1].t_ns
        return StepTimeline(True, np.zeros(len(self._fi)), self.u_command_all, t_end, t_end,
                            t_end, frames)

    def step_frames(self, du: ArrayLike) -> StepTimeline:
        """Command ``u_command + du`` (F,) rad and record frames until settle + dwell.

        Refused (``ok=False``, nothing sent, no frames) when the command leaves the
        calibrated safe range.
        """
        d = np.asarray(du, dtype=float).reshape(-1)
        F = len(self._fi)
        if d.shape != (F,) or not np.all(np.isfinite(d)):
            raise InputError(f"motor move: expected {F} finite finger-motor increments (rad), "
                             f"found shape {d.shape}")
        target = self.u_command + d
        lo, hi = self.u_range[:, 0], self.u_range[:, 1]
        cmd_all = self.u_command_all
        cmd_all[self._fi] = target
        out = (target < lo) | (target > hi)
        if out.any():
            k = int(np.flatnonzero(out)[0])
            t = self.clock()
            return StepTimeline(False, d, cmd_all, t, t, t, [], (
                f"refused: motor {self.hand.finger_motor[k]!r} {target[k]:.4f} rad is outside "
                f"its calibrated safe range [{lo[k]:.4f}, {hi[k]:.4f}] rad; nothing was sent"))
        t_cmd = self.clock()
        self.dyn.command(dict(zip(self.hand.finger_motor, target.tolist(), strict=True)))
        if isinstance(self.clock, SimulatedClock):
            # a sync write has no reply: the emulator answers a read only after every
            # earlier packet, so this one makes the goal take effect at t_cmd, before
            # the next frame moves the simulated time on
            self.dyn.read()
        self.u_command = target.copy()
        tm = self.timing
        t_settled = t_cmd + round(tm.settle_s * 1e9)
        t_end = t_settled + round(tm.dwell_s * 1e9)
        frames: list[Frame] = []
        while True:
            f = self._capture("moving")
            if f.t_ns > t_settled:
                f.phase = "dwell"
            else:
                u_f = f.motor_position[self._fi]
                moving = (np.max(np.abs(f.motor_velocity)) > MOVING_SPEED_RAD_S or
                          np.max(np.abs(u_f - target)) > 2 * RAD_PER_TICK)
                f.phase = "moving" if moving else "settling"
            frames.append(f)
            if f.t_ns >= t_end:
                break
        return StepTimeline(True, d, cmd_all, t_cmd, t_settled, frames[-1].t_ns, frames)

    # -------------------------------------------------------------- frames

    def _capture(self, phase: str) -> Frame:
        """One frame: wait for the camera (or move the simulated time on by one frame
        period), detect tags, read every motor."""
        if isinstance(self.clock, SimulatedClock) and self._last_frame_ns is not None:
            self.clock.advance(self.timing.period_ns)
        got = self.source.read()
        t = self.clock()
        if got is None:
            raise DeviceError(f"{self.camera_name}: no more frames (the video or image "
                              "folder ended, or the camera stopped)")
        _t_src, gray = got
        truth = self._truth() if self._truth is not None else None
        if gray.shape != (self.intrinsics.height, self.intrinsics.width):
            raise InputError(f"{self.camera_name}: frames are {gray.shape[1]}x{gray.shape[0]} "
                             f"px, expected {self.intrinsics.width}x{self.intrinsics.height} "
                             "(the intrinsics' image size)")
        dets = self.detector.detect(gray, self.intrinsics, self._sizes)
        self._last_ids = [d.id for d in dets]
        pom = next((d.tag_in_camera for d in dets if d.id == self.pom_tag.id), None)
        palm = None
        if self.palm_tag is not None:
            palm = next((d.tag_in_camera for d in dets if d.id == self.palm_tag.id), None)
        if pom is not None and not np.all(np.isfinite(pom)):
            pom = None
        if palm is not None and not np.all(np.isfinite(palm)):
            palm = None
        u, v, c = self.dyn.read()
        self._last_frame_ns = t
        self.frames_read += 1
        return Frame(int(t), phase, pom, palm, None if truth is None else
                        np.asarray(truth, dtype=float).copy(), np.asarray(u, dtype=float),
                        np.asarray(v, dtype=float), np.asarray(c, dtype=float))

    # -------------------------------------------------------------- safety

    def stop(self) -> dict[str, str]:
        """Safe state now (motors holding by default); returns motor -> state."""
        self.stopped = self.dyn.stop()
        return self.stopped

    def describe(self) -> dict[str, Any]:
        """What the run used (for logs and --json)."""
        return {"camera_in_hand_source": self.camera_source,
                "registration_views": self.registration_views,
                "registration_spread_rad": self.registration_spread_rad,
                "pom_tag": self.pom_tag.to_dict(),
                "palm_tag": None if self.palm_tag is None else self.palm_tag.to_dict(),
                "u_range_rad": self.u_range.tolist(),
                "u0_rad": self.u0.tolist(),
                "image_size": [self.intrinsics.width, self.intrinsics.height]}


# --------------------------------------------------------------------------- set-up


def prepare_motors(dyn: Any, hand_name: str | None = None) -> str:
    """Current-based position mode with the Current Limit and Goal Current at the
    driver's cap (0.4 x stall, written at the start of every live run), then torque on
    holding the present positions for the motors whose torque was off. Returns what
    was done.

    Torque is never dropped under a held grasp: a motor already in current-based
    position mode with the cap in EEPROM only gets its Goal Current (RAM) rewritten,
    with torque on; a motor that holds a load in another mode (or with another
    Current Limit) cannot be reconfigured without torque off, so nothing is changed
    and :class:`~handcli.devices.dynamixel.GraspHeldError` (exit 4) says how to release
    the grasp. A motor already holding keeps its goal (and its grip).
    """

    before = dyn.read_states()
    limit = dyn.set_current_based_position_mode(hand_name=hand_name)
    dyn.torque(True, only_off=True)
    kept = [s.name for s in before if s.torque_on]
    ram = set(dyn.goal_current_only)
    changed = [s.name for s in before if s.name not in ram and (
        s.mode != MODE_CURRENT_BASED_POSITION
        or abs(s.current_limit_A - limit) > 0.5 * CURRENT_UNIT_A)]
    text = f"current-based position mode, current limit {limit:.3f} A"
    if changed:
        text += f" (reconfigured: {', '.join(changed)})"
    if ram:
        text += (f" (holding a grasp under a higher Current Limit: capped by Goal Current "
                 f"only: {', '.join(sorted(ram))})")
    if kept:
        text += f"; already holding, kept: {', '.join(kept)}"
    return text + "; holding"


def safe_stop(dyn: Any) -> None:
    with contextlib.suppress(Exception):
        dyn.stop()


__all__ = [
    "LiveBackend",
    "LiveTiming",
    "SimulatedClock",
    "camera_in_hand_from_palm",
    "epoch_clock",
    "prepare_motors",
    "safe_stop",
]
