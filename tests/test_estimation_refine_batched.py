"""The refinement's model evaluation runs every finite-difference trajectory in one
batch (handcli.estimation.refine, ``evaluate`` inside :func:`refine`).

Oracle: the evaluation written one hand at a time, as it was before the batching:
the trajectories from c_0 and its 2d neighbours on the hand of theta, then, for each
of the hand's parameters, :func:`handcli.estimation.refine._residuals` on the hands of
theta +- eps. The batched evaluation must give the same residuals, Jacobian, c_T,
dc_T/dc_0 and dc_T/dtheta to the bit, at the start of the fit and at its end.
"""

from __future__ import annotations

import numpy as np
import pytest

import handcli.estimation.refine as refine_mod
from handcli.description import load_hand
from handcli.estimation.crlb import feasible_twiddles
from handcli.estimation.likelihood import Observation
from handcli.estimation.pose_residual import pose_of_offset, psi_of
from handcli.estimation.refine import (
    History,
    _observations,
    _pose_rows,
    _residuals,
    _tendon_rows,
    _trajectory,
    hand_with,
    model_parameters,
    refine,
)
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.grasps import sample_grasps
from handcli.model.motion import gamma
from handcli.model.se3 import make_pose, matrix_from_rotvec

SP, SR = 5e-4, 0.01
EPS = 1e-6


def _noisy_history(hand, seed: int, T: int) -> tuple[History, np.ndarray, np.ndarray]:
    """A seeded history of T observed moves (the POM fixed in the grasp frame, seen
    with noise), its true c_T and the motor positions at step 0 (for the tendon
    prior)."""
    rng = np.random.default_rng(seed)
    c = sample_grasps(hand, rng, 1)[0]
    du = feasible_twiddles(hand, c, T, 0.15, rng, mode="around")
    psi = make_pose(matrix_from_rotvec(rng.normal(0.0, 0.5, 3)),
                    np.array([0.003, -0.002, 0.02]) + rng.normal(0.0, 0.002, 3))
    u0 = (hand.r_p * c[0::2] + hand.r_d * c[1::2]) / hand.r_m
    cs = [c]
    for d in du:
        new, failed = gamma(hand, cs[-1][None], d)
        assert not failed[0]
        cs.append(new[0])
    z = grasp_frames_of(hand, np.array(cs)) @ psi
    z[:, :3, 3] += rng.normal(0.0, SP, (len(z), 3))
    z[:, :3, :3] = z[:, :3, :3] @ matrix_from_rotvec(rng.normal(0.0, SR, (len(z), 3)))
    hist = History(Observation(z[0]), list(du), [Observation(zt) for zt in z[1:]])
    return hist, cs[-1], u0


def _one_hand_at_a_time(hand, hist, x, psi0, prior_u, slack, P, Q, prior_std, cam_std):
    """The evaluation of :func:`refine` at x, each hand's trajectories on their own."""
    d = hand.d_c
    n = d + 6
    E, D = np.eye(d) * EPS, np.eye(6) * EPS
    both = np.concatenate([D, -D])
    observed = _observations(hist)
    theta, dcam = x[n : n + P], x[n + P :]
    h = hand_with(hand, theta) if P else hand
    rows = np.concatenate([x[:d][None], x[:d] + E, x[:d] - E])
    frames, cT, failed = _trajectory(h, hist, rows)
    psi = psi_of(psi0, x[d:n][None])[0]
    cam = pose_of_offset(dcam[None])[0] if Q else np.eye(4)
    r = _pose_rows(frames, observed, psi, cam, SP, SR)
    if prior_u is not None:
        r = np.concatenate([r, _tendon_rows(h, rows, prior_u, slack)], axis=1)
    base = [f[:1] for f in frames]
    cols = [((r[1 : d + 1] - r[d + 1 :]) / (2 * EPS)).T]
    rp = _pose_rows(base, observed, psi_of(psi0, x[d:n] + both), cam, SP, SR)
    extra = r.shape[1] - rp.shape[1]
    cols.append(np.pad(((rp[:6] - rp[6:]) / (2 * EPS)).T, ((0, extra), (0, 0))))
    Th = np.zeros((d, P))
    for j in range(P):
        e = np.zeros(P)
        e[j] = EPS
        rj, cj = [], []
        for sgn in (1.0, -1.0):
            rr, cc, ff = _residuals(hand_with(hand, theta + sgn * e), hist, x[None, :n],
                                    psi0, SP, SR, prior_u, slack, cam)
            rj.append(rr[0])
            cj.append(cc[0])
            failed = failed | ff[0]
        cols.append(((rj[0] - rj[1]) / (2 * EPS))[:, None])
        Th[:, j] = (cj[0] - cj[1]) / (2 * EPS)
    if Q:
        rc = _pose_rows(base, observed, psi, pose_of_offset(dcam + both), SP, SR)
        cols.append(np.pad(((rc[:6] - rc[6:]) / (2 * EPS)).T, ((0, extra), (0, 0))))
    if failed.any():
        return None
    J = np.concatenate(cols, axis=1)
    r0 = r[0]
    if P + Q:
        std = np.concatenate([prior_std, cam_std])
        r0 = np.concatenate([r0, x[n:] / std])
        J = np.concatenate([J, np.concatenate([np.zeros((P + Q, n)), np.diag(1 / std)],
                                              axis=1)])
    A = ((cT[1 : d + 1] - cT[d + 1 :]) / (2 * EPS)).T
    return r0, J, (cT[0], A, Th)


CAM = (0.001, np.radians(0.5))


@pytest.mark.parametrize("name,per_finger,camera,tendon",
                         [("model_o", True, True, True), ("model_o", False, False, False),
                          ("t42", True, True, True), ("t42", False, False, True)])
def test_batched_evaluation_equals_one_hand_at_a_time(name, per_finger, camera, tendon,
                                                      monkeypatch):
    hand = load_hand(name)
    hist, c_T, u0 = _noisy_history(hand, seed=4, T=5)
    seen = []
    lm = refine_mod.levenberg_marquardt

    def spy(evaluate, x0, first=None, **kw):
        fit = lm(evaluate, x0, first, **kw)
        seen.append((evaluate, x0, fit.x))
        return fit

    monkeypatch.setattr(refine_mod, "levenberg_marquardt", spy)
    prior_u = u0 if tendon else None
    fit = refine(hand, hist, c_T, SP, SR, prior_u=prior_u, with_model=True,
                 camera_prior=CAM if camera else None, per_finger=per_finger)
    assert fit.ok and len(seen) == 1
    evaluate, x0, x_end = seen[0]
    prior_std = model_parameters(hand, per_finger=per_finger)[1]
    cam_std = np.repeat(np.asarray(CAM), 3) if camera else np.zeros(0)
    assert not np.array_equal(x0, x_end)
    for x in (x0, x_end):
        got = evaluate(x)
        want = _one_hand_at_a_time(hand, hist, x, fit.psi0, prior_u, 0.05,
                                   len(prior_std), len(cam_std), prior_std, cam_std)
        assert got is not None and want is not None
        np.testing.assert_array_equal(got.r, want[0])
        np.testing.assert_array_equal(got.J, want[1])
        for a, b in zip(got.extra[:3], want[2], strict=True):
            np.testing.assert_array_equal(a, b)
        assert got.extra[3:] == (None, None)        # no drift: no walk's last mean
