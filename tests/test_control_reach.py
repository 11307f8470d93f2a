"""Algorithm 3 (reach) on the true model, the two steps, the safe window, reachability."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handcli.control.controller import (
    ControlSettings,
    ModelPlant,
    clip_step,
    clip_to_window,
    dls_step,
    follow,
    pose_error_vector,
    reach,
    transpose_step,
)
from handcli.control.letters import lay_in_plane, letter_waypoints
from handcli.description import load_hand
from handcli.errors import InputError
from handcli.model.grasp_frame import grasp_frame
from handcli.model.kinematics import contacts
from handcli.model.se3 import make_pose, matrix_from_rotvec
from handcli.run.config import Config
from handcli.settings import validate

GRASPS = np.array([[0.77, 0.78, 1.04, 0.45, 0.49, 0.46],
                   [1.03, 0.56, 0.92, 0.68, 0.61, 0.55],
                   [0.93, 0.71, 0.81, 0.78, 0.69, 0.49]])

HAND = load_hand("model_o")


def _setup(k):
    c = GRASPS[k]
    G = grasp_frame(contacts(HAND, c[None]))[0]
    pom = make_pose(G[:3, :3], G[:3, 3] + [0.0, 0.0, 0.05])  # the cylinder's top tag
    plant = ModelPlant(HAND, c, pom)
    u0 = plant.u.copy()
    return c, pom, plant, u0, (u0 - 1.0, u0 + 1.0)


# --------------------------------------------------------------------------- steps


def test_dls_without_damping_is_the_exact_solve(rng):
    J = rng.normal(size=(3, 3))
    e = rng.normal(size=3) * 1e-3
    du = dls_step(J, e, damping=0.0, max_step=1e9)
    np.testing.assert_allclose(J @ du, e, rtol=1e-10)


def test_dls_damping_shrinks_the_step_in_weak_directions():
    J = np.diag([0.05, 0.01, 1e-4])  # m/rad
    e = np.array([1e-3, 1e-3, 1e-3])
    du = dls_step(J, e, damping=1e-3, max_step=1e9)
    # strong directions solved almost exactly, the weak one damped far below e/sigma = 10 rad
    assert abs(J[0, 0] * du[0] - 1e-3) < 1e-6
    assert abs(du[2]) < 0.2


def test_transpose_gain_minimises_the_linear_error(rng):
    J = rng.normal(size=(3, 3)) * 0.02
    e = rng.normal(size=3) * 1e-3
    du = transpose_step(J, e, gain=None, max_step=1e9)
    np.testing.assert_allclose(du / np.linalg.norm(du), J.T @ e / np.linalg.norm(J.T @ e))
    best = np.linalg.norm(e - J @ du)
    for f in (0.9, 1.1):
        assert np.linalg.norm(e - J @ (f * du)) > best
    fixed = transpose_step(J, e, gain=2.0, max_step=1e9)
    np.testing.assert_allclose(fixed, 2.0 * J.T @ e)


def test_clip_step_keeps_direction_and_window_clip_is_exact():
    du = np.array([0.4, -1.0, 0.2])
    c = clip_step(du, 0.5)
    assert np.max(np.abs(c)) == pytest.approx(0.5)
    np.testing.assert_allclose(c / np.linalg.norm(c), du / np.linalg.norm(du))
    u = np.array([0.0, 0.0, 0.0])
    d, clipped = clip_to_window(du, u, np.array([-0.1, -0.5, -1]), np.array([0.3, 1, 1]))
    assert clipped
    np.testing.assert_allclose(d, [0.3, -0.5, 0.2])
    # a batch (K, F) is the rows one by one
    batch = np.array([du, 0.1 * du, [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(clip_step(batch, 0.5), [clip_step(r, 0.5) for r in batch])
    lo, hi = np.array([-0.1, -0.5, -1]), np.array([0.3, 1, 1])
    d_b, clipped_b = clip_to_window(batch, u, lo, hi)
    rows = [clip_to_window(r, u, lo, hi) for r in batch]
    np.testing.assert_array_equal(d_b, [r[0] for r in rows])
    assert clipped_b.tolist() == [r[1] for r in rows] == [True, False, False]


def test_se3_error_vector_weights_rotation():
    R = matrix_from_rotvec([0.0, 0.0, 0.1])
    goal = make_pose(R, [0.001, 0.0, 0.0])
    e = pose_error_vector(goal, np.eye(4), rows="se3", rot_weight=0.02)
    np.testing.assert_allclose(e, [0.001, 0, 0, 0, 0, 0.002], atol=1e-15)
    # a batch of POM poses is the poses one by one
    poms = np.stack([np.eye(4), make_pose(matrix_from_rotvec([0.2, -0.1, 0.0]),
                                          [0.0, 0.002, -0.001])])
    for rows in ("se3", "translation"):
        np.testing.assert_array_equal(pose_error_vector(goal, poms, rows=rows),
                                      [pose_error_vector(goal, p, rows=rows) for p in poms])


# --------------------------------------------------------------------------- true model


@pytest.mark.parametrize("k", range(len(GRASPS)))
def test_dls_reaches_the_I_on_the_true_model(k):
    """Perfect knowledge: 6 mm waypoints of "I" to < 0.05 mm in at most 3 iterations."""
    c, pom, plant, u0, window = _setup(k)
    wps = lay_in_plane(letter_waypoints("I").points, pom)
    assert len(wps) == 4
    results = follow(wps, plant.perceive, plant.track, plant.execute, HAND, c, u0, window,
                     settings=ControlSettings(controller="dls", max_iter=3, tol=5e-5))
    for r, w in zip(results, wps, strict=True):
        assert r.reachable and r.reached, r.reason
        assert r.iterations <= 3
        assert r.error_m < 5e-5
        # the error is the real one: measured on the plant, not the loop's belief
        assert np.linalg.norm(r.pom_history[-1][:3, 3] - w) == pytest.approx(r.error_m)
    assert np.linalg.norm(plant.pom_in_hand[:3, 3] - wps[-1]) < 5e-5
    np.testing.assert_allclose(plant.u, results[-1].u, atol=1e-12)


def test_transpose_converges_more_slowly_on_the_true_model():
    c, pom, plant, u0, window = _setup(1)
    wps = lay_in_plane(letter_waypoints("I").points, pom)
    res = follow(wps, plant.perceive, plant.track, plant.execute, HAND, c, u0, window,
                 settings=ControlSettings(controller="transpose", max_iter=30, tol=2e-4))
    assert all(r.reached for r in res)
    assert all(r.error_m < 2e-4 for r in res)
    _, _, plant2, _, _ = _setup(1)
    dls = follow(wps, plant2.perceive, plant2.track, plant2.execute, HAND, c, u0, window,
                 settings=ControlSettings(controller="dls", max_iter=30, tol=2e-4))
    assert sum(r.iterations for r in res) > sum(r.iterations for r in dls)
    # the transpose error shrinks every iteration on the true model
    r = res[1]
    err = [np.linalg.norm(p[:3, 3] - wps[1]) for p in r.pom_history]
    assert all(b < a for a, b in itertools.pairwise(err))


@pytest.mark.parametrize("controller", ["dls", "transpose"])
def test_se3_goal_on_the_true_model(controller, rng):
    c, pom, plant, u0, window = _setup(2)
    # a goal the model can reach: the pose after a known motor move
    reachable_goal = ModelPlant(HAND, c, pom)
    assert reachable_goal.execute(np.array([0.15, -0.1, 0.1]))
    goal = reachable_goal.pom_in_hand
    start_m = np.linalg.norm(goal[:3, 3] - pom[:3, 3])
    assert start_m > 2e-3
    r = reach(goal, plant.perceive, plant.track, plant.execute, HAND, c, u0, window,
              rows="se3", settings=ControlSettings(controller=controller, max_iter=30,
                                                   tol=2e-4, tol_rot=0.005))
    assert r.reachable
    if controller == "dls":
        assert r.reached, r.reason
        assert r.iterations <= 5
        assert r.error_m < 2e-4 and r.error_rad < 0.005
    else:  # the paper's step converges linearly: far closer, not always within tolerance
        assert r.error_m < start_m / 5 and r.error_rad < 0.01


def test_unobserved_steps_fall_back_on_the_model():
    c, pom, plant, u0, window = _setup(0)
    seen = iter([True, False, True, False, True, True, True])
    perceive = lambda: plant.perceive() if next(seen) else None  # noqa: E731
    goal = pom[:3, 3] + [0.004, 0.0, 0.0]
    r = reach(goal, perceive, plant.track, plant.execute, HAND, c, u0, window,
              settings=ControlSettings(max_iter=5, tol=5e-5))
    assert r.reached
    assert np.linalg.norm(plant.pom_in_hand[:3, 3] - goal) < 5e-5


# --------------------------------------------------------------------------- safety


def test_unreachable_goal_is_reported_not_forced():
    c, pom, plant, u0, window = _setup(0)
    far = pom[:3, 3] + [0.0, 0.04, 0.0]
    r = reach(far, plant.perceive, plant.track, plant.execute, HAND, c, u0, window)
    assert not r.reachable and not r.reached
    assert r.iterations == 0 and plant.commanded == []
    assert r.reason and r.predicted is not None and r.predicted.error_m > 1e-3


def test_narrow_window_makes_a_waypoint_unreachable():
    c, pom, plant, u0, _ = _setup(1)
    goal = pom[:3, 3] + [0.0, 0.006, 0.0]
    tight = (u0 - 0.01, u0 + 0.01)
    r = reach(goal, plant.perceive, plant.track, plant.execute, HAND, c, u0, tight)
    assert not r.reachable and "window" in r.reason
    assert plant.commanded == []


def test_motor_outside_the_window_refuses_to_start():
    c, pom, plant, u0, _ = _setup(1)
    r = reach(pom[:3, 3] + [0.003, 0, 0], plant.perceive, plant.track, plant.execute, HAND,
              c, u0, (u0 + 0.1, u0 + 0.5))
    assert not r.reachable and "safe window" in r.reason and plant.commanded == []


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(k=st.integers(0, 2),
       lo_w=st.lists(st.floats(0.0, 0.6), min_size=3, max_size=3),
       hi_w=st.lists(st.floats(0.0, 0.6), min_size=3, max_size=3),
       goal=st.lists(st.floats(-0.012, 0.012), min_size=3, max_size=3),
       controller=st.sampled_from(["dls", "transpose"]),
       check=st.booleans(), max_step=st.floats(0.05, 2.0))
def test_reach_never_commands_outside_the_window(k, lo_w, hi_w, goal, controller, check,
                                                 max_step):
    c, pom, plant, u0, _ = _setup(k)
    lo, hi = u0 - np.array(lo_w), u0 + np.array(hi_w)
    u_cmd = [u0.copy()]

    def execute(du):
        u_cmd.append(u_cmd[-1] + du)
        return plant.execute(du)

    r = reach(pom[:3, 3] + np.array(goal), plant.perceive, plant.track, execute, HAND, c, u0,
              (lo, hi), settings=ControlSettings(max_iter=4, controller=controller,
                                                 max_step=max_step), check_reachable=check)
    U = np.array(u_cmd)
    assert np.all(U >= lo - 1e-12) and np.all(U <= hi + 1e-12)
    assert len(U) - 1 == r.iterations
    assert np.all(np.abs(np.diff(U, axis=0)) <= max_step + 1e-12)


# --------------------------------------------------------------------------- model step


def _model_error(c, pom, du, goal):
    from handcli.model.motion import gamma
    from handcli.model.pom import lambda_pom

    c_new, failed = gamma(HAND, c[None], du[None])
    if failed[0]:
        return np.inf
    return float(np.linalg.norm(lambda_pom(HAND, c[None], c_new, pom)[0][:3, 3] - goal))


def _random_goals(n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        k = int(rng.integers(len(GRASPS)))
        c, pom, _, u0, window = _setup(k)
        yield c, pom, u0, window, pom[:3, 3] + rng.uniform(-0.012, 0.012, 3)


@pytest.mark.parametrize("controller", ["dls", "transpose"])
def test_model_step_never_commands_what_the_model_calls_worse(controller):
    """The line search: the commanded move's predicted error (Gamma + Lambda, the
    oracle computed here independently) is below the current one, or the move is zero;
    it stays inside max_step and the window. Among the goals are some where the plain
    damped least-squares step itself makes the predicted error worse, so the search is
    exercised (the transpose step, with its error-minimising gain, is more timid)."""
    from handcli.control.controller import _weighted, model_step
    from handcli.control.jacobian import pom_jacobian

    plain_worse = 0
    for c, pom, u0, (lo, hi), goal in _random_goals(40):
        e0 = float(np.linalg.norm(goal - pom[:3, 3]))
        J = _weighted(pom_jacobian(HAND, c, pom), "translation", 0.02)
        plain = (dls_step if controller == "dls" else transpose_step)(J, goal - pom[:3, 3])
        plain, _ = clip_to_window(plain, u0, lo, hi)
        plain_worse += _model_error(c, pom, plain, goal) >= e0
        du, c_pred, why = model_step(HAND, c, pom, goal, u0, (lo, hi),
                                     settings=ControlSettings(controller=controller), inner=1)
        assert c_pred is not None, why
        assert np.max(np.abs(du)) <= 0.5 + 1e-12
        assert np.all(u0 + du >= lo - 1e-12) and np.all(u0 + du <= hi + 1e-12)
        if np.any(du != 0):
            assert _model_error(c, pom, du, goal) < e0
    assert plain_worse >= 1 or controller == "transpose"


def test_inner_steps_on_the_model_need_fewer_moves_on_the_true_model():
    """Perfect knowledge: with 5 quasi-Newton steps on the model per move, the "I"'s
    6 mm waypoints are reached to 0.05 mm in at most 2 moves each, and in fewer moves
    than one step per move."""
    totals = {}
    for inner in (1, 5):
        moves = 0
        for k in range(len(GRASPS)):
            c, pom, plant, u0, window = _setup(k)
            wps = lay_in_plane(letter_waypoints("I").points, pom)
            res = follow(wps, plant.perceive, plant.track, plant.execute, HAND, c, u0,
                         window, settings=ControlSettings(controller="dls", max_iter=10,
                                                          tol=5e-5, inner=inner))
            assert all(r.reached and r.error_m < 5e-5 for r in res)
            if inner == 5:
                assert all(r.iterations <= 2 for r in res), [r.iterations for r in res]
            moves += sum(r.iterations for r in res)
        totals[inner] = moves
    assert totals[5] < totals[1], totals


def test_refining_stops_at_the_compromise_of_an_unreachable_goal(monkeypatch):
    """SE(3) goals 5 mm and 0.2 rad off (mostly unreachable with three motors): the
    1 % rule (control.min_gain) saves model steps at the least-squares compromise, and the move
    it commands is predicted within 2 % of the error of refining to the end."""
    import handcli.control.controller as ctl
    from handcli.control.controller import model_step, pose_error_vector
    from handcli.model.motion import gamma
    from handcli.model.pom import lambda_pom

    rng = np.random.default_rng(7)

    def predicted(c, pom, du, goal):
        c_new, failed = gamma(HAND, c[None], du[None])
        assert not failed[0]
        return float(np.linalg.norm(pose_error_vector(
            goal, lambda_pom(HAND, c[None], c_new, pom)[0], "se3")))

    calls = {"rule": 0, "none": 0}
    real_search = ctl._line_search
    for k in range(len(GRASPS)):
        for _ in range(3):
            c, pom, plant, u0, window = _setup(k)
            R = matrix_from_rotvec([*rng.uniform(-0.2, 0.2, 2), 0.0]) @ pom[:3, :3]
            goal = make_pose(R, pom[:3, 3] + rng.uniform(-0.005, 0.005, 3))
            for _move in range(2):   # two moves toward the compromise on the exact plant
                du, c_pred, _ = model_step(HAND, c, pom, goal, u0, window, rows="se3")
                if c_pred is None or not np.any(du != 0) or not plant.execute(du):
                    break
                c, pom, u0 = plant.c.copy(), plant.pom_in_hand.copy(), u0 + du
            out = {}
            for mode, gain in (("rule", ControlSettings().min_gain), ("none", 0.0)):

                def counted(*a, mode=mode, **kw):
                    calls[mode] += 1
                    return real_search(*a, **kw)

                monkeypatch.setattr(ctl, "_line_search", counted)   # counts, changes nothing
                du, c_pred, why = model_step(HAND, c, pom, goal, u0, window, rows="se3",
                                             settings=ControlSettings(min_gain=gain))
                assert c_pred is not None, why
                out[mode] = predicted(c, pom, du, goal) if np.any(du != 0) else \
                    float(np.linalg.norm(pose_error_vector(goal, pom, "se3")))
            assert out["rule"] <= out["none"] * 1.02 + 1e-12, out
    assert calls["rule"] < calls["none"], calls


# --------------------------------------------------------------------------- settings


@pytest.mark.parametrize("field, value", [("min_gain", -0.1), ("min_gain", 1.5),
                                          ("inner", 0), ("halvings", 2.5),
                                          ("refuse_retries", -1), ("predict_iter", 0)])
def test_the_loops_settings_are_validated_by_name(field, value):
    """Every setting the loop reads is a ControlSettings field with its range: a bad
    value is refused naming control.<field>."""
    with pytest.raises(InputError, match=rf"control\.{field}"):
        validate(Config(control=ControlSettings(**{field: value})))


def test_inner_steps_default_by_controller():
    """inner None: three quasi-Newton steps on the model for dls, the paper's one step
    per move for transpose; a value given is taken as it is."""
    assert ControlSettings().inner_steps() == 3
    assert ControlSettings(controller="transpose").inner_steps() == 1
    assert ControlSettings(controller="transpose", inner=4).inner_steps() == 4
