"""The simulated world: a true hand-object system the estimator never sees inside.

A :class:`SimWorld` holds

- the nominal hand description (``hand``) and the TRUE hand (``true_hand``): the same
  geometry with pulley radii and spring constants (per finger) and contact points
  perturbed by a declared :class:`Mismatch`;
- the true configuration ``c`` of a fingertip grasp of one of the paper's objects
  (:mod:`handcli.sim.objects`), sampled with the true hand as a lab grasps (no test of
  the moves to come);
- the absolute finger motor positions ``u`` consistent with eq. 16 of the true hand,
  ``u = (r_p th_p + r_d th_d) / r_m`` (from the true zero: tendon just taut, fingers
  straight); the world reports them from the lab's calibrated zeros, off by a fixed
  error per motor (``motor_zero_error``);
- an AprilTag at the point of manipulation (POM) on top of the object, rigidly
  attached to the grasp frame (eq. 5), so that it moves by eq. 8 with the true
  parameters; optionally a second tag fixed on the palm;
- a camera above the hand (``camera_in_hand_true``, OpenCV frame: z forward, x right,
  y down) that sees both tags with the noise of a :class:`NoiseModel`; the world
  reports ``camera_in_hand``, the lab's calibration of it, off by the mismatch's
  camera error.

Physics is the motion model Gamma (eq. 7) of the true hand. A move adds motor noise
(the motor reaches the commanded position plus N(0, motor_sigma)); a move that Gamma
cannot follow (the grasp would break: singular, out of the joint limits, a jump to
another branch) is refused and nothing moves.

Time runs on a free-running camera clock: frame k at ``k * round(1e9 / frame_rate)``
ns. :meth:`SimWorld.step_frames` returns the whole timeline of one twiddle step
(:class:`StepTimeline`): the command a millisecond after the last frame, the hand
moving for ``motion_s`` along the Gamma path (smoothstep motor profile), the
"settled" instant ``settle_s`` after the command, and every camera frame until
``dwell_s`` after it. A live backend produces the same structure from real devices
(``c_true`` None).
"""

from __future__ import annotations

import math
import threading
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handcli.errors import InputError
from handcli.frames import Frame, StepTimeline
from handcli.model import se3
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.grasps import sample_grasps
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.pom import propagate_pom
from handcli.settings import setting, validate
from handcli.sim.objects import DEFAULT_OBJECT, OBJECTS, ObjectPreset, get_object

Array = NDArray[np.float64]

TICKS_PER_TURN = 4096
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_TURN
COMMAND_LATENCY_NS = 1_000_000
"""The command goes out this long after the last frame of the previous step (1 ms)."""
XM430_TORQUE_PER_A = 4.1 / 2.3
"""XM430-W350 torque constant, N m per A (stall torque 4.1 N m at 2.3 A, 12 V)."""


# --------------------------------------------------------------------------- models


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise and timing of the simulated world (defaults in docs/simulator.md).

    tag_pos_sigma: per-frame tag position noise, m, isotropic (each axis N(0, s^2)).
    tag_rot_sigma: per-frame tag rotation noise, rad: the observed rotation is
        ``R_true @ exp([w]x)`` with ``w ~ N(0, s^2 I_3)`` (a random rotation vector in
        the tag frame; the geodesic error angle |w| has mean 1.596 s).
    motor_sigma: the motor reaches the commanded position plus N(0, s^2), rad.
        motor_state reports the true reached position quantised to 4096 ticks/turn.
    dropout: probability that a frame has no tag (each tag independently).
    frame_rate: camera frames per second, Hz.
    settle_s: time from a command to the "settled" event, s.
    motion_s: the hand moves during the first motion_s of settle_s, s.
    dwell_s: frames recorded after "settled" before the next command, s
        (30 Hz x 0.3 s = 9 usable frames per step).
    """

    tag_pos_sigma: float = setting(0.0005, lo=0.0, hi=0.05,
                                   doc="per-frame tag position noise, m (isotropic)")
    tag_rot_sigma: float = setting(0.01, lo=0.0, hi=0.5,
                                   doc="per-frame tag rotation noise, rad")
    motor_sigma: float = setting(0.002, lo=0.0, hi=0.2,
                                 doc="motor position noise: reached = commanded + N(0, s^2), "
                                 "rad")
    dropout: float = setting(0.0, lo=0.0, hi=0.99,
                             doc="probability that a frame misses a tag")
    frame_rate: float = setting(30.0, lo=0.5, hi=1000.0, doc="camera frames per second, Hz")
    settle_s: float = setting(0.3, lo=1e-3, hi=10.0,
                              doc="time from a command to the settled event, s")
    dwell_s: float = setting(0.3, lo=0.0, hi=10.0,
                             doc="frames recorded after settled, s")
    motion_s: float = setting(0.2, lo=1e-3, hi=10.0,
                              doc="the hand moves during the first motion_s of settle_s, s")

    def __post_init__(self) -> None:
        validate(self, "noise ")  # the ranges above (finite, physically sensible)
        if not (math.isfinite(self.motion_s) and 0 < self.motion_s <= self.settle_s):
            raise InputError(f"noise motion_s: expected a time in (0, settle_s = "
                             f"{self.settle_s}] s, found {self.motion_s}")

    @property
    def period_ns(self) -> int:
        """Camera frame period, ns."""
        return round(1e9 / self.frame_rate)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class Mismatch:
    """How the TRUE world differs from what the estimator is told, drawn from the seed:
    the hand's parameters (the description is never exact) and a lab's calibration
    errors (defaults and their reasons in docs/simulator.md).

    pulley_rel: each of r_m, r_p, r_d multiplied by 1 + N(0, pulley_rel^2).
    spring_rel: each of k_p, k_d multiplied by 1 + N(0, spring_rel^2).
    per_finger: draw those factors for every finger (the true hand's r_m ... k_d are
        (F,) arrays); False: one factor per parameter for the whole hand.
    contact_sigma: every contact_st coordinate (F, 2) plus N(0, contact_sigma^2), m.
    motor_zero_sigma: each finger motor's calibrated zero is off by N(0, s^2), rad, a
        fixed error: the motor positions the world reports (``motor_state``, ``u0``,
        ``u_command``) are the true ones plus it.
    camera_pos_error: the camera-to-hand transform the world reports
        (``camera_in_hand``, what the lab's calibration gave) has the camera this far
        (m) from the true one, in a random direction;
    camera_rot_error_deg: and turned by this angle (degrees) about a random axis through
        the camera's centre. The tags are rendered with the true transform.
    screen_grasp: pick, of ``grasp_candidates`` sampled grasps, the first that survives
        probe moves over the twiddle window (the estimator-friendly world of before);
        False: the first grasp sampled, as a lab grasps an object.

    Factors are clipped to [0.5, 1.5] so that a large relative sigma cannot make a
    parameter non-positive. :meth:`none` is the exact world (the description and the
    calibration exact, the grasp screened); :meth:`idealised` the one before the
    calibration errors.
    """

    pulley_rel: float = setting(0.02, lo=0.0, hi=1.0,
                                doc="relative std of each pulley radius (r_m, r_p, r_d)")
    spring_rel: float = setting(0.10, lo=0.0, hi=1.0,
                                doc="relative std of each spring constant (k_p, k_d)")
    per_finger: bool = setting(True, doc="draw the pulley and spring factors for every "
                               "finger (false: one factor for the whole hand)")
    contact_sigma: float = setting(0.003, lo=0.0, hi=0.05,
                                   doc="std of each contact point coordinate, m")
    motor_zero_sigma: float = setting(0.02, lo=0.0, hi=1.0,
                                      doc="std of each finger motor's zero error (the "
                                      "reported positions are offset by it), rad")
    camera_pos_error: float = setting(0.001, lo=0.0, hi=0.1,
                                      doc="distance of the reported camera_in_hand from "
                                      "the true one (random direction), m")
    camera_rot_error_deg: float = setting(0.5, lo=0.0, hi=45.0,
                                          doc="rotation of the reported camera_in_hand "
                                          "from the true one (random axis), degrees")
    screen_grasp: bool = setting(False, doc="keep only a grasp that survives probe moves "
                                 "over the twiddle window (false: the first grasp "
                                 "sampled, as a lab grasps)")

    def __post_init__(self) -> None:
        for name in ("pulley_rel", "spring_rel", "contact_sigma", "motor_zero_sigma",
                     "camera_pos_error", "camera_rot_error_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                           and v >= 0):
                raise InputError(f"mismatch {name}: expected a finite value >= 0, found {v}")
        for name in ("per_finger", "screen_grasp"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"mismatch {name}: expected true or false, found "
                                 f"{getattr(self, name)!r}")

    @classmethod
    def none(cls) -> Mismatch:
        """The exact world: the true hand is the nominal hand, the motor zeros and the
        camera-to-hand transform are exact, and the grasp is screened to follow the
        twiddles (the exact-model world of before, to the bit: what tests of the
        estimator under its own model run on)."""
        return cls(0.0, 0.0, contact_sigma=0.0, motor_zero_sigma=0.0, camera_pos_error=0.0,
                   camera_rot_error_deg=0.0, screen_grasp=True)

    @classmethod
    def idealised(cls) -> Mismatch:
        """The model world before the calibration errors: one factor per hand (pulleys
        2 %, springs 10 %), contacts 0.5 mm, exact motor zeros and camera, and a grasp
        screened to survive the twiddles (it reproduces that world's runs exactly)."""
        return cls(0.02, 0.10, per_finger=False, contact_sigma=0.0005, motor_zero_sigma=0.0,
                   camera_pos_error=0.0, camera_rot_error_deg=0.0, screen_grasp=True)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def apply(self, hand: HandModel, rng: np.random.Generator) -> HandModel:
        """The true hand: ``hand`` with its parameters perturbed.

        Draws, in this order, the pulley factors (3, or (F, 3) per finger), the spring
        factors (2, or (F, 2)) and the contact offsets (F, 2), all standard normals
        scaled by the sigmas (so a sigma of 0 leaves the parameter exactly as given).
        Per finger, r_m ... k_d of the result are (F,) arrays (a parameter whose factors
        are all equal, e.g. with a sigma of 0, stays a number).
        """

        F = hand.n_fingers
        shape = (F,) if self.per_finger else ()

        def factor(rel: float, n: int) -> Array:
            return np.clip(1.0 + rng.normal(0.0, 1.0, (*shape, n)) * rel, 0.5, 1.5)

        fp = factor(self.pulley_rel, 3)
        fk = factor(self.spring_rel, 2)
        dst = rng.normal(0.0, 1.0, hand.contact_st.shape) * self.contact_sigma
        if not self.per_finger:
            return hand.replace(r_m=hand.r_m * fp[0], r_p=hand.r_p * fp[1],
                                r_d=hand.r_d * fp[2], k_p=hand.k_p * fk[0],
                                k_d=hand.k_d * fk[1], contact_st=hand.contact_st + dst)

        def per_finger(value: float, f: Array) -> float | Array:
            # a parameter every finger has the same of (a sigma of 0) stays one number,
            # so that the exact hand is the description itself (and Gamma's fast path)
            return value * f[0] if np.all(f == f[0]) else value * f

        return hand.replace(r_m=per_finger(hand.r_m, fp[:, 0]),
                            r_p=per_finger(hand.r_p, fp[:, 1]),
                            r_d=per_finger(hand.r_d, fp[:, 2]),
                            k_p=per_finger(hand.k_p, fk[:, 0]),
                            k_d=per_finger(hand.k_d, fk[:, 1]),
                            contact_st=hand.contact_st + dst)

    def calibration(self, n_fingers: int, rng: np.random.Generator) -> tuple[Array, Array]:
        """The lab's calibration errors: the finger motors' zero errors (F,), rad, and
        the camera pose error (4, 4) in the camera frame (reported = true @ error).

        Draws F normals (zeros), then a direction (3 normals) and an axis (3 normals)."""
        zero = rng.normal(0.0, 1.0, n_fingers) * self.motor_zero_sigma
        d = rng.normal(0.0, 1.0, 3)
        a = rng.normal(0.0, 1.0, 3)
        t = d / np.linalg.norm(d) * self.camera_pos_error
        w = a / np.linalg.norm(a) * math.radians(self.camera_rot_error_deg)
        return zero, se3.make_pose(se3.matrix_from_rotvec(w), t)


# --------------------------------------------------------------------------- timeline


# --------------------------------------------------------------------------- helpers


def _gamma(hand: HandModel, c_prev: Array, du: Array) -> tuple[Array, NDArray[np.bool_]]:
    """Gamma (eq. 7) for the world's few configurations, on one numba thread.

    The compiled kernel runs particles in parallel; for one configuration its thread
    pool costs about 20 ms a call on a busy 2-core machine against 0.06 ms on one
    thread, so the simulator asks for one thread (and restores the setting). Outside
    the main thread it uses the numpy reference path.
    """

    if threading.current_thread() is not threading.main_thread():
        # e.g. SimPlant in the servo emulator's bus thread: numba's workqueue threading
        # layer must not launch parallel kernels from two threads at once
        return gamma(hand, c_prev, du, compiled=False)
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a declared dependency
        return gamma(hand, c_prev, du)
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        return gamma(hand, c_prev, du)
    finally:
        numba.set_num_threads(before)


def _smoothstep(s: Array) -> Array:
    """Motor position profile on [0, 1] with zero velocity at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _smoothstep_rate(s: Array) -> Array:
    """d smoothstep / ds."""
    s = np.asarray(s, dtype=float)
    return np.where((s > 0) & (s < 1), 6.0 * s * (1.0 - s), 0.0)


def _frame_from_z(z: Array, roll: float) -> Array:
    """A rotation (3, 3) whose third column is unit ``z``, rolled by ``roll`` about it."""
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return R @ se3.matrix_from_rotvec(np.array([0.0, 0.0, roll]))


def _cone_direction(axis: Array, max_angle: float, rng: np.random.Generator) -> Array:
    """A unit vector uniform on the spherical cap of half-angle max_angle about axis."""
    cos_t = rng.uniform(math.cos(max_angle), 1.0)
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    az = rng.uniform(0.0, 2.0 * math.pi)
    R = _frame_from_z(axis, 0.0)
    return R @ np.array([sin_t * math.cos(az), sin_t * math.sin(az), cos_t])


def default_camera_in_hand(target_in_hand: Array, rng: np.random.Generator,
                           height: float = 0.30, max_tilt_deg: float = 5.0) -> Array:
    """A camera ``height`` m above the palm looking down at ``target_in_hand`` (3,).

    OpenCV camera frame (z forward, x right, y down), image x roughly along hand x; the
    optical axis is tilted off the target by up to ``max_tilt_deg`` (uniform on the cap),
    the camera offset sideways by up to 1 cm and rolled by up to 5 degrees.
    """
    pos = np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), height])
    look = target_in_hand - pos
    look /= np.linalg.norm(look)
    z = _cone_direction(look, math.radians(max_tilt_deg), rng)
    # x right along hand +x, y = z x x (down in the image ~ hand -y)
    x = np.array([1.0, 0.0, 0.0]) - z * z[0]
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    R = R @ se3.matrix_from_rotvec(np.array([0.0, 0.0, rng.uniform(-1, 1) * math.radians(5)]))
    return se3.make_pose(R, pos)


def checked_seed(seed: int) -> int:
    """A world's seed as an int; an InputError naming it unless it is >= 0."""
    if int(seed) < 0:
        raise InputError(f"seed: expected an integer >= 0, found {seed}")
    return int(seed)


def place_scene(top_in_hand: Array, rng: np.random.Generator,
                camera_in_hand: ArrayLike | None = None) -> tuple[Array, Array]:
    """The camera and the POM tag of a world's scene, drawn from ``rng``.

    The tag (POM) sits within 3 mm of ``top_in_hand`` (3,), the top of the grasped
    object, m; its normal within 25 degrees of the direction to the camera, rolled
    uniformly. ``camera_in_hand``: the camera's pose (4, 4), or None for
    :func:`default_camera_in_hand` over the top. Returns (camera_in_hand, pom_in_hand),
    both (4, 4) in the hand frame.
    """
    tag_pos = top_in_hand + rng.uniform(-0.003, 0.003, 3)
    if camera_in_hand is None:
        camera = default_camera_in_hand(top_in_hand, rng)
    else:
        camera = np.asarray(camera_in_hand, dtype=float)
        if camera.shape != (4, 4) or not np.all(np.isfinite(camera)):
            raise InputError(f"camera_in_hand: expected a finite 4x4 pose, found shape "
                             f"{camera.shape}")
        camera = camera.copy()
    to_cam = camera[:3, 3] - tag_pos
    z = _cone_direction(to_cam / np.linalg.norm(to_cam), math.radians(25.0), rng)
    return camera, se3.make_pose(_frame_from_z(z, rng.uniform(0, 2 * math.pi)), tag_pos)


def _noisy_pose(T: Array, pos_sigma: float, rot_sigma: float, rng: np.random.Generator
                ) -> Array:
    """T (4, 4) with isotropic position noise and a random rotation vector in its frame."""
    out = T.copy()
    out[:3, 3] = T[:3, 3] + rng.normal(0.0, 1.0, 3) * pos_sigma
    w = rng.normal(0.0, 1.0, 3) * rot_sigma
    out[:3, :3] = T[:3, :3] @ se3.matrix_from_rotvec(w)
    return out


# --------------------------------------------------------------------------- the world


class SensedWorld:
    """What the model world and the physics world share: the readings of a true state.

    A subclass sets ``hand``, ``noise``, ``rng``, the finger motors' true ``u`` (F,) and
    ``u_command`` (F,), ``pom_in_hand``, ``palm_tag_in_hand``, ``_abduction``
    (n_motors,) and ``_finger_idx``, and names in :meth:`_rendering_camera` the
    camera-to-hand transform the tags are rendered with (the true one).
    """

    def _rendering_camera(self) -> Array:
        raise NotImplementedError

    @property
    def u_all(self) -> Array:
        """(n_motors,) TRUE positions of every motor, hand.motors order, rad (the
        reported ones are :meth:`motor_reading`'s)."""
        out = self._abduction.copy()
        out[self._finger_idx] = self.u
        return out

    @property
    def u_command_all(self) -> Array:
        """(n_motors,) last commanded positions of every motor, rad (reported frame)."""
        out = self._abduction.copy()
        out[self._finger_idx] = self.u_command
        return out

    @property
    def motor_names(self) -> list[str]:
        return self.hand.motor_names

    @property
    def has_truth(self) -> bool:
        return True

    def tag_in_camera_true(self) -> Array:
        """(4, 4) noiseless POM tag pose in the camera frame (the true camera)."""
        return se3.inv(self._rendering_camera()) @ self.pom_in_hand

    def observe(self) -> Array | None:
        """(4, 4) noisy POM tag pose in the camera frame, or None on a dropout."""
        return self._observe(self.pom_in_hand)

    def observe_palm(self) -> Array | None:
        """(4, 4) noisy palm tag pose in the camera frame; None on a dropout or no palm tag."""
        if self.palm_tag_in_hand is None:
            return None
        return self._observe(self.palm_tag_in_hand)

    def _observe(self, tag_in_hand: Array) -> Array | None:
        n = self.noise
        if n.dropout > 0 and self.rng.random() < n.dropout:
            return None
        return _noisy_pose(se3.inv(self._rendering_camera()) @ tag_in_hand, n.tag_pos_sigma,
                           n.tag_rot_sigma, self.rng)

    def _reading(self, u_reported: ArrayLike, velocity: Array | None, current: Array
                 ) -> tuple[Array, Array, Array]:
        """(position, velocity, current) of every motor (n_motors,) from the finger motors'
        reported positions, velocities and currents (F,): positions quantised to 4096
        ticks per turn, the abduction at its fixed position."""
        pos = self._abduction.copy()
        pos[self._finger_idx] = u_reported
        pos = np.round(pos / RAD_PER_TICK) * RAD_PER_TICK
        vel = np.zeros(len(pos))
        if velocity is not None:
            vel[self._finger_idx] = velocity
        cur = np.zeros(len(pos))
        cur[self._finger_idx] = current
        return pos, vel, cur


class SimWorld(SensedWorld):
    """A simulated hand holding an object with a POM tag, under a camera.

    Args:
        hand: the nominal hand description (what the estimator is given).
        object: preset name (see :mod:`handcli.sim.objects`); must suit the hand.
        seed: everything random (mismatch, grasp, tag placement, camera, noise) is drawn
            from it; the same arguments reproduce a run exactly.
        noise: sensor noise and timing.
        mismatch: how the true hand and the lab's calibration differ from what the
            estimator is told (:class:`Mismatch`).
        camera_in_hand: (4, 4) TRUE camera pose in the hand frame; None for the default
            (0.30 m above the palm looking at the object, seed-dependent small tilt). The
            world reports it with the mismatch's camera error.
        palm_tag: observe the palm tag when the hand description has one.
        window: with ``mismatch.screen_grasp`` only: half-width (rad) of the motor window
            the grasp must tolerate: of up to ``grasp_candidates`` sampled grasps, the
            first for which Gamma follows direct moves to 24 random points and the 2F axis
            extremes of [u0 - window, u0 + window] is kept (else the one that followed
            most of them). Without it the first grasp sampled is kept, with no test of
            what the twiddles will ask of it (as a lab grasps an object).
        grasp: (2F,) force the true initial configuration (rad) instead of sampling one.
        grasp_candidates: grasps sampled for the screening above.

    Attributes:
        hand, true_hand, object (ObjectPreset), noise, mismatch, seed;
        c: (2F,) true configuration, rad;
        u: (F,) TRUE finger motor positions from the true zero, rad (eq. 16 of
            true_hand); u0_true: (F,) those of the initial grasp;
        motor_zero_error: (F,) the calibrated zeros' error, rad: every position the world
            reports (motor readings, u0, u_command) is the true one plus it;
        u0: (F,) reported motor positions of the initial grasp (u0_true +
            motor_zero_error); u_command: (F,) last commanded positions, reported frame
            (u0 at the start);
        u_all: (n_motors,) TRUE position of every motor in hand.motors order (abduction =
            its fixed angle; for :class:`~handcli.run.virtual.SimPlant`);
        pom_in_hand: (4, 4) true POM tag pose; pom_in_grasp: (4, 4) its fixed offset;
        camera_in_hand: (4, 4) REPORTED camera pose (the lab's calibration, what the
            estimator is given); camera_in_hand_true: (4, 4) the one the tags are seen
            with; camera_error: (4, 4) reported = true @ camera_error;
        palm_tag_in_hand: (4, 4) or None;
        t_ns: simulated clock, ns (starts at 0); rng: the noise generator;
        refused: moves refused so far.
    """

    def __init__(self, hand: HandModel, object: str | None = None, seed: int = 0,
                 noise: NoiseModel | None = None, mismatch: Mismatch | None = None,
                 camera_in_hand: ArrayLike | None = None, palm_tag: bool = True,
                 window: float = 0.3, grasp: ArrayLike | None = None,
                 grasp_candidates: int = 16) -> None:

        self.hand = hand
        self.noise = noise if noise is not None else NoiseModel()
        self.mismatch = mismatch if mismatch is not None else Mismatch()
        self.seed = checked_seed(seed)
        hand_key = hand.name if hand.name in DEFAULT_OBJECT else (
            "model_o" if hand.n_fingers == 3 else "t42")
        self.object: ObjectPreset = get_object(object or DEFAULT_OBJECT[hand_key], hand_key)
        if not (math.isfinite(window) and window >= 0):
            raise InputError(f"window: expected a motor window >= 0 rad, found {window}")
        self.window = float(window)

        # the object is part of the seed: the same seed gives different grasps per object
        obj_code = list(OBJECTS).index(self.object.name)
        ss = np.random.SeedSequence([self.seed, obj_code])
        s_mismatch, s_grasp, s_scene, s_noise = ss.spawn(4)
        (s_calibration,) = ss.spawn(1)    # a fifth stream: the four above are unchanged
        self.rng = np.random.default_rng(s_noise)
        self.true_hand = self.mismatch.apply(hand, np.random.default_rng(s_mismatch))
        self.motor_zero_error, self.camera_error = self.mismatch.calibration(
            hand.n_fingers, np.random.default_rng(s_calibration))
        th = self.true_hand
        F = hand.n_fingers
        self._finger_idx = np.array(hand.finger_columns)
        self._abduction = np.zeros(len(hand.motors))
        for k, m in enumerate(hand.motors):
            if m.kind == "abduction":
                self._abduction[k] = math.radians(hand.abduction_deg or 0.0)

        # --- the grasp (true hand)
        g_rng = np.random.default_rng(s_grasp)
        if grasp is not None:
            c0 = np.asarray(grasp, dtype=float).reshape(-1)
            if c0.shape != (hand.d_c,) or not np.all(np.isfinite(c0)):
                raise InputError(f"grasp: expected {hand.d_c} finite joint angles (rad), "
                                 f"found shape {c0.shape}")
            self.grasp_probe_failures = -1
        else:
            screen = self.mismatch.screen_grasp
            try:
                # a lab's grasp: plausible contacts for the object (spacing, above the
                # palm, not colinear), with no test of the moves to come
                cands = sample_grasps(th, g_rng, grasp_candidates if screen else 1,
                                      width=self.object.grasp_width,
                                      **({} if screen else {"test_move": 0.0}))
            except ValueError as exc:
                raise InputError(f"object {self.object.name}: no grasp found for hand "
                                 f"{hand.name}: {exc}") from None
            if screen:
                c0, self.grasp_probe_failures = self._pick_grasp(cands, g_rng)
            else:
                c0, self.grasp_probe_failures = cands[0].copy(), -1
        self.c0 = c0.copy()
        self.c = c0.copy()
        self.u0_true = th.tendon_motor(self.c)
        self.u0 = self.u0_true + self.motor_zero_error
        self.u = self.u0_true.copy()
        self.u_command = self.u0.copy()

        # --- the scene: POM tag on top of the object, camera, palm tag
        rng = np.random.default_rng(s_scene)
        G0 = self._grasp_frame(self.c)
        top = G0[:3, 3] + np.array([0.0, 0.0, 0.5 * self.object.height])
        self.camera_in_hand_true, self.pom_in_hand = place_scene(top, rng, camera_in_hand)
        # what the lab's extrinsic calibration gave (exactly the true pose when the
        # mismatch declares no camera error)
        self.camera_in_hand = self.camera_in_hand_true @ self.camera_error \
            if np.any(self.camera_error != np.eye(4)) else self.camera_in_hand_true.copy()
        self.pom_in_grasp = se3.inv(G0) @ self.pom_in_hand
        self.palm_tag_in_hand = (hand.palm_tag.tag_in_hand.copy()
                                 if palm_tag and hand.palm_tag is not None else None)
        self.t_ns = 0
        self._frame_k = 0
        self.refused = 0
        self.F = F

    # -------------------------------------------------------------- construction helpers

    def _grasp_frame(self, c: Array) -> Array:
        return grasp_frames_of(self.true_hand, np.asarray(c, dtype=float)[None])[0]

    def _pick_grasp(self, cands: Array, rng: np.random.Generator) -> tuple[Array, int]:
        """First candidate (2F,) whose probe moves all succeed, else the best; and its
        number of failed probes."""
        th = self.true_hand
        F = th.n_fingers
        w = self.window
        probes = np.concatenate([np.eye(F) * w, -np.eye(F) * w,
                                 rng.uniform(-w, w, (24, F))]) if w > 0 else np.zeros((1, F))
        best, best_fail = cands[0], None
        for c in cands:
            _, failed = _gamma(th, np.repeat(c[None], len(probes), 0), probes)
            n = int(failed.sum())
            if best_fail is None or n < best_fail:
                best, best_fail = c, n
            if n == 0:
                break
        return best.copy(), int(best_fail or 0)

    # -------------------------------------------------------------- state and sensors

    def truth(self) -> Array:
        """(2F,) the true joint angles now, rad."""
        return self.c.copy()

    def _rendering_camera(self) -> Array:
        return self.camera_in_hand_true

    def tendon_tension(self, c: ArrayLike | None = None) -> Array:
        """(F,) tendon tension, N, that balances the true springs in the least-squares sense:
        T = (k_p th_p r_p + k_d th_d r_d) / (r_p^2 + r_d^2) (springs taken as N m/rad).

        A load model for motor currents only (contact forces are not modelled).
        """
        th = self.true_hand
        c = self.c if c is None else np.asarray(c, dtype=float)
        return (th.k_p * c[..., 0::2] * th.r_p + th.k_d * c[..., 1::2] * th.r_d) / (
            th.r_p**2 + th.r_d**2)

    def motor_current(self, c: ArrayLike | None = None) -> Array:
        """(F,) finger motor currents, A (closing positive): tension x r_m / torque constant."""
        return self.tendon_tension(c) * self.true_hand.r_m / XM430_TORQUE_PER_A

    def motor_reading(self, u: Array | None = None, velocity: Array | None = None,
                      c: Array | None = None) -> tuple[Array, Array, Array]:
        """(position, velocity, current) of every motor (n_motors,) as the servos report them:
        positions from the calibrated zeros (the true ``u`` (F,) plus motor_zero_error),
        quantised to 4096 ticks per turn."""
        u = self.u if u is None else u
        return self._reading(np.asarray(u) + self.motor_zero_error, velocity,
                             self.motor_current(c))

    # -------------------------------------------------------------- motion

    def _check_du(self, du: ArrayLike) -> Array:
        d = np.asarray(du, dtype=float).reshape(-1)
        if d.shape != (self.F,) or not np.all(np.isfinite(d)):
            raise InputError(f"motor move: expected {self.F} finite finger-motor increments "
                             f"(rad), found shape {d.shape}")
        return d

    def _path(self, du_true: Array, fractions: Array) -> tuple[Array | None, str]:
        """Configurations (len(fractions), 2F) along the Gamma path of du_true (true hand)
        at increasing motor fractions in (0, 1]; None if Gamma fails anywhere."""
        out = np.empty((len(fractions), self.hand.d_c))
        c = self.c[None].copy()
        prev = 0.0
        for j, s in enumerate(fractions):
            if s > prev:
                c, failed = _gamma(self.true_hand, c, du_true * (s - prev))
                if failed[0]:
                    return None, (f"Gamma failed at {100 * s:.0f}% of the move (the grasp "
                                  "would break)")
                prev = s
            out[j] = c[0]
        return out, ""

    def move(self, du: ArrayLike) -> bool:
        """Apply a finger-motor increment (F,) rad at once (no frames; clock + settle_s).

        The command becomes ``u_command + du``; the motors reach it plus motor noise; the
        configuration follows the true hand's Gamma (in substeps). Returns False, and
        moves nothing, when Gamma fails (the grasp would break).
        """
        du = self._check_du(du)
        # commands are in the reported frame: the true target is off by the zero error
        target = self.u_command + du - self.motor_zero_error + \
            self.rng.normal(0.0, 1.0, self.F) * self.noise.motor_sigma
        path, _ = self._path(target - self.u, np.array([0.25, 0.5, 0.75, 1.0]))
        if path is None:
            self.refused += 1
            return False
        self._commit(path[-1], target, self.u_command + du)
        self.t_ns += round(self.noise.settle_s * 1e9)
        return True

    def set_motors(self, u_target: ArrayLike) -> bool:
        """Move the TRUE motors exactly to u_target (F,) (no noise; for :class:`SimPlant`,
        whose calibration maps raw angles to true positions). Returns False, and moves
        nothing, when Gamma fails."""
        u_target = np.asarray(u_target, dtype=float).reshape(self.F)
        d = u_target - self.u
        if not np.any(d):
            return True
        c, failed = _gamma(self.true_hand, self.c[None], d)
        if failed[0]:
            return False
        self._commit(c[0], u_target, u_target + self.motor_zero_error)
        return True

    def _commit(self, c_new: Array, u_new: Array, u_cmd: Array) -> None:
        G_prev = self._grasp_frame(self.c)
        G_new = self._grasp_frame(c_new)
        self.pom_in_hand = propagate_pom(G_prev[None], G_new[None], self.pom_in_hand)[0]  # eq. 8
        self.c = np.asarray(c_new, dtype=float).copy()
        self.u = np.asarray(u_new, dtype=float).copy()
        self.u_command = np.asarray(u_cmd, dtype=float).copy()

    # -------------------------------------------------------------- timelines

    def _frame(self, t: int, phase: str, u: Array, vel: Array | None) -> Frame:
        pos, v, cur = self.motor_reading(u, vel, self.c)
        return Frame(t, phase, self.observe(), self.observe_palm(), self.c.copy(), pos, v,
                        cur)

    def initial_frames(self, n: int | None = None) -> StepTimeline:
        """n camera frames (default: as many as a dwell) of the grasp before any command."""
        if n is None:
            n = max(1, math.floor(self.noise.dwell_s * self.noise.frame_rate + 1e-9))
        p = self.noise.period_ns
        k0 = max(self._frame_k + 1, self.t_ns // p + 1)
        times = [k * p for k in range(k0, k0 + n)]
        frames = [self._frame(t, "initial", self.u, None) for t in times]
        if times:
            self.t_ns = times[-1]
            self._frame_k = k0 + n - 1
        return StepTimeline(True, np.zeros(self.F), self.u_command_all, self.t_ns, self.t_ns,
                            self.t_ns, frames)

    def step_frames(self, du: ArrayLike) -> StepTimeline:
        """One twiddle step with every camera frame: move, settle, dwell.

        The command ``u_command + du`` goes out 1 ms after the last frame; the motors
        follow a smoothstep profile to it (plus motor noise) over ``motion_s``, the
        configuration follows the true Gamma path; "settled" comes ``settle_s`` after the
        command; frames continue ``dwell_s`` after that. A refused move (Gamma fails on
        the way) returns ``ok=False`` with no frames and changes nothing but the noise
        generator's state and ``refused``.
        """
        du = self._check_du(du)
        n = self.noise
        u_cmd = self.u_command + du
        # the command is in the reported frame; the true target is off by the zero error
        target = u_cmd - self.motor_zero_error + self.rng.normal(0.0, 1.0, self.F) * \
            n.motor_sigma
        u_start = self.u.copy()
        du_true = target - u_start
        t_cmd = self.t_ns + COMMAND_LATENCY_NS
        t_settled = t_cmd + round(n.settle_s * 1e9)
        t_end_limit = t_settled + round(n.dwell_s * 1e9)
        cmd_all = self._abduction.copy()
        cmd_all[self._finger_idx] = u_cmd
        p = n.period_ns
        k0 = max(self._frame_k + 1, t_cmd // p + 1)
        times = np.arange(k0, t_end_limit // p + 1, dtype=np.int64) * p
        s = (times - t_cmd) / (n.motion_s * 1e9)
        frac = _smoothstep(s)
        moving = frac < 1.0
        fr = np.unique(np.concatenate([frac[moving & (frac > 0)], [1.0]]))
        path, reason = self._path(du_true, fr)
        if path is None:
            self.refused += 1
            return StepTimeline(False, du, cmd_all, t_cmd, t_settled, t_cmd, [], reason)
        c_start = self.c.copy()
        pom_start = self.pom_in_hand.copy()
        G_start = self._grasp_frame(c_start)
        frames = []
        for t, f, si in zip(times.tolist(), frac, s, strict=True):
            j = int(np.searchsorted(fr, f)) if f > 0 else -1
            c_t = c_start if j < 0 else path[j]
            # eq. 8 from the start of the step (the same rigid motion as chaining)
            self.pom_in_hand = propagate_pom(G_start[None], self._grasp_frame(c_t)[None],
                                             pom_start)[0]
            self.c = c_t.copy()
            u_t = u_start + du_true * f
            vel = du_true * _smoothstep_rate(si) / n.motion_s
            phase = "dwell" if t > t_settled else ("moving" if f < 1.0 else "settling")
            frames.append(self._frame(int(t), phase, u_t, vel))
        self._commit(path[-1], target, u_cmd)
        self.pom_in_hand = propagate_pom(G_start[None], self._grasp_frame(self.c)[None],
                                         pom_start)[0]
        self.t_ns = int(times[-1]) if len(times) else t_end_limit
        if len(times):
            self._frame_k = int(times[-1] // p)
        return StepTimeline(True, du, cmd_all, t_cmd, t_settled, self.t_ns, frames)

    # -------------------------------------------------------------- description

    def sim_model(self) -> dict[str, Any]:
        """The declared noise and mismatch model, seed, object, what the world reported
        (``reported``: the calibration the lab had) and the true parameters (``true``:
        for evaluation; the estimator must not read it). Per-finger parameters are
        lists (F,)."""
        th = self.true_hand

        def value(v: Any) -> Any:
            return np.asarray(v, dtype=float).tolist()

        cam_err = self.camera_error
        return {
            "simulator": "handcli.sim.world.SimWorld",
            "seed": self.seed,
            "object": self.object.to_dict(),
            "noise": self.noise.to_dict(),
            "mismatch": self.mismatch.to_dict(),
            "window_probe_rad": self.window,
            "grasp_probe_failures": self.grasp_probe_failures,
            "palm_tag": self.palm_tag_in_hand is not None,
            "reported": {
                "u0": self.u0.tolist(),
                "camera_in_hand": self.camera_in_hand.tolist(),
            },
            "true": {
                "r_m": value(th.r_m), "r_p": value(th.r_p), "r_d": value(th.r_d),
                "k_p": value(th.k_p), "k_d": value(th.k_d),
                "contact_st": th.contact_st.tolist(),
                "c0": self.c0.tolist(),
                "u0": self.u0_true.tolist(),
                "motor_zero_error": self.motor_zero_error.tolist(),
                "pom_in_grasp": self.pom_in_grasp.tolist(),
                "camera_in_hand": self.camera_in_hand_true.tolist(),
                "camera_error": {   # reported = true @ error (in the camera frame)
                    "position_m": float(np.linalg.norm(cam_err[:3, 3])),
                    "rotation_deg": math.degrees(float(se3.geodesic_angle(
                        np.eye(3)[None], cam_err[None, :3, :3])[0])),
                    "error_in_camera": cam_err.tolist()},
            },
        }
