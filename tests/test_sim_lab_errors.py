"""The model world's lab errors: per-finger parameters, contact points, motor zeros, the
camera-to-hand calibration and unscreened grasps, each as declared in docs/simulator.md.

Oracles: the declared distributions (many draws), the documented seed streams, the
world's own true state (what it reports = truth + the declared error), Gamma of the
true hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from handcli.errors import InputError
from handcli.model import se3
from handcli.model.grasps import sample_grasps
from handcli.run.config import Config, load_config
from handcli.sim.objects import OBJECTS
from handcli.sim.world import RAD_PER_TICK, Mismatch, SimWorld


def test_defaults_are_a_labs(model_o):
    m = Mismatch()
    assert (m.pulley_rel, m.spring_rel, m.per_finger, m.contact_sigma) == (0.02, 0.10, True,
                                                                          0.003)
    assert (m.motor_zero_sigma, m.camera_pos_error, m.camera_rot_error_deg) == (0.02, 0.001,
                                                                                0.5)
    assert m.screen_grasp is False
    n = Mismatch.none()
    assert n.pulley_rel == n.spring_rel == n.contact_sigma == n.motor_zero_sigma == \
        n.camera_pos_error == n.camera_rot_error_deg == 0.0
    assert n.screen_grasp      # the exact-model world of before
    # the configuration tree carries every field, with the same defaults
    assert Config().world.mismatch == m


def test_per_finger_statistics(model_o):
    """Each finger's factors are 1 + N(0, rel) independently; contacts N(0, 3 mm)."""
    rng = np.random.default_rng(1)
    m = Mismatch()
    hs = [m.apply(model_o, rng) for _ in range(2000)]
    rp = np.array([h.r_p / model_o.r_p - 1 for h in hs])          # (2000, F)
    kd = np.array([h.k_d / model_o.k_d - 1 for h in hs])
    cs = np.array([h.contact_st - model_o.contact_st for h in hs]).reshape(2000, -1)
    assert rp.shape == (2000, 3)
    np.testing.assert_allclose(rp.std(axis=0), 0.02, rtol=0.06)
    np.testing.assert_allclose(kd.std(axis=0), 0.10, rtol=0.06)
    np.testing.assert_allclose(cs.std(axis=0), 0.003, rtol=0.07)
    # the fingers' factors are independent of each other
    corr = np.corrcoef(rp.T)[np.triu_indices(3, 1)]
    assert np.max(np.abs(corr)) < 0.08, corr


def test_motor_zero_errors_offset_what_the_world_reports(model_o):
    """u0, u_command and the motor readings are the true positions plus one fixed error
    per finger motor; a move turns the true motor by the commanded increment."""
    w = SimWorld(model_o, "C", seed=3)
    e = w.motor_zero_error
    assert e.shape == (3,) and np.all(e != 0)
    np.testing.assert_allclose(w.u0, w.u0_true + e, atol=1e-15)
    np.testing.assert_allclose(w.u0_true, w.true_hand.tendon_motor(w.c0), atol=1e-15)
    first = w.initial_frames()
    fi = model_o.finger_columns
    pos = first.frames[-1].motor_position[fi]
    np.testing.assert_array_less(np.abs(pos - (w.u + e)), RAD_PER_TICK / 2 + 1e-12)
    u_true0 = w.u.copy()
    du = np.array([0.05, -0.04, 0.03])
    tl = w.step_frames(du)
    assert tl.ok
    np.testing.assert_allclose(tl.u_command[fi], w.u0 + du, atol=1e-15)
    # the true motors moved by du (plus the motor noise), the same error stays
    assert np.all(np.abs(w.u - u_true0 - du) < 6 * w.noise.motor_sigma)
    pos = tl.frames[-1].motor_position[fi]
    np.testing.assert_array_less(np.abs(pos - (w.u + e)), RAD_PER_TICK / 2 + 1e-12)
    # and eq. 16 of the true hand holds for the TRUE positions
    np.testing.assert_allclose(w.true_hand.tendon_motor(w.c), w.u, atol=1e-9)


def test_motor_zero_error_statistics(t42):
    e = np.array([SimWorld(t42, "MC", seed=s).motor_zero_error for s in range(200)])
    assert abs(e.std() / 0.02 - 1) < 0.12 and abs(e.mean()) < 0.004


def test_the_reported_camera_is_off_by_the_declared_error(model_o):
    """1 mm and 0.5 degree, in a direction and about an axis from the seed; the tags
    are seen with the true camera."""
    axes = []
    for seed in range(5):
        w = SimWorld(model_o, "C", seed=seed)
        rel = se3.inv(w.camera_in_hand_true) @ w.camera_in_hand        # in the camera
        np.testing.assert_allclose(rel, w.camera_error, atol=1e-12)
        assert np.linalg.norm(rel[:3, 3]) == pytest.approx(0.001, abs=1e-12)
        ang = se3.geodesic_angle(np.eye(3)[None], rel[None, :3, :3])[0]
        assert ang == pytest.approx(math.radians(0.5), abs=1e-12)
        axes.append(se3.rotvec_from_matrix(rel[None, :3, :3])[0] / ang)
        np.testing.assert_allclose(w.tag_in_camera_true(),
                                   se3.inv(w.camera_in_hand_true) @ w.pom_in_hand,
                                   atol=1e-15)
        model = w.sim_model()
        np.testing.assert_allclose(model["reported"]["camera_in_hand"], w.camera_in_hand)
        np.testing.assert_allclose(model["true"]["camera_in_hand"], w.camera_in_hand_true)
        assert model["true"]["camera_error"]["position_m"] == pytest.approx(0.001)
        assert model["true"]["camera_error"]["rotation_deg"] == pytest.approx(0.5)
    # a different axis per seed
    assert np.min(np.abs(np.array(axes) @ np.array(axes).T - np.eye(5)) + np.eye(5)) < 0.99
    # observed through the reported camera, the POM is off by about 1 mm plus the
    # rotation's lever (0.5 degree at ~0.25 m): a few mm
    w = SimWorld(model_o, "C", seed=0)
    seen = w.camera_in_hand @ w.tag_in_camera_true()
    d = np.linalg.norm(seen[:3, 3] - w.pom_in_hand[:3, 3])
    assert 0.0005 < d < 0.001 + 0.3 * math.radians(0.5) + 1e-4


def test_errors_can_be_switched_off_one_by_one(model_o):
    w = SimWorld(model_o, "C", seed=1, mismatch=Mismatch(motor_zero_sigma=0.0))
    np.testing.assert_array_equal(w.u0, w.u0_true)
    assert not np.array_equal(w.camera_in_hand, w.camera_in_hand_true)
    w = SimWorld(model_o, "C", seed=1, mismatch=Mismatch(camera_pos_error=0.0,
                                                         camera_rot_error_deg=0.0))
    np.testing.assert_array_equal(w.camera_in_hand, w.camera_in_hand_true)
    assert np.all(w.u0 != w.u0_true)
    # the other streams do not move: the grasp and the true hand are the same
    a = SimWorld(model_o, "C", seed=1)
    np.testing.assert_array_equal(a.c0, w.c0)
    np.testing.assert_array_equal(a.true_hand.r_p, w.true_hand.r_p)


def test_the_grasp_is_the_first_sampled_without_a_move_test(model_o, t42):
    """No screening by the twiddles to come: the grasp is the first that sample_grasps
    gives for the object on the true hand, from the grasp stream of the documented seed
    split (SeedSequence([seed, object index]).spawn(4)[1]), with its move test off."""
    for hand, obj in ((model_o, "C"), (model_o, "TTP"), (t42, "LC")):
        for seed in range(4):
            w = SimWorld(hand, obj, seed=seed)
            assert w.grasp_probe_failures == -1
            ss = np.random.SeedSequence([seed, list(OBJECTS).index(obj)])
            g_rng = np.random.default_rng(ss.spawn(4)[1])
            c = sample_grasps(w.true_hand, g_rng, 1, width=w.object.grasp_width,
                              test_move=0.0)[0]
            np.testing.assert_array_equal(w.c0, c)
    # the screened world picks among 16 candidates one that survives its probes
    s = SimWorld(model_o, "C", seed=0, mismatch=Mismatch(screen_grasp=True))
    assert s.grasp_probe_failures >= 0


def test_idealised_is_the_world_before(model_o):
    """One factor per hand, 0.5 mm contacts, exact calibration, screened grasp."""
    w = SimWorld(model_o, "TP", seed=2, mismatch=Mismatch.idealised())
    assert all(np.ndim(getattr(w.true_hand, k)) == 0 for k in ("r_m", "r_p", "k_d"))
    np.testing.assert_array_equal(w.u0, w.u0_true)
    np.testing.assert_array_equal(w.camera_in_hand, w.camera_in_hand_true)
    assert w.grasp_probe_failures >= 0
    assert np.max(np.abs(w.true_hand.contact_st - model_o.contact_st)) < 0.003


def test_sim_model_records_the_lab_errors(model_o):
    w = SimWorld(model_o, "DC", seed=4)
    m = w.sim_model()
    assert m["mismatch"] == Mismatch().to_dict()
    t = m["true"]
    assert len(t["r_p"]) == 3 and len(t["k_d"]) == 3
    np.testing.assert_allclose(t["r_p"], w.true_hand.r_p)
    np.testing.assert_allclose(t["motor_zero_error"], w.motor_zero_error)
    np.testing.assert_allclose(np.array(m["reported"]["u0"]) - np.array(t["u0"]),
                               w.motor_zero_error, atol=1e-12)
    assert m["grasp_probe_failures"] == -1


def test_bad_mismatch_values(model_o):
    with pytest.raises(InputError, match="motor_zero_sigma"):
        Mismatch(motor_zero_sigma=-0.1)
    with pytest.raises(InputError, match="camera_rot_error_deg"):
        Mismatch(camera_rot_error_deg=float("nan"))
    with pytest.raises(InputError, match="per_finger"):
        Mismatch(per_finger=1)
    with pytest.raises(InputError, match=r"world\.mismatch\.contact_sigma"):
        load_config(None, {"world.mismatch.contact_sigma": 1.0})
    cfg = load_config(None, {"world.mismatch.screen_grasp": True,
                             "world.mismatch.motor_zero_sigma": 0.0})
    assert cfg.world.mismatch.screen_grasp and cfg.world.mismatch.motor_zero_sigma == 0.0
