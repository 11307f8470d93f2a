"""Finger kinematics, batched over M hypotheses, with analytic derivatives.

Each finger is a planar revolute-revolute chain (Sec. 5.1). In the finger's own
plane, with ``up`` and ``inward`` unit vectors and phi = th_p + th_d, a point at
distal-frame coordinates (s, t) [along the link, toward the palm side] sits at

    q(th_p, th_d) = L_p (cos th_p, sin th_p) + s (cos phi, sin phi) + t (-sin phi, cos phi)

in (up, inward) coordinates, and the contact is ``base + q_up up + q_in inward +
lateral axis``. All functions take configurations ``c`` of shape (M, 2F) ordered
``[th_p1, th_d1, th_p2, th_d2, ...]`` in rad and return metres.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from handcli.model.hand import HandModel

Array = NDArray[np.float64]


def _planar(hand: HandModel, th_p: Array, th_d: Array, order: int) -> list[Array]:
    """Planar finger-tip point and its derivatives in (up, inward) coordinates.

    Args:
        th_p, th_d: (M, F) joint angles, rad.
        order: 0 for the point only, 1 adds first derivatives, 2 adds second.
    Returns:
        [q, dq_dp, dq_dd, d2q_pp, d2q_phiphi], each (M, F, 2), as many as ``order`` asks:
        q; dq/dth_p; dq/dth_d; d2q/dth_p2 - d2q/dphi2 (the proximal-link part); d2q/dphi2
        (shared by every second derivative, since d/dth_d = d/dphi on the distal part).
    """
    s = hand.contact_st[:, 0]
    t = hand.contact_st[:, 1]
    L = hand.link_proximal
    phi = th_p + th_d
    cp, sp = np.cos(th_p), np.sin(th_p)
    cf, sf = np.cos(phi), np.sin(phi)
    # distal part: s (cos phi, sin phi) + t (-sin phi, cos phi)
    dist = np.stack([s * cf - t * sf, s * sf + t * cf], axis=-1)
    q = np.stack([L * cp, L * sp], axis=-1) + dist
    out = [q]
    if order >= 1:
        d_dist = np.stack([-dist[..., 1], dist[..., 0]], axis=-1)  # d/dphi rotates by +90 deg
        d_prox = np.stack([-L * sp, L * cp], axis=-1)
        out += [d_prox + d_dist, d_dist]
    if order >= 2:
        out += [np.stack([-L * cp, -L * sp], axis=-1), -dist]
    return out


def _to_hand(hand: HandModel, q: Array) -> Array:
    """Map planar (M, F, 2) vectors to hand-frame (M, F, 3) directions (no base offset)."""
    return q[..., 0:1] * hand.up + q[..., 1:2] * hand.inward


def fingertip_centres(hand: HandModel, c: Array) -> Array:
    """Contact centre of each finger (lateral offset 0), shape (M, F, 3), m."""
    c = np.asarray(c, dtype=float)
    (q,) = _planar(hand, c[:, 0::2], c[:, 1::2], 0)
    return hand.base + _to_hand(hand, q)


def contacts(hand: HandModel, c: Array) -> Array:
    """Grasp contacts p_1..p_N (eq. 5 order) for configurations c (M, 2F) -> (M, N, 3), m."""
    centres = fingertip_centres(hand, c)
    return centres[:, hand.contact_finger, :] + hand.contact_lateral[:, None] * \
        hand.axis[hand.contact_finger]


def contacts_jacobian(hand: HandModel, c: Array) -> tuple[Array, Array]:
    """Contacts and their derivatives with respect to the joint angles.

    Returns:
        p: (M, N, 3) contacts, m.
        dp_dc: (M, N, 3, 2F) d p_n / d c_j, m/rad (zero for joints of other fingers).
    """
    c = np.asarray(c, dtype=float)
    M = c.shape[0]
    q, dq_p, dq_d = _planar(hand, c[:, 0::2], c[:, 1::2], 1)
    centres = hand.base + _to_hand(hand, q)
    fi = hand.contact_finger
    p = centres[:, fi, :] + hand.contact_lateral[:, None] * hand.axis[fi]
    dp = np.zeros((M, hand.n_contacts, 3, hand.d_c))
    jp = _to_hand(hand, dq_p)[:, fi, :]
    jd = _to_hand(hand, dq_d)[:, fi, :]
    n = np.arange(hand.n_contacts)
    # advanced indices on axes 1 and 3 put the contact axis first: assign (N, M, 3)
    dp[:, n, :, 2 * fi] = jp.transpose(1, 0, 2)
    dp[:, n, :, 2 * fi + 1] = jd.transpose(1, 0, 2)
    return p, dp


def joint_positions(hand: HandModel, c: Array) -> Array:
    """Points of each finger for drawing: base, distal joint, contact -> (M, F, 3, 3), m."""
    c = np.asarray(c, dtype=float)
    th_p = c[:, 0::2]
    L = hand.link_proximal
    knee = hand.base + _to_hand(hand, np.stack([L * np.cos(th_p), L * np.sin(th_p)], -1))
    tip = fingertip_centres(hand, c)
    base = np.broadcast_to(hand.base, tip.shape)
    return np.stack([base, knee, tip], axis=2)
