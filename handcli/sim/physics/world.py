"""PhysicsWorld: the hand and object simulated by MuJoCo, behind the model world's interface.

The model world (:class:`~handcli.sim.world.SimWorld`) moves its "true" hand with the
estimator's own motion model Gamma. This world instead integrates rigid-body dynamics
of the hand description's links, joint springs, elastic tendons and a free object
under gravity with frictional contacts (:mod:`handcli.sim.physics.mjcf`), so every
assumption of the paper's model (rigid grasp, fixed contact points, inextensible
tendons, quasi-static energy minimum) holds only as far as the physics lets it.

Life of a world (docs/physics-world.md):

1. **Grasp.** The object is held still (a weld) where :func:`~handcli.sim.physics.mjcf.
   object_placement` puts it (plus a few mm and degrees of seeded jitter); every finger
   motor turns at ``close_speed`` until its fingertip presses the object with
   ``grip_force``; after ``hold_s`` the weld is released, gravity acts, and the world
   runs until at rest. A finger that reaches the end of its travel without touching
   raises :class:`~handcli.errors.GraspError` naming it; so does an object that slips
   out. Then the clock is set to 0 and ``u0``, ``c0`` are read.
2. **Steps.** :meth:`PhysicsWorld.step_frames` commands ``u_command + du``; the motors
   (position sources: plus N(0, motor_sigma) as in the model world) follow a smoothstep
   profile for ``motion_s``; the world then runs until at rest (every joint and the
   object slower than the rest thresholds for ``rest_hold_s``); "settled" is the later
   of that and ``settle_s`` after the command; frames continue for ``dwell_s`` after it,
   the physics running throughout. A step after which a fingertip has lost the object,
   the object has dropped by more than ``drop_distance``, or that is not at rest within
   ``max_settle_s``, is refused: the state is restored exactly (nothing moved, no time
   passed) and ``ok=False`` comes back with the reason.

Frames carry the true joint angles read from MuJoCo (``c_true``), the POM tag rigidly
on the object seen through the model world's :class:`~handcli.sim.world.NoiseModel`,
and motor readings whose currents come from the simulated tendon tension.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handcli.errors import GraspError, InputError
from handcli.frames import Frame, StepTimeline
from handcli.model import se3
from handcli.model.hand import HandModel
from handcli.sim.objects import DEFAULT_OBJECT, OBJECTS, ObjectPreset, get_object
from handcli.sim.physics.mjcf import Scene, build_scene
from handcli.sim.physics.params import PhysicsParams
from handcli.sim.world import (
    COMMAND_LATENCY_NS,
    XM430_TORQUE_PER_A,
    NoiseModel,
    SensedWorld,
    _smoothstep,
    _smoothstep_rate,
    checked_seed,
    place_scene,
)

Array = NDArray[np.float64]

CONTACT_FORCE_MIN = 0.02
"""A fingertip touches the object when their contact's normal force exceeds this, N."""
JITTER_XY = 0.002
"""Seeded placement jitter of the object, m per horizontal axis (uniform +-)."""
JITTER_YAW = math.radians(5.0)
"""Seeded placement jitter of the object about the vertical, rad (uniform +-)."""


class PhysicsWorld(SensedWorld):
    """A MuJoCo hand holding an object with a POM tag, under a camera.

    Args:
        hand: the nominal hand description (what the estimator is given; the physics
            model is built from it, so its parameters are the true ones).
        object: preset name (see :mod:`handcli.sim.objects`); must suit the hand.
        seed: the placement jitter, tag placement, camera and noise are drawn from it;
            the physics is deterministic, so the same arguments reproduce a run exactly.
        noise: sensor noise and timing (the model world's :class:`NoiseModel`).
        params: physical and numerical settings (:class:`PhysicsParams`).
        camera_in_hand: (4, 4) camera pose in the hand frame; None: the model world's
            default (0.30 m above the palm looking at the object's top).
        palm_tag: observe the palm tag when the hand description has one.
        window: accepted for the model world's signature (the twiddle window, rad);
            the physics world does not probe its grasp with it.

    Attributes (as :class:`~handcli.sim.world.SimWorld`):
        hand, true_hand (the same HandModel), object (ObjectPreset), noise, params, seed;
        c: (2F,) true joint angles now, rad; c0 at the start;
        u: (F,) true finger motor positions now, rad from the calibrated zero;
        u0: (F,) at the start (the closed grasp); u_command: (F,) last command;
        u_all, u_command_all: (n_motors,) every motor, hand.motors order;
        pom_in_hand: (4, 4) true POM tag pose now; pom_in_object: (4, 4) its fixed offset;
        camera_in_hand, palm_tag_in_hand; t_ns; rng (noise); refused;
        last_settle_s: time from the end of the motor motion to rest in the last step, s;
        settle_times_s: every accepted step's settle time, s.
    Raises:
        GraspError: the grasp cannot be closed (a finger finds no contact) or does not
            hold the object under gravity.
        HandDescriptionError: a hand feature the physics world cannot model.
    """

    def __init__(self, hand: HandModel, object: str | None = None, seed: int = 0,
                 noise: NoiseModel | None = None, params: PhysicsParams | None = None,
                 camera_in_hand: ArrayLike | None = None, palm_tag: bool = True,
                 window: float = 0.3) -> None:
        import mujoco

        self._mj = mujoco
        self.hand = hand
        self.true_hand = hand
        self.noise = noise if noise is not None else NoiseModel()
        self.params = params if params is not None else PhysicsParams()
        self.seed = checked_seed(seed)
        if not (math.isfinite(window) and window >= 0):
            raise InputError(f"window: expected a motor window >= 0 rad, found {window}")
        self.window = float(window)
        hand_key = hand.name if hand.name in DEFAULT_OBJECT else (
            "model_o" if hand.n_fingers == 3 else "t42")
        self.object: ObjectPreset = get_object(object or DEFAULT_OBJECT[hand_key], hand_key)
        obj_code = list(OBJECTS).index(self.object.name)
        # stream 0 of the model world's spawn is its mismatch: skipped, the rest kept apart
        s_place, s_scene, s_noise = np.random.SeedSequence([self.seed, obj_code, 2]).spawn(3)
        self.rng = np.random.default_rng(s_noise)
        pr = np.random.default_rng(s_place)
        jitter = np.array([*pr.uniform(-JITTER_XY, JITTER_XY, 2),
                           pr.uniform(-JITTER_YAW, JITTER_YAW)])

        self.F = hand.n_fingers
        self._finger_idx = np.array(hand.finger_columns)
        self._abduction = np.zeros(len(hand.motors))
        for k, m in enumerate(hand.motors):
            if m.kind == "abduction":
                self._abduction[k] = math.radians(hand.abduction_deg or 0.0)

        self.scene: Scene = build_scene(hand, self.object, self.params, palm_tag,
                                        jitter=jitter)
        self.model = mujoco.MjModel.from_xml_string(self.scene.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._dt_ns = round(m.opt.timestep * 1e9)
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
               for n in self.scene.joint_names]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jid])
        self._vadr = np.array([m.jnt_dofadr[j] for j in jid])
        oj = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")
        self._obj_q = int(m.jnt_qposadr[oj])
        self._obj_v = int(m.jnt_dofadr[oj])
        self._obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        self._obj_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
        self._palm_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "palm")
        self._tip_geom = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
                                   for n in self.scene.tip_names])
        self._distal_body = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                                        f"{n}_distal")
                                      for n in hand.finger_names])
        self._finger_of_geom = np.full(m.ngeom, -1)
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            for f, n in enumerate(hand.finger_names):
                if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) in (
                        f"{n}_proximal", f"{n}_distal"):
                    self._finger_of_geom[g] = f
        self._ten = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, n)
                              for n in self.scene.tendon_names])
        self._eq = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "hold_object")
        self._f6 = np.zeros(6)
        self._t_phys = 0          # physics clock, ns (the world clock t_ns follows frames)
        self._stale = True        # derived quantities lag qpos (see _sync)
        self.u = np.zeros(self.F)
        self._set_motors(self.u)

        self.close_time_s = self._close_grasp()
        self.c0 = self.c
        self.u0 = self.u.copy()
        self.u_command = self.u0.copy()
        self.object_in_hand0 = self.object_in_hand

        # --- the scene: POM tag on top of the object, camera, palm tag (as the model world)
        rng = np.random.default_rng(s_scene)
        top = self.object_in_hand0 @ np.r_[self.scene.top_in_object, 1.0]
        self.camera_in_hand, pom0 = place_scene(top[:3], rng, camera_in_hand)
        self.pom_in_object = se3.inv(self.object_in_hand0) @ pom0
        self.palm_tag_in_hand = (hand.palm_tag.tag_in_hand.copy()
                                 if palm_tag and hand.palm_tag is not None else None)
        self.t_ns = 0
        self._t_phys = 0
        self._frame_k = 0
        self.refused = 0
        self.last_settle_s = float("nan")
        self.settle_times_s: list[float] = []

    # -------------------------------------------------------------- copying

    def __deepcopy__(self, memo: dict[int, Any]) -> PhysicsWorld:
        """An independent world in the same state: the next step of the copy and of
        this world, given the same move, are the same bit for bit, and stepping one
        leaves the other as it was.

        MuJoCo's MjModel is copied too (not shared), since a step changes a model field
        (the tendon springs' rest lengths); the MjData is copied whole with
        ``mj_copyData`` (the integration state, the warm start and the derived
        quantities), so even the solver's first iterate is the same. Every other
        attribute (the noise generator, the motor positions, the clocks) is deep-copied.
        """
        mj = self._mj
        new = object.__new__(type(self))
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            if k not in ("_mj", "model", "data"):
                new.__dict__[k] = copy.deepcopy(v, memo)
        new._mj = mj
        new.model = copy.deepcopy(self.model)      # mj_copyModel: every field, as now
        new.data = mj.MjData(new.model)
        mj.mj_copyData(new.data, new.model, self.data)
        return new

    # -------------------------------------------------------------- state

    @property
    def c(self) -> Array:
        """(2F,) true joint angles now, rad, hand.joint_names order."""
        return self.data.qpos[self._qadr].copy()

    @property
    def joint_velocity(self) -> Array:
        """(2F,) joint angular velocities now, rad/s."""
        return self.data.qvel[self._vadr].copy()

    @property
    def object_in_hand(self) -> Array:
        """(4, 4) the object's body pose in the hand frame now."""
        self._sync()
        b = self._obj_body
        return se3.make_pose(self.data.xmat[b].reshape(3, 3), self.data.xpos[b])

    @property
    def pom_in_hand(self) -> Array:
        """(4, 4) true POM tag pose in the hand frame now."""
        return self.object_in_hand @ self.pom_in_object

    def distal_in_hand(self, f: int) -> Array:
        """(4, 4) pose of finger f's distal link frame (x along the link, y toward the palm
        side, as the YAML's contact coordinates) in the hand frame."""
        self._sync()
        b = self._distal_body[f]
        return se3.make_pose(self.data.xmat[b].reshape(3, 3), self.data.xpos[b])

    def tendon_length(self) -> Array:
        """(F,) tendon lengths l = r_p th_p + r_d th_d (eq. 16) as MuJoCo computes them, m."""
        self._sync()
        return self.data.ten_length[self._ten].copy()

    def tendon_stretch(self, u: Array | None = None) -> Array:
        """(F,) tendon stretch r_m u - l, m (negative: slack)."""
        u = self.u if u is None else u
        return self.hand.r_m * np.asarray(u) - self.tendon_length()

    def tendon_tension(self, u: Array | None = None) -> Array:
        """(F,) tendon tension, N: tendon_stiffness x max(stretch, 0)."""
        return self.params.tendon_stiffness * np.maximum(self.tendon_stretch(u), 0.0)

    def motor_current(self, u: Array | None = None) -> Array:
        """(F,) finger motor currents, A (closing positive): tension x r_m / torque constant."""
        return self.tendon_tension(u) * self.hand.r_m / XM430_TORQUE_PER_A

    def truth(self) -> Array:
        """(2F,) the true joint angles now, rad."""
        return self.c

    def contacts(self) -> list[dict[str, Any]]:
        """Every contact between the object and a finger or the palm now.

        Each: ``finger`` (index, or -1 for the palm), ``tip`` (a fingertip geom),
        ``pos`` (3,) in the hand frame, m, ``normal`` (3,) from the object outward
        (toward the finger), ``force`` normal force, N.
        """
        mj = self._mj
        self._sync()
        d = self.data
        out = []
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            if self._obj_geom not in (g1, g2):
                continue
            other = g2 if g1 == self._obj_geom else g1
            mj.mj_contactForce(self.model, d, i, self._f6)
            n = np.array(con.frame[:3])        # from geom1 toward geom2
            if g1 != self._obj_geom:
                n = -n
            out.append({"finger": int(self._finger_of_geom[other]) if other !=
                        self._palm_geom else -1,
                        "tip": bool(np.any(self._tip_geom == other)),
                        "pos": np.array(con.pos), "normal": n,
                        "force": float(self._f6[0])})
        return out

    def tip_forces(self) -> Array:
        """(F,) total normal force of each fingertip on the object now, N."""
        out = np.zeros(self.F)
        for con in self.contacts():
            if con["tip"]:
                out[con["finger"]] += con["force"]
        return out

    # -------------------------------------------------------------- sensors

    def _rendering_camera(self) -> Array:
        return self.camera_in_hand

    def motor_reading(self, u: Array | None = None, velocity: Array | None = None
                      ) -> tuple[Array, Array, Array]:
        """(position, velocity, current) of every motor (n_motors,) as the servos report
        them: positions quantised to 4096 ticks per turn; currents from the tendon tension."""
        u = self.u if u is None else u
        return self._reading(u, velocity, self.motor_current(u))

    def _frame(self, t: int, phase: str, vel: Array | None) -> Frame:
        pos, v, cur = self.motor_reading(self.u, vel)
        return Frame(int(t), phase, self.observe(), self.observe_palm(), self.c, pos, v, cur)

    # -------------------------------------------------------------- integration

    def _set_motors(self, u: Array) -> None:
        """Motor positions u (F,) rad: the tendon springs' rest length r_m u (dead band)."""
        self.u = np.asarray(u, dtype=float).copy()
        self.model.tendon_lengthspring[self._ten, 0] = self.hand.r_m * self.u
        self._stale = True

    def _tick(self) -> None:
        self._mj.mj_step(self.model, self.data)
        self._t_phys += self._dt_ns
        self._stale = True

    def _sync(self) -> None:
        """Bring MuJoCo's derived quantities (poses, tendon lengths, contacts and their
        forces) up to the current qpos, qvel: after mj_step they describe the state
        before its integration. mj_forward changes no state, so the trajectory is the
        same bit for bit whether or not it is called."""
        if self._stale:
            self._mj.mj_forward(self.model, self.data)
            self._stale = False

    def _at_rest(self) -> bool:
        p = self.params
        qv = self.data.qvel
        return bool(np.max(np.abs(qv[self._vadr])) < p.rest_joint_speed and
                    np.linalg.norm(qv[self._obj_v:self._obj_v + 3]) < p.rest_object_speed)

    def _run_to_rest(self, max_s: float) -> float | None:
        """Step until at rest for rest_hold_s; the time it took, s, or None after max_s."""
        hold = max(1, round(self.params.rest_hold_s * 1e9 / self._dt_ns))
        n_max = round(max_s * 1e9 / self._dt_ns)
        still = 0
        for k in range(n_max):
            self._tick()
            still = still + 1 if self._at_rest() else 0
            if still >= hold:
                return (k + 1) * self._dt_ns * 1e-9
        return None

    def _save(self) -> tuple[Array, Array, Array, int]:
        """Everything a step changes: MuJoCo's integration state, the tendon springs'
        rest lengths (model fields), the motor positions and the physics clock."""
        mj = self._mj
        spec = mj.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mj.mj_stateSize(self.model, spec))
        mj.mj_getState(self.model, self.data, state, spec)
        return state, self.model.tendon_lengthspring.copy(), self.u.copy(), self._t_phys

    def _restore(self, saved: tuple[Array, Array, Array, int]) -> None:
        mj = self._mj
        state, springs, u, t_phys = saved
        mj.mj_setState(self.model, self.data, state, mj.mjtState.mjSTATE_INTEGRATION)
        self.model.tendon_lengthspring[:] = springs
        self.u = u.copy()
        self._t_phys = t_phys
        self._stale = True

    def _grasp_problem(self, obj_start: Array) -> str:
        """Why the grasp is not holding now ('' when it is): a fingertip off the object,
        the object on the palm, or dropped by more than drop_distance."""
        forces = self.tip_forces()
        lost = [self.hand.finger_names[f] for f in range(self.F)
                if forces[f] < CONTACT_FORCE_MIN]
        if lost:
            return f"finger {', '.join(lost)} lost the object (the grasp would break)"
        if any(c["finger"] == -1 and c["force"] > CONTACT_FORCE_MIN for c in self.contacts()):
            return "the object fell onto the palm"
        g = np.asarray(self.params.gravity, dtype=float)
        down = g / max(np.linalg.norm(g), 1e-12)
        drop = float((self.object_in_hand[:3, 3] - obj_start) @ down)
        if drop > self.params.drop_distance:
            return f"the object dropped by {1000 * drop:.1f} mm (the grasp would break)"
        return ""

    # -------------------------------------------------------------- the grasp

    def _close_grasp(self) -> float:
        """Close every finger on the held object, release it, settle; returns the time, s."""
        p = self.params
        hand = self.hand
        dt = self._dt_ns * 1e-9
        self.data.eq_active[self._eq] = 1
        u = np.zeros(self.F)
        frozen = np.zeros(self.F, dtype=bool)
        peak = np.zeros(self.F)          # the largest tip force each finger reached
        # the end of travel: both joints at their upper limits
        u_end = (hand.r_p * hand.limits[0, 1] + hand.r_d * hand.limits[1, 1]) / hand.r_m
        t0 = self._t_phys
        while not frozen.all():
            u = np.where(frozen, u, u + p.close_speed * dt)
            self._set_motors(u)
            self._tick()
            forces = self.tip_forces()
            peak = np.maximum(peak, forces)
            frozen |= forces >= p.grip_force
            if np.any(~frozen & (u > u_end)):
                break
        missing = [f for f in range(self.F) if not frozen[f]]
        if missing:
            links = {c["finger"] for c in self.contacts() if not c["tip"]}

            def why(f: int) -> str:
                name = hand.finger_names[f]
                if peak[f] > CONTACT_FORCE_MIN:
                    return (f"finger {name}: its tip touched the object but slid off before "
                            f"pressing it with {p.grip_force:g} N")
                if f in links:
                    return f"finger {name}: touches the object with a link, not its tip"
                return (f"finger {name}: no fingertip contact up to the end of its travel "
                        f"(u = {u_end:.2f} rad)")

            raise GraspError(f"object {self.object.name}: the grasp does not close: "
                             + "; ".join(why(f) for f in missing))
        for _ in range(round(p.hold_s / dt)):
            self._tick()
        obj_start = self.object_in_hand[:3, 3].copy()
        self.data.eq_active[self._eq] = 0
        took = self._run_to_rest(p.max_settle_s)
        problem = self._grasp_problem(obj_start)
        if took is None and not problem:
            problem = f"not at rest {p.max_settle_s:g} s after the object was released"
        if problem:
            raise GraspError(f"object {self.object.name}: the closed grasp does not hold it "
                             f"under gravity: {problem}")
        return (self._t_phys - t0) * 1e-9

    # -------------------------------------------------------------- steps

    def _check_du(self, du: ArrayLike) -> Array:
        d = np.asarray(du, dtype=float).reshape(-1)
        if d.shape != (self.F,) or not np.all(np.isfinite(d)):
            raise InputError(f"motor move: expected {self.F} finite finger-motor increments "
                             f"(rad), found shape {d.shape}")
        return d

    def initial_frames(self, n: int | None = None) -> StepTimeline:
        """n camera frames (default: as many as a dwell) of the grasp before any command;
        the physics runs (motors still) between them."""
        if n is None:
            n = max(1, math.floor(self.noise.dwell_s * self.noise.frame_rate + 1e-9))
        p = self.noise.period_ns
        k0 = max(self._frame_k + 1, self.t_ns // p + 1, (self._t_phys - self._dt_ns) // p + 1)
        frames = []
        for k in range(k0, k0 + n):
            while self._t_phys < k * p:
                self._tick()
            frames.append(self._frame(k * p, "initial", None))
        if n > 0:
            self.t_ns = (k0 + n - 1) * p
            self._frame_k = k0 + n - 1
        return StepTimeline(True, np.zeros(self.F), self.u_command_all, self.t_ns, self.t_ns,
                            self.t_ns, frames)

    def step_frames(self, du: ArrayLike) -> StepTimeline:
        """One twiddle step with every camera frame: move, settle until at rest, dwell.

        The command ``u_command + du`` goes out 1 ms after the last frame; the motors
        reach it plus motor noise along a smoothstep over ``motion_s``; the physics runs
        until at rest; "settled" is the later of rest and ``settle_s`` after the command;
        frames continue ``dwell_s`` after it. Phases: "moving" (motors turning),
        "settling", "dwell". A refused move (module docstring) returns ``ok=False`` with
        no frames and the reason, and changes nothing but the noise generator's state and
        ``refused``.
        """
        du = self._check_du(du)
        n = self.noise
        p = self.params
        u_cmd = self.u_command + du
        target = u_cmd + self.rng.normal(0.0, 1.0, self.F) * n.motor_sigma
        u_start = self.u.copy()
        # the physics runs up to a time step past the last frame, or further after
        # set_motors (which runs to rest): the command cannot come before it
        t_cmd = max(self.t_ns + COMMAND_LATENCY_NS, self._t_phys)
        motion_ns = round(n.motion_s * 1e9)
        t_motion_end = t_cmd + motion_ns
        settle_ns = round(n.settle_s * 1e9)
        dwell_ns = round(n.dwell_s * 1e9)
        max_ns = round(p.max_settle_s * 1e9)
        hold = max(1, round(p.rest_hold_s * 1e9 / self._dt_ns))
        period = n.period_ns
        cmd_all = self._abduction.copy()
        cmd_all[self._finger_idx] = u_cmd
        saved = self._save()
        obj_start = self.object_in_hand[:3, 3].copy()

        frames: list[Frame] = []
        k = max(self._frame_k + 1, t_cmd // period + 1)
        t_rest = None
        t_settled = None
        t_last = None            # time of the last dwell frame
        still = 0
        problem = ""
        while True:
            t_next = self._t_phys + self._dt_ns
            s = (t_next - t_cmd) / motion_ns
            self._set_motors(u_start + (target - u_start) * float(_smoothstep(s)))
            self._tick()
            t = self._t_phys
            if t >= t_motion_end and t_rest is None:
                still = still + 1 if self._at_rest() else 0
                if still >= hold:
                    t_rest = t
                    t_settled = max(t_cmd + settle_ns, t_rest)
                    t_last = ((t_settled + dwell_ns) // period) * period
                elif t - t_motion_end > max_ns:
                    problem = f"not at rest {p.max_settle_s:g} s after the move"
                    break
            while k * period <= t and (t_last is None or k * period <= t_last):
                tf = k * period
                sf = (tf - t_cmd) / motion_ns
                vel = (target - u_start) * float(_smoothstep_rate(sf)) / n.motion_s
                phase = ("moving" if tf < t_motion_end else
                         "dwell" if t_settled is not None and tf > t_settled else "settling")
                frames.append(self._frame(tf, phase, vel))
                k += 1
            if t_last is not None and t >= t_last:
                break
        if not problem:
            problem = self._grasp_problem(obj_start)
        if problem:
            self._restore(saved)
            self.refused += 1
            return StepTimeline(False, du, cmd_all, t_cmd, t_cmd, t_cmd, [], problem)
        assert t_rest is not None and t_settled is not None and t_last is not None
        self.u_command = u_cmd
        self.last_settle_s = (t_rest - t_motion_end) * 1e-9
        self.settle_times_s.append(self.last_settle_s)
        if frames:
            self.t_ns = frames[-1].t_ns
            self._frame_k = frames[-1].t_ns // period
        else:
            self.t_ns = t_last
        return StepTimeline(True, du, cmd_all, t_cmd, int(t_settled), self.t_ns, frames)

    def move(self, du: ArrayLike) -> bool:
        """Apply a finger-motor increment (F,) rad as one step without keeping its frames.
        Returns False, and moves nothing, when the move is refused."""
        return self.step_frames(du).ok

    def set_motors(self, u_target: ArrayLike) -> bool:
        """Move the motors exactly to u_target (F,) rad (no noise), ramped at the motors'
        top speed (4.8 rad/s), and run until at rest (for the servo emulator's plant,
        which keeps ``t_ns`` itself; the physics clock runs ahead of it meanwhile).
        Returns False, and moves nothing, when the grasp would break."""
        u_target = np.asarray(u_target, dtype=float).reshape(self.F)
        d = u_target - self.u
        if not np.any(d):
            return True
        saved = self._save()
        obj_start = self.object_in_hand[:3, 3].copy()
        u_start = self.u.copy()
        n = max(1, math.ceil(float(np.max(np.abs(d))) / 4.8 / (self._dt_ns * 1e-9)))
        for i in range(1, n + 1):
            self._set_motors(u_start + d * (i / n))
            self._tick()
        took = self._run_to_rest(self.params.max_settle_s)
        if took is None or self._grasp_problem(obj_start):
            self._restore(saved)
            return False
        self.u_command = u_target.copy()
        return True

    # -------------------------------------------------------------- description

    def sim_model(self) -> dict[str, Any]:
        """The declared physics, noise, seed, object and the true initial state (for the
        log's ``sim_model``; an estimator must not read ``true``)."""
        return {
            "simulator": "handcli.sim.physics.PhysicsWorld",
            "seed": self.seed,
            "object": self.object.to_dict(),
            "object_mass_kg": self.scene.object_mass,
            "noise": self.noise.to_dict(),
            "physics": self.params.to_dict(),
            "palm_tag": self.palm_tag_in_hand is not None,
            "grasp_close_s": self.close_time_s,
            "true": {
                "c0": self.c0.tolist(),
                "u0": self.u0.tolist(),
                "object_in_hand0": self.object_in_hand0.tolist(),
                "pom_in_object": self.pom_in_object.tolist(),
                "camera_in_hand": self.camera_in_hand.tolist(),
            },
        }
