"""The simulated world: truth consistent with the model, noise as declared, seeds exact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.errors import InputError
from handcli.model import se3
from handcli.model.grasp_frame import grasp_frame
from handcli.model.kinematics import contacts, fingertip_centres
from handcli.sim.objects import OBJECTS, get_object, objects_for
from handcli.sim.world import RAD_PER_TICK, Mismatch, NoiseModel, SimWorld


def pair_distances(hand, c):
    cen = fingertip_centres(hand, np.asarray(c)[None])[0]
    f, g = np.triu_indices(hand.n_fingers, 1)
    return np.linalg.norm(cen[f] - cen[g], axis=-1)


def pom_from_grasp(world):
    G = grasp_frame(contacts(world.true_hand, world.c[None]))[0]
    return G @ world.pom_in_grasp


@pytest.mark.parametrize("hand_name,obj", [("model_o", "C"), ("model_o", "TP"), ("t42", "MC")])
def test_truth_is_consistent_across_moves(hand_name, obj):
    """Rigid contacts (eq. 6), eq. 16 of the true hand, POM fixed in the grasp frame."""
    hand = load_hand(hand_name)
    w = SimWorld(hand, obj, seed=3)
    th = w.true_hand
    d0 = pair_distances(th, w.c)
    all_c = [w.c.copy()]
    pom0 = w.pom_in_hand.copy()
    poms = []
    np.testing.assert_allclose(th.tendon_motor(w.c), w.u, atol=1e-12)
    rng = np.random.default_rng(0)
    moved = 0
    for _ in range(8):
        tl = w.step_frames(rng.uniform(-0.1, 0.1, hand.n_fingers))
        if not tl.ok:
            continue
        moved += 1
        for f in tl.frames:
            # every frame's truth keeps the contacts rigid
            np.testing.assert_allclose(pair_distances(th, f.c_true), d0, atol=1e-8)
        all_c.append(w.c.copy())
        poms.append(w.pom_in_hand.copy())
        np.testing.assert_allclose(th.tendon_motor(w.c), w.u, atol=1e-9)       # eq. 16
        np.testing.assert_allclose(w.pom_in_hand, pom_from_grasp(w), atol=1e-9)  # eq. 8
        # the commanded position (reported frame: true + zero error) is reached up to
        # the motor noise
        assert np.all(np.abs(w.u + w.motor_zero_error - w.u_command) <
                      6 * w.noise.motor_sigma)
    assert moved >= 6
    # the configuration really changed (the test is not vacuous)
    assert np.ptp(np.array(all_c), axis=0).max() > 0.02
    # and so did the POM, by far more than the tag noise
    assert max(np.linalg.norm(p[:3, 3] - pom0[:3, 3]) for p in poms) > 0.002


def test_nominal_and_true_hand(model_o):
    """By default every finger has its own pulley radii and springs; none() is exact."""
    w = SimWorld(model_o, "C", seed=5)
    assert w.hand is model_o
    ratio = np.array([w.true_hand.r_m / model_o.r_m, w.true_hand.r_p / model_o.r_p,
                      w.true_hand.r_d / model_o.r_d])
    assert ratio.shape == (3, 3)                      # (parameter, finger)
    assert np.all(ratio != 1.0) and np.all(np.abs(ratio - 1) < 0.1)
    assert len(np.unique(ratio[1])) == 3              # the fingers differ
    exact = SimWorld(model_o, "C", seed=5, mismatch=Mismatch.none())
    for k in ("r_m", "r_p", "r_d", "k_p", "k_d"):
        assert getattr(exact.true_hand, k) == getattr(model_o, k)
        assert np.ndim(getattr(exact.true_hand, k)) == 0
    np.testing.assert_array_equal(exact.true_hand.contact_st, model_o.contact_st)
    np.testing.assert_array_equal(exact.u0, exact.u0_true)
    np.testing.assert_array_equal(exact.camera_in_hand, exact.camera_in_hand_true)
    # one factor per hand when asked
    per_hand = SimWorld(model_o, "C", seed=5, mismatch=Mismatch(per_finger=False))
    assert all(np.ndim(getattr(per_hand.true_hand, k)) == 0
               for k in ("r_m", "r_p", "r_d", "k_p", "k_d"))


def test_mismatch_statistics(model_o):
    """The factors are drawn as declared: 1 + N(0, rel) (many draws)."""
    rng = np.random.default_rng(1)
    m = Mismatch(pulley_rel=0.02, spring_rel=0.1, contact_sigma=0.0005)
    hs = [m.apply(model_o, rng) for _ in range(2000)]
    rp = np.array([h.r_p / model_o.r_p - 1 for h in hs])
    kd = np.array([h.k_d / model_o.k_d - 1 for h in hs])
    cs = np.array([h.contact_st - model_o.contact_st for h in hs]).ravel()
    assert abs(rp.std() / 0.02 - 1) < 0.06 and abs(rp.mean()) < 0.002
    assert abs(kd.std() / 0.1 - 1) < 0.06
    assert abs(cs.std() / 0.0005 - 1) < 0.03


def test_observation_noise_matches_sigmas(model_o):
    w = SimWorld(model_o, "C", seed=2, noise=NoiseModel(tag_pos_sigma=0.0005,
                                                        tag_rot_sigma=0.01))
    T = w.tag_in_camera_true()
    obs = np.array([w.observe() for _ in range(20000)])
    dp = obs[:, :3, 3] - T[:3, 3]
    w_tag = se3.rotvec_from_matrix(np.swapaxes(T[:3, :3], 0, 1)[None] @ obs[:, :3, :3])
    # each axis N(0, sigma^2): 20000 samples -> std within about 1 %
    np.testing.assert_allclose(dp.std(axis=0), 0.0005, rtol=0.03)
    np.testing.assert_allclose(dp.mean(axis=0), 0.0, atol=2e-5)
    np.testing.assert_allclose(w_tag.std(axis=0), 0.01, rtol=0.03)
    # the geodesic error angle has the Maxwell mean 2 sqrt(2/pi) sigma
    ang = se3.geodesic_angle(T[None, :3, :3], obs[:, :3, :3])
    assert abs(ang.mean() / (0.01 * 2 * math.sqrt(2 / math.pi)) - 1) < 0.02
    # a rigid transform every time
    RtR = np.swapaxes(obs[:, :3, :3], 1, 2) @ obs[:, :3, :3]
    assert np.abs(RtR - np.eye(3)).max() < 1e-12


def test_noiseless_observation_is_the_truth(model_o):
    cam = se3.make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.35])
    w = SimWorld(model_o, "SC", seed=4, camera_in_hand=cam,
                 noise=NoiseModel(tag_pos_sigma=0, tag_rot_sigma=0))
    np.testing.assert_allclose(w.observe(), se3.inv(cam) @ w.pom_in_hand, atol=1e-15)
    np.testing.assert_allclose(w.observe_palm(), se3.inv(cam) @ model_o.palm_tag.tag_in_hand,
                               atol=1e-15)
    # the given camera is the true one; the world reports it with the calibration error
    np.testing.assert_array_equal(w.camera_in_hand_true, cam)
    np.testing.assert_allclose(w.camera_in_hand, cam @ w.camera_error, atol=1e-15)


def test_dropout_rate(model_o):
    w = SimWorld(model_o, "C", seed=6, noise=NoiseModel(dropout=0.2))
    seen = np.array([w.observe() is not None for _ in range(20000)])
    # binomial: std of the rate is 0.0028
    assert abs((1 - seen.mean()) - 0.2) < 0.012


def test_motor_noise_and_quantisation(model_o):
    w = SimWorld(model_o, "C", seed=7, noise=NoiseModel(motor_sigma=0.002))
    err = []
    for k in range(600):
        assert w.move(np.full(3, 0.004 if k % 2 else -0.004))
        err.append(w.u + w.motor_zero_error - w.u_command)
    err = np.array(err)
    assert abs(err.std() / 0.002 - 1) < 0.08
    pos, vel, cur = w.motor_reading()
    ticks = pos / RAD_PER_TICK
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
    # the servos report from the calibrated zeros: the true position plus the zero error
    np.testing.assert_array_less(np.abs(pos[1:] - (w.u + w.motor_zero_error)),
                                 RAD_PER_TICK / 2 + 1e-12)
    assert pos[0] == pytest.approx(math.radians(30.0), abs=RAD_PER_TICK)  # abduction
    assert np.all(cur[1:] > 0) and np.all(vel == 0)


def test_step_timeline_structure(model_o):
    w = SimWorld(model_o, "C", seed=8)
    init = w.initial_frames()
    assert len(init.frames) == 9 and {f.phase for f in init.frames} == {"initial"}
    tl = w.step_frames(np.array([0.1, -0.05, 0.08]))
    assert tl.ok
    t = np.array([f.t_ns for f in tl.frames])
    assert np.all(np.diff(t) > 0) and t[0] > tl.t_command_ns > init.frames[-1].t_ns
    phases = [f.phase for f in tl.frames]
    assert phases.count("dwell") == 9          # 30 Hz x 0.3 s
    assert all(f.t_ns > tl.t_settled_ns for f in tl.usable())
    assert all(f.t_ns <= tl.t_settled_ns for f in tl.frames if f.phase != "dwell")
    # command 1 ms after a frame: frames at 32, 66, ..., 199 ms move, 232..299 ms settle
    assert phases == ["moving"] * 6 + ["settling"] * 3 + ["dwell"] * 9
    # during motion the truth moves; after it, it stays
    c = np.array([f.c_true for f in tl.frames])
    assert np.abs(np.diff(c[:6], axis=0)).max() > 1e-3
    np.testing.assert_array_equal(c[-1], w.c)
    np.testing.assert_allclose(np.array([f.c_true for f in tl.usable()]) - w.c, 0)
    # the commanded position is the previous command plus du, in every motor's slot
    np.testing.assert_allclose(tl.u_command[1:], w.u0 + np.array([0.1, -0.05, 0.08]))
    # motor readings move monotonically toward the target for a one-signed move
    u_right = np.array([f.motor_position[1] for f in tl.frames])
    assert np.all(np.diff(u_right) >= -1e-12) and u_right[-1] > u_right[0]
    v = np.array([f.motor_velocity[1] for f in tl.frames])
    assert v[:5].max() > 0.1 and np.all(v[6:] == 0)


def test_refused_move_changes_nothing(model_o):
    w = SimWorld(model_o, "C", seed=9)
    w.initial_frames()
    before = (w.c.copy(), w.u.copy(), w.u_command.copy(), w.pom_in_hand.copy(), w.t_ns)
    tl = w.step_frames(np.array([2.5, -2.5, 2.5]))  # far beyond what the grasp allows
    assert not tl.ok and tl.frames == [] and "grasp would break" in tl.reason
    assert w.refused == 1
    np.testing.assert_array_equal(w.c, before[0])
    np.testing.assert_array_equal(w.u, before[1])
    np.testing.assert_array_equal(w.u_command, before[2])
    np.testing.assert_array_equal(w.pom_in_hand, before[3])
    assert w.t_ns == before[4]
    assert not w.move(np.array([2.5, -2.5, 2.5]))
    np.testing.assert_array_equal(w.c, before[0])


def test_seeds_reproduce_exactly(t42):
    def run(seed):
        w = SimWorld(t42, "TC", seed=seed, noise=NoiseModel(dropout=0.1))
        out = [f.tag_in_camera for f in w.initial_frames().frames]
        for du in ([0.05, -0.03], [-0.1, 0.02]):
            out += [f.tag_in_camera for f in w.step_frames(np.array(du)).frames]
        return w, out

    a, oa = run(11)
    b, ob = run(11)
    c, _ = run(12)
    np.testing.assert_array_equal(a.c0, b.c0)
    np.testing.assert_array_equal(a.camera_in_hand, b.camera_in_hand)
    assert len(oa) == len(ob)
    for x, y in zip(oa, ob, strict=True):
        assert (x is None and y is None) or np.array_equal(x, y)
    assert not np.array_equal(a.c0, c.c0)


def test_scene_geometry(model_o):
    """Tag on top of the object within 25 deg of facing the camera; camera 0.3 m up."""
    for seed in range(6):
        w = SimWorld(model_o, "C", seed=seed)
        G = grasp_frame(contacts(w.true_hand, w.c0[None]))[0]
        dz = w.pom_in_hand[2, 3] - G[2, 3]
        assert abs(dz - 0.05) < 0.0031
        # the true camera is 0.30 m up; the reported one 1 mm from it (the declared
        # calibration error)
        assert abs(w.camera_in_hand_true[2, 3] - 0.30) < 1e-12
        off = np.linalg.norm(w.camera_in_hand[:3, 3] - w.camera_in_hand_true[:3, 3])
        assert off == pytest.approx(w.mismatch.camera_pos_error, abs=1e-12)
        to_cam = w.camera_in_hand_true[:3, 3] - w.pom_in_hand[:3, 3]
        cosang = (w.pom_in_hand[:3, 2] @ to_cam) / np.linalg.norm(to_cam)
        assert cosang >= math.cos(math.radians(25)) - 1e-12
        # the camera looks down at the object (optical axis within 6 deg of the target)
        look = -to_cam / np.linalg.norm(to_cam)
        assert w.camera_in_hand_true[:3, 2] @ look > math.cos(math.radians(6))
        # every joint inside its limits
        lim = w.true_hand.limits
        assert np.all(w.c0[0::2] > lim[0, 0]) and np.all(w.c0[1::2] < lim[1, 1])


def test_object_presets_and_errors(model_o, t42):
    assert objects_for("model_o") == ["C", "SC", "TTP", "TP", "DC"]
    assert objects_for("t42") == ["TC", "MC", "LC"]
    assert len(OBJECTS) == 8
    assert get_object("tc", "t42").grasp_width == 0.015
    with pytest.raises(InputError, match="expected one of C, SC, TTP, TP, DC"):
        SimWorld(model_o, "banana")
    with pytest.raises(InputError, match=r"t42 object.*expected one of C, SC"):
        SimWorld(model_o, "LC")
    with pytest.raises(InputError, match="TC, MC, LC"):
        SimWorld(t42, "C")
    for name in objects_for("t42"):
        w = SimWorld(t42, name, seed=1)
        assert abs(pair_distances(w.true_hand, w.c0)[0] - OBJECTS[name].grasp_width) < 0.0061
        assert w.palm_tag_in_hand is None and w.observe_palm() is None


def test_bad_inputs(model_o):
    with pytest.raises(InputError, match="dropout"):
        NoiseModel(dropout=1.0)
    with pytest.raises(InputError, match="motion_s"):
        NoiseModel(settle_s=0.1)
    with pytest.raises(InputError, match="tag_pos_sigma"):
        NoiseModel(tag_pos_sigma=-1)
    w = SimWorld(model_o, "C", seed=0)
    with pytest.raises(InputError, match="3 finite finger-motor increments"):
        w.move(np.array([0.1, 0.2]))
    with pytest.raises(InputError, match="camera_in_hand"):
        SimWorld(model_o, "C", camera_in_hand=np.eye(3))


def test_a_camera_pose_that_is_not_a_finite_pose_is_one_line():
    hand = load_hand("model_o")
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(InputError, match=r"^camera_in_hand: expected a finite 4x4 pose, "
                                         r"found shape \(4, 4\)$"):
        SimWorld(hand, seed=0, camera_in_hand=bad)
    with pytest.raises(InputError, match=r"found shape \(3, 3\)$"):
        SimWorld(hand, seed=0, camera_in_hand=np.eye(3))


def test_a_negative_seed_is_one_line(model_o):
    with pytest.raises(InputError, match=r"^seed: expected an integer >= 0, found -1$"):
        SimWorld(model_o, seed=-1)
