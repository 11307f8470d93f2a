"""The elastic-tendon Gamma (handcli.model.compliance) against independent oracles:
scipy SLSQP on the same energy and constraints, the rigid Gamma in the k -> inf limit,
stationarity on the constraint manifold, batching, failure flags, and the stretch band
against the statics of one finger."""

from __future__ import annotations

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.errors import InputError
from handcli.model.compliance import (
    compliant_energy,
    compliant_gamma,
    compliant_gamma_reference,
    equilibrium_tension,
    kkt_residual,
    pair_distances,
    sample_stretch_band,
    stable,
    stretch_band,
    tendon_length,
    tension_band,
)
from handcli.model.grasps import sample_grasps
from handcli.model.kinematics import contacts_jacobian
from handcli.model.motion import gamma


@pytest.fixture(params=["model_o", "t42"], scope="module")
def hand(request):
    return load_hand(request.param)


def _cases(hand, seed, n):
    rng = np.random.default_rng(seed)
    c = sample_grasps(hand, rng, n)
    du = rng.uniform(-0.15, 0.15, size=(n, hand.n_fingers))
    return c, du


def _stretch_after(hand, c_prev, c_new, du, s_prev):
    """Eq. C1 carried from c_prev: s_prev + r_m du - (l(c_new) - l(c_prev))."""
    return s_prev + hand.r_m * du - (tendon_length(hand, c_new) - tendon_length(hand, c_prev))


@pytest.mark.parametrize("k", [5e4, 2e5, 5e5])
def test_agrees_with_slsqp(hand, k):
    """Seeded grasps, moves and the equilibrium stretch: the batched solution equals
    SLSQP's minimum of the same energy (eq. C2) under eq. 6 to 1e-6 rad."""
    c, du = _cases(hand, 11, 40)
    T_eq, _, _ = equilibrium_tension(hand, c)
    c_new, failed = compliant_gamma(hand, c, du, k)
    assert failed.mean() < 0.4
    checked = 0
    for m in np.flatnonzero(~failed)[:12]:
        ref, ok = compliant_gamma_reference(hand, c[m], du[m], k, T_eq[m] / k)
        assert ok
        np.testing.assert_allclose(c_new[m], ref, atol=1e-6)
        checked += 1
    assert checked >= 10


def test_slack_tendon_agrees_with_slsqp(hand):
    """A stretch below zero leaves a tendon slack (one-sided, no force): the solver and
    SLSQP on max(s, 0)^2 agree, and the slack finger carries zero tension."""
    c, du = _cases(hand, 12, 30)
    k = 2e5
    T_eq, _, _ = equilibrium_tension(hand, c)
    s_prev = T_eq / k
    s_prev[:, 0] = -0.004                      # finger 0: 4 mm of slack before the move
    c_new, failed, T = compliant_gamma(hand, c, du, k, stretch_prev=s_prev, with_tension=True)
    checked = 0
    for m in np.flatnonzero(~failed)[:8]:
        ref, ok = compliant_gamma_reference(hand, c[m], du[m], k, s_prev[m])
        assert ok
        np.testing.assert_allclose(c_new[m], ref, atol=1e-6)
        s = _stretch_after(hand, c[m], c_new[m], du[m], s_prev[m])
        np.testing.assert_allclose(T[m], k * np.maximum(s, 0.0), rtol=1e-8, atol=1e-6)
        checked += 1
    assert checked >= 5
    assert np.any(T[~failed, 0] == 0.0)


def test_infinite_stiffness_is_the_rigid_gamma(hand):
    """k = inf: with a bilateral tendon it is Gamma (eq. 18) to 1e-9 rad; one-sided, it is
    the same wherever the tendons stay taut."""
    c, du = _cases(hand, 13, 200)
    c_g, f_g = gamma(hand, c, du, compiled=False)
    c_b, f_b = compliant_gamma(hand, c, du, np.inf, one_sided=False)
    both = ~f_g & ~f_b
    assert both.mean() > 0.9
    np.testing.assert_allclose(c_b[both], c_g[both], atol=1e-9)
    c_1, f_1, T = compliant_gamma(hand, c, du, np.inf, with_tension=True)
    taut = ~f_g & ~f_1 & np.all(T > 0, axis=1)
    assert taut.mean() > 0.6
    np.testing.assert_allclose(c_1[taut], c_g[taut], atol=1e-9)


def test_large_stiffness_converges_to_the_rigid_gamma(hand):
    """The miss to the rigid Gamma falls as 1/k (the stretch is T / k: a few hundred N
    over k r_p gives 4e-4 rad at 1e8 N/m)."""
    c, du = _cases(hand, 14, 30)
    c_g, f_g = gamma(hand, c, du, compiled=False)
    miss = []
    for k in (1e8, 1e9):
        c_k, f_k = compliant_gamma(hand, c, du, k, one_sided=False)
        ok = ~f_g & ~f_k
        miss.append(np.max(np.abs(c_k[ok] - c_g[ok])))
    assert miss[1] < 5e-4
    assert 7 < miss[0] / miss[1] < 13


@pytest.mark.parametrize("k", [5e4, 5e5])
def test_solution_is_stationary_on_the_manifold(hand, k):
    """At the solution the energy's gradient is normal to the eq. 6 manifold (KKT), the
    contact distances are those of c_prev, the point is a stable minimum, and the energy
    is below that of nearby points of the manifold reached by a rigid Gamma step."""
    c, du = _cases(hand, 15, 100)
    T_eq, _, _ = equilibrium_tension(hand, c)
    s_prev = T_eq / k
    c_new, failed = compliant_gamma(hand, c, du, k, stretch_prev=s_prev)
    ok = ~failed
    assert ok.mean() > 0.6
    s_new = _stretch_after(hand, c[ok], c_new[ok], du[ok], s_prev[ok])
    grad_scale = hand.k_p * np.max(np.abs(c_new[ok]))
    assert np.max(kkt_residual(hand, c_new[ok], s_new, k)) < 1e-8 * grad_scale
    np.testing.assert_allclose(pair_distances(hand, c_new[ok]), pair_distances(hand, c[ok]),
                               atol=1e-9)
    _, lam, _ = equilibrium_tension(hand, c_new[ok])
    assert np.all(stable(hand, c_new[ok], lam, k))
    # other points on the manifold: rigid Gamma steps of +-0.01 rad from the solution
    E0 = compliant_energy(hand, c_new[ok], s_new, k)
    rng = np.random.default_rng(0)
    for _ in range(3):
        ddu = rng.uniform(-0.01, 0.01, size=(ok.sum(), hand.n_fingers))
        c_near, f_near = gamma(hand, c_new[ok], ddu, compiled=False)
        s_near = _stretch_after(hand, c_new[ok], c_near, np.zeros_like(ddu), s_new)
        E1 = compliant_energy(hand, c_near, s_near, k)
        assert np.all((E1 >= E0 - 1e-12) | f_near)


def test_equilibrium_stretch_keeps_c_prev_at_rest(hand):
    """With the default stretch (the one that holds c_prev), du = 0 changes nothing for
    three fingers (the rest state is exact) and only relaxes two (least squares)."""
    c, _ = _cases(hand, 16, 60)
    T_eq, _, res = equilibrium_tension(hand, c)
    c_new, failed = compliant_gamma(hand, c, np.zeros(hand.n_fingers), 2e5)
    keep = ~failed & np.all(T_eq > 0, axis=1)
    assert keep.mean() > 0.6
    if hand.n_fingers == 3:
        assert np.max(res) < 1e-9
        np.testing.assert_allclose(c_new[keep], c[keep], atol=1e-9)
    else:
        assert np.max(np.abs(c_new[keep] - c[keep])) < 0.05


def test_tension_round_trip(hand):
    """The tension returned is k max(s, 0), and it is what equilibrium_tension finds to
    hold the returned configuration (three fingers: the same 6 x 6 statics)."""
    c, du = _cases(hand, 17, 40)
    k = np.array([1e5, 3e5, 2e5][: hand.n_fingers])          # per finger
    c_new, failed, T = compliant_gamma(hand, c, du, k, with_tension=True)
    ok = ~failed
    T_eq, _, _ = equilibrium_tension(hand, c)
    s_new = _stretch_after(hand, c[ok], c_new[ok], du[ok], T_eq[ok] / k)
    np.testing.assert_allclose(T[ok], k * np.maximum(s_new, 0), rtol=1e-7, atol=1e-6)
    if hand.n_fingers == 3:
        T_back, _, _ = equilibrium_tension(hand, c_new[ok])
        np.testing.assert_allclose(T_back, T[ok], rtol=1e-6, atol=1e-5)


def test_motor_positions_give_the_same_stretch(hand):
    """u_prev is eq. C1: the same answer as stretch_prev = r_m u_prev - l(c_prev)."""
    c, du = _cases(hand, 18, 30)
    rng = np.random.default_rng(1)
    u_prev = tendon_length(hand, c) / hand.r_m + rng.uniform(0.1, 0.3, (30, hand.n_fingers))
    a, fa = compliant_gamma(hand, c, du, 2e5, u_prev=u_prev)
    b, fb = compliant_gamma(hand, c, du, 2e5,
                            stretch_prev=hand.r_m * u_prev - tendon_length(hand, c))
    np.testing.assert_array_equal(fa, fb)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_batched_equals_per_particle(hand):
    """A batch gives each particle what it gets alone, with per-particle stiffness."""
    c, du = _cases(hand, 19, 25)
    rng = np.random.default_rng(2)
    k = rng.uniform(5e4, 5e5, size=(25, hand.n_fingers))
    c_b, f_b = compliant_gamma(hand, c, du, k)
    for m in range(25):
        c_1, f_1 = compliant_gamma(hand, c[m:m + 1], du[m:m + 1], k[m:m + 1])
        assert f_1[0] == f_b[m]
        np.testing.assert_allclose(c_1[0], c_b[m], atol=1e-10)


def test_failures_are_flagged_not_nan(hand):
    """Non-finite input, a move far past what the grasp can follow, and a grasp whose
    rest state is unstable come back failed, finite, with c_prev."""
    c, du = _cases(hand, 20, 40)
    c = c.copy()
    du = du.copy()
    c[0, 1] = np.nan
    # far beyond the joint limits' reach (3 rad is not, with this stretching tendon: the
    # distal joints of a T42 grasp can take 0.9 rad of it, at 600-900 N of tension)
    du[1] = 10.0
    du[2, 0] = np.inf
    c_new, failed, T = compliant_gamma(hand, c, du, 5e4, with_tension=True)
    assert np.all(np.isfinite(c_new)) and np.all(np.isfinite(T))
    assert failed[0] and failed[1] and failed[2]
    np.testing.assert_array_equal(c_new[1:3], c[1:3])
    np.testing.assert_array_equal(c_new[0], np.where(np.isfinite(c[0]), c[0], 0.0))
    np.testing.assert_array_equal(c_new[failed & np.all(np.isfinite(c), axis=1)],
                                  c[failed & np.all(np.isfinite(c), axis=1)])


def test_unstable_rest_states_are_flagged():
    """A grasp whose reduced Hessian is indefinite (a saddle: it would snap) is flagged,
    although Newton converges there; checked against the reduced Hessian built
    independently from an SVD null space of the constraint Jacobian."""
    hand = load_hand("model_o")
    c, _ = _cases(hand, 21, 300)
    k = 5e4
    T_eq, lam, _ = equilibrium_tension(hand, c)
    st = stable(hand, c, lam, k)
    # independent: the reduced Hessian from central differences of the Lagrangian's
    # gradient (written from contacts_jacobian), in an SVD basis of the tangent space
    centre_hand = hand.replace(contact_finger=np.arange(3), contact_lateral=np.zeros(3))
    A = np.zeros((3, 6))
    A[np.arange(3), 2 * np.arange(3)] = hand.r_p
    A[np.arange(3), 2 * np.arange(3) + 1] = hand.r_d
    pairs = [(0, 1), (0, 2), (1, 2)]

    def rigidity_rows(x):
        p, d = contacts_jacobian(centre_hand, x[None])
        return np.stack([(p[0, f] - p[0, g]) @ (d[0, f] - d[0, g]) /
                         np.linalg.norm(p[0, f] - p[0, g]) for f, g in pairs])

    def lag_grad(x, lam_m, sigma_m):
        g = np.tile([hand.k_p, hand.k_d], 3) * x - (k * (sigma_m - A @ x)) @ A
        return g + lam_m @ rigidity_rows(x)

    agree = 0
    idx = np.random.default_rng(3).choice(300, 60, replace=False)
    for m in idx:
        sigma_m = T_eq[m] / k + A @ c[m]           # s(x) = sigma_m - A x
        Z = np.linalg.svd(rigidity_rows(c[m]))[2][3:].T
        eps = 1e-6
        Hfd = np.stack([(lag_grad(c[m] + eps * e, lam[m], sigma_m) -
                         lag_grad(c[m] - eps * e, lam[m], sigma_m)) / (2 * eps)
                        for e in np.eye(6)])
        red = Z.T @ (0.5 * (Hfd + Hfd.T)) @ Z
        ev = np.linalg.eigvalsh(red)[0]
        if abs(ev) > 1e-3:
            assert (ev > 0) == st[m]
            agree += 1
    assert agree >= 50
    assert (~st).sum() >= 10       # the seeded set has unstable rest states
    _, failed = compliant_gamma(hand, c, np.zeros(3), k)
    saddle = ~st & np.all(T_eq > 0, axis=1)
    assert saddle.sum() >= 5
    assert np.all(failed[saddle])


def test_stretch_band_holds_the_statics_of_a_finger():
    """A finger at rest under its springs, its tendon and a fingertip force of at most
    f_max that opens both joints: its tension lies in the band (eq. C5), and the band
    collapses to the springs' tension at f = 0 (free swing, eq. 16)."""
    hand = load_hand("model_o")
    rng = np.random.default_rng(4)
    c = sample_grasps(hand, rng, 50)
    f_max, k = 12.0, 2e5
    lo, hi = tension_band(hand, c, f_max)
    s_lo, s_hi = stretch_band(hand, c, k, f_max)
    np.testing.assert_allclose(s_lo, lo / k)
    np.testing.assert_allclose(s_hi, hi / k)
    free = hand.free_swing(rng.uniform(0.5, 2.0, size=(20, 3)))
    lo0, hi0 = tension_band(hand, free, 0.0)
    np.testing.assert_allclose(lo0, hi0, rtol=1e-9)
    np.testing.assert_allclose(lo0, hand.k_p * free[:, 0::2] / hand.r_p, rtol=1e-9)
    centre_hand = hand.replace(contact_finger=np.arange(3), contact_lateral=np.zeros(3))
    _, dp = contacts_jacobian(centre_hand, c)
    checked = 0
    for m in range(50):
        for f in range(3):
            J = dp[m, f][:, 2 * f:2 * f + 2]             # (3, 2) d contact / d(th_p, th_d)
            for ang in rng.uniform(0, 2 * np.pi, 40):
                e = np.cos(ang) * hand.up[f] + np.sin(ang) * hand.inward[f]
                tau = -(J.T @ e)                           # opening torques per newton
                if np.any(tau < 0):
                    continue
                # the force that lets one tension balance both joints:
                # (k_p th_p + f tau_p) / r_p = (k_d th_d + f tau_d) / r_d
                num = hand.k_d * c[m, 2 * f + 1] / hand.r_d - hand.k_p * c[m, 2 * f] / hand.r_p
                den = tau[0] / hand.r_p - tau[1] / hand.r_d
                force = num / den
                if not 0 <= force <= f_max:
                    continue
                T = (hand.k_p * c[m, 2 * f] + force * tau[0]) / hand.r_p
                assert lo[m, f] * (1 - 1e-9) <= T <= hi[m, f] * (1 + 1e-9)
                checked += 1
    assert checked >= 20


def test_bad_input_is_one_line(hand):
    c, du = _cases(hand, 22, 3)
    F = hand.n_fingers
    with pytest.raises(InputError, match="k_tendon"):
        compliant_gamma(hand, c, du, -1.0)
    with pytest.raises(InputError, match="k_tendon"):
        compliant_gamma(hand, c, du, np.ones(F + 1))
    with pytest.raises(InputError, match="c_prev"):
        compliant_gamma(hand, c[:, :3], du, 2e5)
    with pytest.raises(InputError, match="du"):
        compliant_gamma(hand, c, du[:, :1], 2e5)
    with pytest.raises(InputError, match="not both"):
        compliant_gamma(hand, c, du, 2e5, stretch_prev=np.zeros(F), u_prev=np.zeros(F))
    with pytest.raises(InputError, match="spring_scale"):
        compliant_gamma(hand, c, du, 2e5, spring_scale=0.0)
    with pytest.raises(InputError, match="max_tip_force"):
        stretch_band(hand, c, 2e5, -1.0)


@pytest.mark.parametrize("k", [np.inf, 2e5, 5e4])
def test_compiled_kernel_equals_numpy(hand, k):
    """The numba kernel and the batched numpy solver: same flags, same joints to 1e-9
    rad, same tensions, from the rest state and from given motor positions."""
    c, du = _cases(hand, 23, 150)
    for kw in ({}, {"u_prev": tendon_length(hand, c) / hand.r_m + 0.2}):
        a, fa, Ta = compliant_gamma(hand, c, du, k, compiled=True, with_tension=True, **kw)
        b, fb, Tb = compliant_gamma(hand, c, du, k, compiled=False, with_tension=True, **kw)
        np.testing.assert_array_equal(fa, fb)
        np.testing.assert_allclose(a, b, atol=1e-9)
        np.testing.assert_allclose(Ta[~fa], Tb[~fb], rtol=1e-7, atol=1e-6)


def test_stretch_band_samples():
    """Samples at motor positions u have their stretch r_m u - l(c) inside the band at
    their own joints (slack 0), and a configuration whose stretch is in its band is in
    the samples' support; an impossible u is a one-line error."""
    hand = load_hand("model_o")
    k, f_max = 2e5, 16.0
    c_star = np.array([[0.38, 0.36, 0.40, 0.35, 0.36, 0.34]])
    lo, hi = stretch_band(hand, c_star, k, f_max)
    s_star = 0.5 * (lo + hi)
    u = (tendon_length(hand, c_star) + s_star)[0] / hand.r_m
    rng = np.random.default_rng(5)
    c = sample_stretch_band(hand, 4000, rng, u, k, f_max)
    s = hand.r_m * u - tendon_length(hand, c)
    lo_c, hi_c = stretch_band(hand, c, k, f_max)
    assert np.all((s >= lo_c) & (s <= hi_c))
    for f in range(3):
        dist = np.hypot(c[:, 2 * f] - c_star[0, 2 * f], c[:, 2 * f + 1] - c_star[0, 2 * f + 1])
        assert dist.min() < 0.02
    # the rigid eq. 16 line of u is far from it: more than twice the tendon prior's
    # 0.05 rad slack band (in distal angle)
    assert np.all(s_star / hand.r_d > 2 * 0.05)
    with pytest.raises(InputError, match="stretch band"):
        sample_stretch_band(hand, 10, rng, np.array([-3.0, 1.0, 1.0]), k, f_max)
