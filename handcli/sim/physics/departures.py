"""How far the physics departs from the paper's model, step by step.

The model assumes (Sec. 5): each finger touches the object at a fixed point of its
fingertip (the YAML contact), the contacts keep their distances (eq. 6), the tendon
is inextensible (eq. 18), the hand settles at the spring-energy minimum (eq. 7, 15),
and the POM moves with the grasp frame of the contacts (eq. 8-9). For one step of a
:class:`~handcli.sim.physics.world.PhysicsWorld` this measures, per finger or per step:

- ``roll_mm``: how far the real contact moved over the fingertip's surface (the
  contact's displacement in the distal link frame);
- ``slide_mm``: the slip between fingertip and object at the contact: the contact's
  displacement over the fingertip minus its displacement over the object, both in the
  hand frame (zero for pure rolling, the whole displacement for pure sliding);
- ``contact_offset_mm``: distance of the real contact (after the step) from the YAML
  contact point (s, t) in the distal frame;
- ``stretch_fraction``: change of tendon stretch as a fraction of the tendon the motor
  moved, |d(r_m u - l)| / |r_m du| (norms over the fingers);
- ``gamma_miss_rad``: largest |Gamma(c_prev, du) - c_new| over the joints (Gamma of the
  nominal hand from the true previous joints with the commanded du, eq. 7);
- ``gamma_stretch_miss_rad``: the same with du replaced by the tendon actually taken
  up, dl / r_m (what is left once the tendon stretch is known: contacts and statics);
- ``lambda_miss_mm``, ``lambda_miss_rad``: Lambda (eq. 9) from the TRUE joints before
  and after against the true tag motion (position, m -> mm; rotation, rad);
- ``prediction_miss_mm``: Lambda of Gamma's joints against the true tag (the whole
  model's prediction error for the step);
- ``tag_move_mm``: how far the tag moved.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handcli.frames import StepTimeline
from handcli.model import se3
from handcli.model.grasp_frame import grasp_frames_of_numpy
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.pom import propagate_pom
from handcli.sim.physics.world import PhysicsWorld

Array = NDArray[np.float64]


def lambda_numpy(hand: HandModel, c_prev: Array, c_new: Array, pom_prev_in_hand: Array
                 ) -> Array:
    """Lambda (eq. 9) for single configurations (2F,) by the numpy grasp frames (the same
    maths as :func:`~handcli.model.pom.lambda_pom`, without compiling its kernel): (4, 4)."""
    G = grasp_frames_of_numpy(hand, np.stack([c_prev, c_new]))
    return propagate_pom(G[:1], G[1:], pom_prev_in_hand)[0]


@dataclass(frozen=True)
class ContactState:
    """Each finger's contact with the object now (NaN for a finger without one).

    on_finger: (F, 3) contact point on the fingertip surface in the distal link frame, m.
    on_object: (F, 3) the same point in the object's body frame, m.
    distal_rot: (F, 3, 3) distal link orientations in the hand frame.
    object_rot: (3, 3) object orientation in the hand frame.
    force: (F,) total normal force of the fingertip, N.
    """

    on_finger: Array
    on_object: Array
    distal_rot: Array
    object_rot: Array
    force: Array


def _onto_tip(world: PhysicsWorld, p_distal: Array) -> Array:
    """Project a point (3,) of the distal frame onto the fingertip's surface (sphere or
    capsule of the scene's radius about the segment z in [-w, w] at the tip centre)."""
    sc = world.scene
    w = sc.tip_half_width
    z = float(np.clip(p_distal[2], -w, w))
    centre = np.array([0.0, 0.0, z])
    q = p_distal - centre
    return centre + sc.tip_radius * q / max(float(np.linalg.norm(q)), 1e-12)


def contact_state(world: PhysicsWorld) -> ContactState:
    """The force-weighted mean fingertip contact of every finger, on both surfaces."""
    F = world.F
    on_f = np.full((F, 3), np.nan)
    on_o = np.full((F, 3), np.nan)
    force = np.zeros(F)
    acc = np.zeros((F, 3))
    for con in world.contacts():
        if con["tip"] and con["force"] > 0:
            acc[con["finger"]] += con["force"] * con["pos"]
            force[con["finger"]] += con["force"]
    T_obj = world.object_in_hand
    rots = np.empty((F, 3, 3))
    tc = world.scene.tip_centre
    for f in range(F):
        T_d = world.distal_in_hand(f)
        rots[f] = T_d[:3, :3]
        if force[f] <= 0:
            continue
        p_hand = acc[f] / force[f]
        p_d = se3.inv(T_d) @ np.r_[p_hand, 1.0]
        # in the tip's own frame (centre at the round's centre), then back
        off = np.array([tc[f, 0], tc[f, 1], 0.0])
        p_surf = _onto_tip(world, p_d[:3] - off) + off
        on_f[f] = p_surf
        p_h = T_d @ np.r_[p_surf, 1.0]
        on_o[f] = (se3.inv(T_obj) @ p_h)[:3]
    return ContactState(on_f, on_o, rots, T_obj[:3, :3].copy(), force)


@dataclass(frozen=True)
class StepDeparture:
    """One step's departures from the model (module docstring); per-finger ones (F,)."""

    ok: bool
    roll_mm: Array
    slide_mm: Array
    contact_offset_mm: Array
    stretch_fraction: float
    gamma_miss_rad: float
    gamma_failed: bool
    gamma_stretch_miss_rad: float
    lambda_miss_mm: float
    lambda_miss_rad: float
    prediction_miss_mm: float
    tag_move_mm: float
    joint_move_rad: float
    settle_s: float

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


def step_taking_up(world: PhysicsWorld, du: ArrayLike) -> tuple[StepTimeline, Array]:
    """Run ``world.step_frames(du)`` and return its timeline and the tendon's take-up
    (F,): the tendon the finger took up over the motor's share, dl / (r_m du) (1 for the
    paper's inextensible tendon, eq. 18; what ``HandModel.transmission`` models).

    Args:
        du: (F,) commanded finger-motor increment, rad (no zeros).
    """
    du = np.asarray(du, dtype=float)
    l0 = world.tendon_length()
    tl = world.step_frames(du)
    return tl, (world.tendon_length() - l0) / (np.asarray(world.hand.r_m) * du)


def measure_step(world: PhysicsWorld, du: ArrayLike) -> tuple[StepTimeline, StepDeparture | None]:
    """Run ``world.step_frames(du)`` and measure its departures (None when refused).

    Args:
        du: (F,) commanded finger-motor increment, rad.
    """
    hand = world.hand
    du = np.asarray(du, dtype=float)
    c_prev = world.c
    pom_prev = world.pom_in_hand
    u_prev = world.u.copy()
    stretch_prev = world.tendon_stretch()
    len_prev = world.tendon_length()
    cs_prev = contact_state(world)
    tl = world.step_frames(du)
    if not tl.ok:
        return tl, None
    c_new = world.c
    pom_new = world.pom_in_hand
    cs_new = contact_state(world)
    # contact motion over the two surfaces (hand-frame vectors at the new poses)
    d_f = cs_new.on_finger - cs_prev.on_finger
    roll = np.linalg.norm(d_f, axis=1)
    d_f_hand = np.einsum("fij,fj->fi", cs_new.distal_rot, d_f)
    d_o_hand = (cs_new.on_object - cs_prev.on_object) @ cs_new.object_rot.T
    slide = np.linalg.norm(d_f_hand - d_o_hand, axis=1)
    yaml_pt = np.c_[hand.contact_st, np.zeros(hand.n_fingers)]
    offset = np.linalg.norm(cs_new.on_finger - yaml_pt, axis=1)
    # tendon
    moved = hand.r_m * (world.u - u_prev)
    d_stretch = world.tendon_stretch() - stretch_prev
    stretch_frac = float(np.linalg.norm(d_stretch) / max(np.linalg.norm(moved), 1e-15))
    # Gamma (eq. 7) from the true joints, commanded du; and with the tendon taken up
    c_g, failed = gamma(hand, c_prev[None], du[None], compiled=False)
    du_taken = (world.tendon_length() - len_prev) / hand.r_m
    c_gs, _ = gamma(hand, c_prev[None], du_taken[None], compiled=False)
    # Lambda (eq. 9) with the true joints, and with Gamma's
    lam = lambda_numpy(hand, c_prev, c_new, pom_prev)
    pred = lambda_numpy(hand, c_prev, c_g[0], pom_prev)
    dep = StepDeparture(
        ok=True, roll_mm=1000 * roll, slide_mm=1000 * slide, contact_offset_mm=1000 * offset,
        stretch_fraction=stretch_frac,
        gamma_miss_rad=float(np.max(np.abs(c_g[0] - c_new))), gamma_failed=bool(failed[0]),
        gamma_stretch_miss_rad=float(np.max(np.abs(c_gs[0] - c_new))),
        lambda_miss_mm=1000 * float(np.linalg.norm(lam[:3, 3] - pom_new[:3, 3])),
        lambda_miss_rad=float(se3.geodesic_angle(lam[:3, :3], pom_new[:3, :3])),
        prediction_miss_mm=1000 * float(np.linalg.norm(pred[:3, 3] - pom_new[:3, 3])),
        tag_move_mm=1000 * float(np.linalg.norm(pom_new[:3, 3] - pom_prev[:3, 3])),
        joint_move_rad=float(np.max(np.abs(c_new - c_prev))), settle_s=world.last_settle_s)
    return tl, dep
