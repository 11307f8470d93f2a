"""CRLB machinery on linear-Gaussian toy models, against closed forms.

The toy: n = 4 joints, F = 2 motors, a linear motion c_t = A c_{t-1} + B du_t and a
grasp frame that translates linearly with c (fixed rotation R0), so the body-frame POM
residual is exactly linear in (c_0, xi). Its bound is known in closed form:
cov(c_0) = [(sum_t H_t^T R^-1 H_t + blockdiag(P0^-1, 0))^-1]_cc and
cov(c_T) = A^T cov(c_0) A^T'; with motion noise, the Kalman filter covariance.
"""

from __future__ import annotations

import numpy as np
import pytest

from handcli.errors import InputError
from handcli.estimation.crlb import (
    CrlbAccumulator,
    bound_covariance,
    crlb_model,
    observation_weight,
    pose_jacobian,
)
from handcli.model.se3 import make_pose, matrix_from_rotvec

N, F, T = 4, 2, 6


class Toy:
    def __init__(self, rng: np.random.Generator) -> None:
        self.A = np.eye(N) + 0.2 * rng.standard_normal((N, N))
        self.B = rng.standard_normal((N, F))
        self.L = 0.05 * rng.standard_normal((3, N))         # m per rad
        self.R0 = matrix_from_rotvec(rng.standard_normal(3))
        self.p0 = rng.standard_normal(3) * 0.05
        self.psi = make_pose(matrix_from_rotvec(rng.standard_normal(3)),
                             rng.standard_normal(3) * 0.02)
        self.c0 = rng.uniform(0.2, 0.8, N)
        self.du = 0.1 * rng.standard_normal((T, F))

    def step(self, c: np.ndarray, du: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return c @ self.A.T + np.asarray(du) @ self.B.T, np.zeros(len(c), dtype=bool)

    def frame(self, c: np.ndarray) -> np.ndarray:
        return make_pose(np.broadcast_to(self.R0, (len(c), 3, 3)), c @ self.L.T + self.p0)

    def pom0(self) -> np.ndarray:
        return self.frame(self.c0[None])[0] @ self.psi

    def H(self) -> np.ndarray:
        """Exact d(body residual)/dc (6, N): position rows R_h^T L, rotation rows 0."""
        Rh = self.R0 @ self.psi[:3, :3]
        return np.vstack([Rh.T @ self.L, np.zeros((3, N))])


@pytest.fixture
def toy(rng: np.random.Generator) -> Toy:
    return Toy(rng)


def closed_form(toy: Toy, W: np.ndarray, P0inv: np.ndarray, t: int) -> tuple[np.ndarray, ...]:
    """(cov c_0, cov c_t) of the stacked linear model with observations 0..t."""
    H = toy.H()
    rows = [np.hstack([H @ np.linalg.matrix_power(toy.A, s), np.eye(6)]) for s in range(t + 1)]
    Hs = np.vstack(rows)
    Rinv = np.kron(np.eye(t + 1), W)
    info = Hs.T @ Rinv @ Hs
    info[:N, :N] += P0inv
    cov0 = np.linalg.inv(info)[:N, :N]                   # (H^T R^-1 H + P0^-1)^-1, c-block
    At = np.linalg.matrix_power(toy.A, t)
    return cov0, At @ cov0 @ At.T


def test_bound_equals_closed_form_with_prior(toy: Toy, rng: np.random.Generator) -> None:
    W = observation_weight(5e-4, 0.01, 4)
    M = rng.standard_normal((N, N))
    P0inv = M @ M.T + 0.5 * np.eye(N)
    res = crlb_model(toy.step, toy.frame, toy.c0, toy.pom0(), toy.du, W, P0inv)
    for t in range(T + 1):
        cov0, covt = closed_form(toy, W, P0inv, t)
        np.testing.assert_allclose(res.std[t], np.sqrt(np.diag(covt)), rtol=1e-6)
        np.testing.assert_allclose(res.std_c0[t], np.sqrt(np.diag(cov0)), rtol=1e-6)
    np.testing.assert_allclose(res.cov, covt, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(res.fisher, np.linalg.inv(covt), rtol=1e-5)
    np.testing.assert_allclose(res.fisher_c0, np.linalg.inv(cov0), rtol=1e-5)


def test_no_prior_unobservable_until_enough_data(toy: Toy) -> None:
    W = observation_weight(5e-4, 0.01)
    res = crlb_model(toy.step, toy.frame, toy.c0, toy.pom0(), toy.du, W, np.zeros((N, N)))
    # z_0 alone says nothing about c_0: only about the POM in the grasp frame
    assert np.all(np.isinf(res.std[0]))
    # with 4 unknowns and 3 position rows per step (the first spent on psi), two moves
    # make c_0 observable; from then on the bound is the closed form without prior
    for t in range(2, T + 1):
        _, covt = closed_form(toy, W, np.zeros((N, N)), t)
        np.testing.assert_allclose(res.std[t], np.sqrt(np.diag(covt)), rtol=1e-5)


def test_motion_noise_equals_kalman_covariance(toy: Toy) -> None:
    """Jitter w_t ~ N(0, q^2 I) after each step: the bound is the Kalman filter's
    covariance on the state (c_t, xi) (computed here in covariance form)."""
    W = observation_weight(5e-4, 0.01, 2)
    q = 0.01
    P0inv = np.diag(12.0 / np.array([1.0, 0.9, 1.0, 0.9]) ** 2)
    res = crlb_model(toy.step, toy.frame, toy.c0, toy.pom0(), toy.du, W, P0inv,
                     motion_noise=q)
    H = np.hstack([toy.H(), np.eye(6)])
    P = np.zeros((N + 6, N + 6))
    P[:N, :N] = np.linalg.inv(P0inv)
    P[N:, N:] = 1e4 * np.eye(6)   # psi: vague (100 m, 100 rad; larger loses precision)
    R = np.linalg.inv(W)
    Fm = np.eye(N + 6)
    Fm[:N, :N] = toy.A
    Q = np.zeros((N + 6, N + 6))
    Q[:N, :N] = q**2 * np.eye(N)
    for t in range(T + 1):
        if t > 0:
            P = Fm @ P @ Fm.T + Q                                   # predict
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)                # update
        P = (np.eye(N + 6) - K @ H) @ P
        np.testing.assert_allclose(res.std[t], np.sqrt(np.diag(P[:N, :N])), rtol=1e-5)
    # and the incremental accumulator along the same trajectory agrees
    acc = CrlbAccumulator(_ToyHand(), 5e-4, 0.01, 2, prior="none", include_motion_noise=q,
                          step=toy.step, frame=toy.frame)
    acc.Y[:N, :N] = P0inv
    for t in range(T):
        acc.update(res.configs[t], toy.du[t], res.poms[t])
    np.testing.assert_allclose(acc.std, res.std[-1], rtol=1e-6)


class _ToyHand:
    """The two attributes CrlbAccumulator reads from a hand, for the toy."""

    d_c = N
    n_fingers = F
    joint_names = tuple(f"j{i}" for i in range(N))


def test_accumulator_matches_batch_without_noise(toy: Toy) -> None:
    W = observation_weight(1e-3, 0.02, 1)
    P0inv = np.eye(N) * 3.0
    res = crlb_model(toy.step, toy.frame, toy.c0, toy.pom0(), toy.du, W, P0inv)
    acc = CrlbAccumulator(_ToyHand(), 1e-3, 0.02, 1, prior="none", step=toy.step,
                          frame=toy.frame)
    acc.Y[:N, :N] = P0inv
    np.testing.assert_allclose(acc.std, np.sqrt(1 / 3.0), rtol=1e-12)   # prior only
    for t in range(T):
        assert acc.update(res.configs[t], toy.du[t], res.poms[t]) is False
        np.testing.assert_allclose(acc.std, res.std[t + 1], rtol=1e-6)
    np.testing.assert_allclose(acc.fisher, res.fisher, rtol=1e-5)
    assert set(acc.as_dict()) == set(_ToyHand.joint_names)


def test_pose_jacobian_matches_analytic_rotation() -> None:
    """Grasp frame turning about z by c[0] and sliding along x by c[1]: body residual
    derivative is d omega/dc0 = R_psi^T e_z and dp/dc1 = R_h^T e_x."""
    def frame(c: np.ndarray) -> np.ndarray:
        v = np.zeros((len(c), 3))
        v[:, 2] = c[:, 0]
        p = np.zeros((len(c), 3))
        p[:, 0] = c[:, 1]
        return make_pose(matrix_from_rotvec(v), p)

    psi = make_pose(matrix_from_rotvec([0.3, -0.2, 0.5]), [0.01, 0.02, 0.03])
    c = np.array([0.4, 0.01])
    h, H = pose_jacobian(frame, c, psi)
    Rh = h[:3, :3]
    np.testing.assert_allclose(H[3:, 0], psi[:3, :3].T @ [0, 0, 1], atol=1e-8)
    # turning the grasp frame about its z moves the POM offset: dp = e_z x (R_G p_psi)
    Rg = matrix_from_rotvec([0, 0, 0.4])
    np.testing.assert_allclose(H[:3, 0], Rh.T @ np.cross([0, 0, 1], Rg @ psi[:3, 3]),
                               atol=1e-8)
    np.testing.assert_allclose(H[:3, 1], Rh.T @ [1, 0, 0], atol=1e-8)
    np.testing.assert_allclose(H[3:, 1], 0, atol=1e-8)


def test_bound_covariance_reports_unobserved_as_inf() -> None:
    S = np.diag([4.0, 0.0])
    _, std = bound_covariance(S)
    assert std[0] == pytest.approx(0.5) and np.isinf(std[1])
    # a quantity that only reads the observed direction stays finite
    _, std = bound_covariance(S, np.array([[2.0, 0.0], [1.0, 1.0]]))
    assert std[0] == pytest.approx(1.0) and np.isinf(std[1])


def test_bad_noise_is_an_input_error() -> None:
    with pytest.raises(InputError, match="sigma_p"):
        observation_weight(0.0, 0.01)
