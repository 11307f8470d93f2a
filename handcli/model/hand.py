"""The hand description as data: :class:`HandModel` (read from YAML by
:mod:`handcli.description`).

Geometry (Sec. 5; docs/model.md): each finger is a planar revolute-revolute
chain. Its frame has ``up`` (the straight finger's direction), ``inward`` (the
closing direction) and ``axis = up x inward`` (the flexion axis, right-handed), so
a positive joint angle rotates the finger toward ``inward``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Motor:
    """A Dynamixel servo of the hand: ``kind`` is "finger" or "abduction"."""

    name: str
    id: int
    direction: int
    kind: str


@dataclass(frozen=True)
class PalmTag:
    """A tag fixed on the palm: id, edge length (m) and its pose in the hand frame (4, 4)."""

    id: int
    size: float
    tag_in_hand: Array


@dataclass(frozen=True, eq=False)
class HandModel:
    """A validated hand description, as arrays for the batched model functions.

    F fingers, N contacts. Joint order everywhere: ``[th_p1, th_d1, th_p2, th_d2, ...]``
    (d_c = 2F, rad); finger motor order = finger order (d_a = F, rad of motor shaft).

    Attributes:
        name: hand name.
        finger_names: (F,) names.
        base: (F, 3) proximal joint positions in the hand frame, m.
        up: (F, 3) unit direction of the straight finger (joint angles zero).
        inward: (F, 3) unit closing direction.
        axis: (F, 3) unit flexion axis, ``up x inward``.
        contact_st: (F, 2) fingertip contact in the distal link frame [along, inward], m.
        link_proximal: proximal link length (joint to joint), m.
        link_distal: distal link length (joint to tip), m.
        r_m, r_p, r_d: pulley radii at motor, proximal, distal joint, m.
        k_p, k_d: torsional spring constants (only their ratio matters to Gamma).
            A description has one value of each; the simulator's true hand may have
            (F,) arrays, one per finger, which free_swing, tendon_motor and
            :func:`handcli.model.motion.gamma` (its numpy path) take.
        limits: (2, 2) [[p_lo, p_hi], [d_lo, d_hi]] joint limits, rad.
        contact_finger: (N,) finger index of each grasp contact (eq. 5 order).
        contact_lateral: (N,) offset of each contact along its finger's flexion axis, m
            (the T42 virtual split, Sec. 5.2).
        motors: every motor, abduction included, in bus order.
        finger_motor: (F,) name of the motor that drives each finger.
        abduction_deg: fixed abduction angle (Model O), or None.
        palm_tag: optional palm tag.
        tendon_stiffness: N/m, the tendon between motor pulley and finger; inf (the
            default) is the paper's inextensible tendon (eq. 18). Finite: Gamma is the
            elastic one of :mod:`handcli.model.compliance`, which needs the springs'
            size as well as their ratio.
        spring_scale: k_p, k_d times this are the joint springs in N m/rad (used only
            with a finite ``tendon_stiffness``).
        transmission: the tendon's take-up per motor move, as a fraction of r_m du
            (eq. 18 with dl = transmission r_m du; 1, the default, is the paper's
            inextensible tendon). A tendon that stretches under the springs' tension
            takes up a near-constant fraction of each move; the estimator can carry
            it as an unknown (docs/compliance.md). One value for the hand, or (F,).
        source: the file it was loaded from.
        raw: the parsed YAML mapping (for logs and ``hands show``).
    """

    name: str
    finger_names: tuple[str, ...]
    base: Array
    up: Array
    inward: Array
    axis: Array
    contact_st: Array
    link_proximal: float
    link_distal: float
    r_m: float
    r_p: float
    r_d: float
    k_p: float
    k_d: float
    limits: Array
    contact_finger: NDArray[np.int64]
    contact_lateral: Array
    motors: tuple[Motor, ...]
    finger_motor: tuple[str, ...]
    abduction_deg: float | None = None
    palm_tag: PalmTag | None = None
    tendon_stiffness: float = float("inf")
    spring_scale: float = 1.0
    transmission: float | Array = 1.0
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def n_fingers(self) -> int:
        return len(self.finger_names)

    @property
    def n_contacts(self) -> int:
        return len(self.contact_finger)

    @property
    def d_c(self) -> int:
        """Configuration dimension (2 joints per finger)."""
        return 2 * self.n_fingers

    @property
    def d_a(self) -> int:
        """Actuation dimension (one motor per finger)."""
        return self.n_fingers

    @property
    def joint_names(self) -> list[str]:
        return [f"{f}_{j}" for f in self.finger_names for j in ("proximal", "distal")]

    @property
    def motor_names(self) -> list[str]:
        return [m.name for m in self.motors]

    @property
    def finger_columns(self) -> list[int]:
        """Positions of the finger motors (finger order) in :attr:`motor_names`: the
        columns of a motor vector of this hand that the model's u and du use."""
        names = self.motor_names
        return [names.index(m) for m in self.finger_motor]

    def replace(self, **changes: Any) -> HandModel:
        """A copy with some parameters changed (e.g. the simulator's true parameters)."""
        return dataclasses.replace(self, **changes)

    def free_swing(self, u: ArrayLikeF) -> Array:
        """Free-swing configuration (no contact) at absolute finger motor positions.

        Minimises eq. 15 subject to eq. 16 per finger, then clamps to the joint limits
        keeping the tendon length where possible (distal absorbs the remainder).

        Args:
            u: (..., F) finger motor positions from the calibrated zero, rad.
        Returns:
            (..., 2F) joint angles, rad.
        """
        u = np.asarray(u, dtype=float)
        lam = self.r_m * u / (self.r_p**2 / self.k_p + self.r_d**2 / self.k_d)
        th_p = lam * self.r_p / self.k_p
        th_p = np.clip(th_p, self.limits[0, 0], self.limits[0, 1])
        th_d = (self.r_m * u - self.r_p * th_p) / self.r_d
        over = th_d > self.limits[1, 1]
        th_d_c = np.clip(th_d, self.limits[1, 0], self.limits[1, 1])
        th_p = np.where(over, np.clip((self.r_m * u - self.r_d * th_d_c) / self.r_p,
                                      self.limits[0, 0], self.limits[0, 1]), th_p)
        out = np.stack([th_p, th_d_c], axis=-1)
        return out.reshape(*u.shape[:-1], 2 * u.shape[-1])

    def tendon_motor(self, c: ArrayLikeF) -> Array:
        """Absolute motor positions implied by a configuration (eq. 16).

        Args:
            c: (..., 2F) joint angles, rad.
        Returns:
            (..., F) motor positions ``(r_p th_p + r_d th_d) / r_m``, rad.
        """
        c = np.asarray(c, dtype=float)
        return (self.r_p * c[..., 0::2] + self.r_d * c[..., 1::2]) / self.r_m


ArrayLikeF = Any  # numpy array-like of floats


def _rotate(v: Array, k: Array, angle: float) -> Array:
    """Rotate vector ``v`` (3,) about unit axis ``k`` (3,) by ``angle`` rad (Rodrigues)."""
    return v * np.cos(angle) + np.cross(k, v) * np.sin(angle) + k * (k @ v) * (1 - np.cos(angle))
