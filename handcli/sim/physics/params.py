"""Settings of the MuJoCo physics world (docs/physics-world.md).

Everything the hand description does not say and the physics needs: the tendon's
stiffness, friction, the object's mass, the fingertip's size, the numerical
integration and what counts as "at rest". Defaults are documented in
docs/physics-world.md; every value is validated here with a one-line
:class:`~handcli.errors.InputError` naming the setting.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from handcli.errors import InputError
from handcli.settings import setting, validate

DEFAULT_TIP_RADIUS = 0.0098
"""Fingertip round radius, m, when nothing else says (the OpenHand fingertip, about 9.8 mm)."""


MAX_TENDON_STIFFNESS = 5.0e6
"""Stiffest tendon accepted, N/m (the automatic timestep is 0.44 ms there)."""


def _positive(name: str, v: float) -> None:
    if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
        raise InputError(f"physics {name}: expected a finite value > 0, found {v!r}")


def _non_negative(name: str, v: float) -> None:
    if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
        raise InputError(f"physics {name}: expected a finite value >= 0, found {v!r}")


@dataclass(frozen=True)
class PhysicsParams:
    """Physical and numerical settings of :class:`~handcli.sim.physics.world.PhysicsWorld`.

    Hand and tendon:
        tendon_stiffness: N/m, the tendon between the motor pulley and the finger
            (a one-sided spring: no force when slack).
        tendon_damping_s: tendon damping as a time constant, s (damping = stiffness x it).
        spring_scale: the YAML's k_p, k_d times this are the joint springs in N m/rad.
        joint_damping_s: joint damping as a time constant, s (damping = k x it).
        armature: reflected rotor inertia added to every finger joint, kg m^2.
        link_mass: (proximal, distal) link masses, kg.
        tip_radius: fingertip round radius, m; its centre sits tip_radius inside the
            YAML contact point, so the contact point lies on its inner face.
        tip_half_width: half-length of a capsule fingertip along the flexion axis, m;
            None: the largest |lateral| of the hand's contacts (0 gives a sphere; the
            T42's split contacts give a capsule across the finger pad).
        link_radius: radius of the link capsules, m (None: 0.6 x tip_radius).
        link_collisions: the links (not only the tips) collide with the object.
    Contact:
        friction: sliding friction coefficient finger-object and palm-object.
        torsional_friction: torsional friction (condim 4), m.
        contact_timeconst: contact softness (MuJoCo solref time constant), s;
            None: 2 x timestep.
    Object:
        object_mass: kg; None: the preset's volume at 800 kg/m^3, clipped to
            [0.05, 0.15] kg.
        object_offset: (3,) shift of the object's placement from the default, m (hand
            frame).
        gravity: (3,) gravity in the hand frame, m/s^2 (default: palm facing up).
    Grasp:
        grip_force: each finger's motor stops closing when its tip presses the object
            with this normal force, N.
        close_speed: motor speed while closing, rad/s.
        hold_s: time the closed grasp holds the object still before it is released, s.
    Integration and rest:
        timestep: s (implicitfast integrator); None: :attr:`step_s`, 1 ms for a tendon up
            to 1e6 N/m, shorter for a stiffer one (the springs are explicit).
        noslip_iterations: MuJoCo's no-slip solver passes per step (0: off): without
            them soft contacts creep under a static friction load.
        rest_joint_speed: at rest when every finger joint turns slower than this, rad/s,
        rest_object_speed: and the object moves slower than this, m/s,
        rest_hold_s: for this long, s.
        max_settle_s: longest settling after a move, s (not at rest by then: refused).
        drop_distance: a move is refused when the object ends more than this below
            where it was before the move (along gravity), m.
    """

    tendon_stiffness: float = setting(2.0e5, lo=1e3, hi=MAX_TENDON_STIFFNESS)
    tendon_damping_s: float = setting(0.002, lo=0.0, hi=1.0)
    spring_scale: float = setting(1.0, lo=1e-3, hi=1e3)
    joint_damping_s: float = setting(0.01, lo=0.0, hi=1.0)
    armature: float = setting(2.0e-5, lo=1e-9, hi=1e-2)
    link_mass: tuple[float, float] = setting((0.02, 0.015), lo=1e-4, hi=1.0)
    tip_radius: float = setting(DEFAULT_TIP_RADIUS, lo=1e-4, hi=0.05)
    tip_half_width: float | None = setting(None, lo=0.0, hi=0.05, lo_open=True, optional=True)
    link_radius: float | None = setting(None, lo=1e-4, hi=0.05, optional=True)
    link_collisions: bool = True
    friction: float = setting(1.0, lo=1e-3, hi=10.0)
    torsional_friction: float = setting(0.002, lo=0.0, hi=0.1)
    contact_timeconst: float | None = setting(None, lo=1e-4, hi=1.0, optional=True)
    object_mass: float | None = setting(None, lo=1e-3, hi=10.0, optional=True)
    object_offset: tuple[float, float, float] = setting((0.0, 0.0, 0.0), lo=-0.1, hi=0.1)
    gravity: tuple[float, float, float] = setting((0.0, 0.0, -9.81), lo=-100.0, hi=100.0)
    grip_force: float = setting(8.0, lo=0.01, hi=100.0)
    close_speed: float = setting(3.0, lo=0.01, hi=50.0)
    hold_s: float = setting(0.1, lo=0.0, hi=10.0)
    timestep: float | None = setting(None, lo=1e-5, hi=0.002, optional=True)
    noslip_iterations: int = setting(10, lo=0, hi=1000, integer=True)
    rest_joint_speed: float = setting(0.005, lo=1e-6, hi=10.0)
    rest_object_speed: float = setting(0.0005, lo=1e-7, hi=10.0)
    rest_hold_s: float = setting(0.02, lo=0.0, hi=10.0)
    max_settle_s: float = setting(2.0, lo=0.01, hi=60.0)
    drop_distance: float = setting(0.01, lo=1e-4, hi=1.0)

    def __post_init__(self) -> None:
        validate(self, "physics ")  # the ranges above (finite, physically sensible)
        for name in ("tendon_stiffness", "spring_scale", "armature", "tip_radius", "friction",
                     "grip_force", "close_speed", "rest_joint_speed",
                     "rest_object_speed", "max_settle_s", "drop_distance"):
            _positive(name, getattr(self, name))
        for name in ("tendon_damping_s", "joint_damping_s", "torsional_friction", "hold_s",
                     "rest_hold_s"):
            _non_negative(name, getattr(self, name))
        for name in ("tip_half_width", "link_radius", "contact_timeconst", "object_mass",
                     "timestep"):
            v = getattr(self, name)
            if v is not None:
                _positive(name, v)
        if len(self.link_mass) != 2:
            raise InputError(f"physics link_mass: expected (proximal, distal) kg, found "
                             f"{self.link_mass!r}")
        for v in self.link_mass:
            _positive("link_mass", v)
        for name in ("object_offset", "gravity"):
            v = getattr(self, name)
            if len(v) != 3 or not all(isinstance(x, int | float) and math.isfinite(x)
                                      for x in v):
                raise InputError(f"physics {name}: expected 3 finite numbers, found {v!r}")
        if isinstance(self.noslip_iterations, bool) or not isinstance(
                self.noslip_iterations, int) or self.noslip_iterations < 0:
            raise InputError(f"physics noslip_iterations: expected an integer >= 0, found "
                             f"{self.noslip_iterations!r}")
        if self.tendon_stiffness > MAX_TENDON_STIFFNESS:
            raise InputError(f"physics tendon_stiffness: expected at most "
                             f"{MAX_TENDON_STIFFNESS:.0e} N/m, found {self.tendon_stiffness:g}")
        if self.timestep is not None and self.timestep > 0.002:
            raise InputError(f"physics timestep: expected at most 0.002 s (the tendon and "
                             f"contact springs are integrated explicitly), found "
                             f"{self.timestep}")

    @property
    def step_s(self) -> float:
        """The integration timestep, s: ``timestep``, or 1 ms x min(1, sqrt(1e6 / k_tendon))
        rounded down to 10 us (measured: 1e6 N/m is stable at 1 ms, 2e6 is not; 3e6 is
        stable at 0.5 ms)."""
        if self.timestep is not None:
            return float(self.timestep)
        dt = 1e-3 * min(1.0, math.sqrt(1e6 / self.tendon_stiffness))
        return math.floor(dt * 1e5) / 1e5

    @property
    def solref_timeconst(self) -> float:
        """Contact time constant, s (MuJoCo needs at least 2 timesteps)."""
        tc = self.contact_timeconst if self.contact_timeconst is not None else \
            2.0 * self.step_s
        return max(tc, 2.0 * self.step_s)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["link_mass"] = list(self.link_mass)
        d["object_offset"] = list(self.object_offset)
        d["gravity"] = list(self.gravity)
        d["step_s"] = self.step_s
        return d
