"""Initial particle sets C_0 ~ pi_0 (Sec. 3.3).

- ``box``: the paper's prior, uniform in a box of joint angles large enough to
  contain the true configuration (Sec. 6.1).
- ``tendon``: uses the calibrated motor zeros. Eq. 16 (absolute tendon length,
  r_m u = r_p th_p + r_d th_d) puts each finger on a line in its (th_p, th_d) plane;
  particles are drawn uniformly along that line inside the box, with a Gaussian
  slack band across it (default 0.05 rad of distal angle) that absorbs calibration
  error and pulley-radius mismatch. Differs from the paper, which has no such prior.

Layering: the prior of the hand-object model (:mod:`handcli.estimation.hand_model`,
``HandObjectModel.draw_prior``); the SMC core (:mod:`handcli.smc`) only gets the draw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.model.compliance import MAX_TIP_FORCE, sample_stretch_band
from handcli.model.hand import HandModel
from handcli.settings import setting

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PriorBox:
    """Joint-angle box: proximal [p_lo, p_hi], distal [d_lo, d_hi], rad."""

    proximal: tuple[float, float] = setting((0.0, 1.4), lo=-3.2, hi=3.2,
                                            doc="the box's proximal range [lo, hi], rad")
    distal: tuple[float, float] = setting((0.0, 1.2), lo=-3.2, hi=3.2,
                                          doc="the box's distal range [lo, hi], rad")

    def check(self, prefix: str = "") -> None:
        """Each range is a pair [lo, hi] with lo <= hi (called by settings.validate)."""
        for name in ("proximal", "distal"):
            v = getattr(self, name)
            if len(v) != 2 or not v[0] <= v[1]:
                raise InputError(f"{prefix}{name}: expected a pair [lo, hi] with lo <= hi, "
                                 f"found {list(v)}")

    def clipped(self, hand: HandModel) -> PriorBox:
        lim = hand.limits
        p = (max(self.proximal[0], lim[0, 0]), min(self.proximal[1], lim[0, 1]))
        d = (max(self.distal[0], lim[1, 0]), min(self.distal[1], lim[1, 1]))
        return PriorBox(p, d)

    def lo_hi(self, hand: HandModel) -> tuple[Array, Array]:
        b = self.clipped(hand)
        lo = np.tile([b.proximal[0], b.distal[0]], hand.n_fingers)
        hi = np.tile([b.proximal[1], b.distal[1]], hand.n_fingers)
        return lo, hi


def box_prior(hand: HandModel, n: int, rng: np.random.Generator,
              box: PriorBox = PriorBox()) -> Array:
    """n particles (n, 2F) uniform in the box (the paper's prior)."""
    lo, hi = box.lo_hi(hand)
    return rng.uniform(lo, hi, size=(n, hand.d_c))


def tendon_prior(hand: HandModel, n: int, rng: np.random.Generator, u: Array,
                 slack: float = 0.05, box: PriorBox = PriorBox(),
                 stretch_max: float = 0.0) -> Array:
    """n particles (n, 2F) near the eq. 16 lines of the calibrated motor positions.

    A hand with an elastic tendon (finite ``hand.tendon_stiffness``) stretches it
    under the grasp, so eq. 16 becomes the stretch band of eq. C5
    (:func:`handcli.model.compliance.sample_stretch_band`, fingertip forces up to
    :data:`~handcli.model.compliance.MAX_TIP_FORCE`), with the same slack.

    Args:
        u: (F,) absolute finger-motor positions from the calibrated zero, rad.
        slack: std of the distal angle about the eq. 16 line, rad.
        stretch_max: the tendon's stretch at the start, up to this (m): the line of
            eq. 16 is r_p th_p + r_d th_d = r_m u - s with s uniform in [0, stretch_max]
            per particle and finger (a taut tendon is never longer than the motor pays
            out); 0: eq. 16 as it is (no random draw is spent on it).
    Raises:
        InputError: when a finger's line does not cross the box (motor positions not
            consistent with the hand description: wrong calibration or hand).
    """
    u = np.asarray(u, dtype=float)
    if np.isfinite(hand.tendon_stiffness):
        b = box.clipped(hand)
        return sample_stretch_band(hand, n, rng, u, hand.tendon_stiffness, MAX_TIP_FORCE,
                                   slack, hand.spring_scale, box=(b.proximal, b.distal))
    lo, hi = box.lo_hi(hand)
    out = np.empty((n, hand.d_c))
    for f in range(hand.n_fingers):
        plo, phi_ = lo[2 * f], hi[2 * f]
        dlo, dhi = lo[2 * f + 1], hi[2 * f + 1]
        L = hand.r_m * u[f]
        # th_p range where th_d = (L - s - r_p th_p) / r_d is inside
        # [dlo - 2 slack, dhi + 2 slack] for some stretch s in [0, stretch_max]
        a = (L - stretch_max - hand.r_d * (dhi + 2 * slack)) / hand.r_p
        b = (L - hand.r_d * (dlo - 2 * slack)) / hand.r_p
        p0, p1 = max(plo, a), min(phi_, b)
        if not p0 < p1:
            raise InputError(
                f"tendon prior: motor {hand.finger_motor[f]!r} at {u[f]:.3f} rad gives no "
                f"joint angles inside the prior box (eq. 16); check the calibration, or "
                f"use --prior box")
        got = np.empty((0, 2))
        while len(got) < n:
            th_p = rng.uniform(p0, p1, size=2 * n)
            s = rng.uniform(0.0, stretch_max, size=2 * n) if stretch_max > 0 else 0.0
            th_d = (L - s - hand.r_p * th_p) / hand.r_d + rng.normal(0.0, slack, size=2 * n)
            ok = (th_d >= dlo) & (th_d <= dhi)
            got = np.concatenate([got, np.stack([th_p, th_d], axis=1)[ok]])
        out[:, 2 * f : 2 * f + 2] = got[:n]
    return out
