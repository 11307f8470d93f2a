"""The MuJoCo physics world: the model built from the YAML, grasps that hold, steps that
follow the physics, seeds exact, and an ordinary twiddle backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from handcli.description import load_hand, parse_hand  # noqa: E402
from handcli.errors import GraspError, HandDescriptionError, InputError  # noqa: E402
from handcli.logs.reader import read_log  # noqa: E402
from handcli.logs.writer import LogWriter  # noqa: E402
from handcli.model.grasp_frame import grasp_frames_of_numpy  # noqa: E402
from handcli.model.motion import gamma  # noqa: E402
from handcli.model.pom import propagate_pom  # noqa: E402
from handcli.run.backend import Backend as TwiddleBackend  # noqa: E402
from handcli.run.twiddle import record_twiddle  # noqa: E402
from handcli.sim.objects import OBJECTS, objects_for  # noqa: E402
from handcli.sim.physics.departures import measure_step  # noqa: E402
from handcli.sim.physics.mjcf import build_scene, check_hand  # noqa: E402
from handcli.sim.physics.params import PhysicsParams  # noqa: E402
from handcli.sim.physics.world import PhysicsWorld  # noqa: E402
from handcli.sim.world import NoiseModel  # noqa: E402

QUIET = NoiseModel(0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def world_c(model_o):
    """A Model O world holding the cylinder (not moved by the tests that share it)."""
    return PhysicsWorld(model_o, "C", seed=0)


def compiled(hand, obj, **kw):
    sc = build_scene(hand, OBJECTS[obj], PhysicsParams(**kw))
    m = mujoco.MjModel.from_xml_string(sc.xml)
    return sc, m, mujoco.MjData(m)


def ten_moment(m, d):
    """(ntendon, nv) dense tendon moment matrix d l / d qvel from MuJoCo's sparse ten_J."""
    out = np.zeros((m.ntendon, m.nv))
    for i in range(m.ntendon):
        a, n = m.ten_J_rowadr[i], m.ten_J_rownnz[i]
        out[i, m.ten_J_colind[a:a + n]] = d.ten_J[a:a + n]
    return out


def jid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)


# --------------------------------------------------------------------------- the model


@pytest.mark.parametrize("hand_name,obj", [("model_o", "C"), ("t42", "MC")])
def test_tendon_moment_arms_are_the_yaml_pulley_radii(hand_name, obj):
    """d l / d th by central differences of MuJoCo's tendon lengths, and its ten_J, equal
    r_p and r_d at the proximal and distal joint of the tendon's finger (0 elsewhere)."""
    hand = load_hand(hand_name)
    sc, m, d = compiled(hand, obj)
    rng = np.random.default_rng(4)
    qadr = [m.jnt_qposadr[jid(m, n)] for n in sc.joint_names]
    vadr = [m.jnt_dofadr[jid(m, n)] for n in sc.joint_names]
    h = 1e-6
    for _ in range(3):
        q = rng.uniform(0.05, 1.0, hand.d_c)
        d.qpos[qadr] = q
        mujoco.mj_forward(m, d)
        J = ten_moment(m, d)[:, vadr]
        fd = np.empty((m.ntendon, hand.d_c))
        for j in range(hand.d_c):
            length = []
            for sgn in (1.0, -1.0):
                d.qpos[qadr] = q + sgn * h * np.eye(hand.d_c)[j]
                mujoco.mj_forward(m, d)
                length.append(np.array(d.ten_length))
            fd[:, j] = (length[0] - length[1]) / (2 * h)
        expect = np.zeros((hand.n_fingers, hand.d_c))
        for f in range(hand.n_fingers):
            expect[f, 2 * f], expect[f, 2 * f + 1] = hand.r_p, hand.r_d
        np.testing.assert_allclose(fd, expect, atol=1e-9)
        np.testing.assert_allclose(J, expect, atol=1e-12)
        # and the length itself is eq. 16's r_p th_p + r_d th_d (zero at straight fingers)
        d.qpos[qadr] = q
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.ten_length, hand.r_m * hand.tendon_motor(q[None])[0],
                                   atol=1e-12)


def test_springs_limits_and_tendon_spring_match_the_yaml(model_o):
    """Joint stiffness k_p, k_d (x spring_scale) about rest angle 0, ranges from
    joint_limits, and the passive joint torques: -k th from the springs plus r T from a
    taut tendon of tension T = k_tendon (r_m u - l), none from a slack one."""
    scale, k_t = 0.5, 3.0e4
    sc, m, d = compiled(model_o, "C", spring_scale=scale, tendon_stiffness=k_t)
    for f in model_o.finger_names:
        jp, jd = jid(m, f"{f}_proximal"), jid(m, f"{f}_distal")
        assert m.jnt_stiffness[jp] == pytest.approx(scale * model_o.k_p)
        assert m.jnt_stiffness[jd] == pytest.approx(scale * model_o.k_d)
        np.testing.assert_allclose(m.jnt_range[jp], model_o.limits[0])
        np.testing.assert_allclose(m.jnt_range[jd], model_o.limits[1])
        assert m.qpos_spring[m.jnt_qposadr[jp]] == 0.0
        assert m.qpos_spring[m.jnt_qposadr[jd]] == 0.0
        assert m.jnt_limited[jp] and m.jnt_limited[jd]
    qadr = [m.jnt_qposadr[jid(m, n)] for n in sc.joint_names]
    vadr = [m.jnt_dofadr[jid(m, n)] for n in sc.joint_names]
    q = np.tile([0.4, 0.3], 3)
    d.qpos[qadr] = q
    k = np.tile([model_o.k_p, model_o.k_d], 3) * scale
    l_now = model_o.r_p * 0.4 + model_o.r_d * 0.3
    # slack tendon (u = 0 < l / r_m): the springs alone
    m.tendon_lengthspring[:, 0] = 0.0
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_passive[vadr], -k * q, atol=1e-12)
    # taut tendon: 0.5 mm of stretch on finger 0 only
    m.tendon_lengthspring[0, 0] = l_now + 0.0005
    mujoco.mj_forward(m, d)
    T = k_t * 0.0005
    expect = -k * q
    expect[0] += model_o.r_p * T
    expect[1] += model_o.r_d * T
    np.testing.assert_allclose(d.qfrc_passive[vadr], expect, atol=1e-9)


def test_fingertip_round_passes_through_the_yaml_contact(model_o, t42):
    """Sphere tips on the Model O, capsules across the pad on the T42 (split contacts);
    the YAML contact point lies on the tip's inner face."""
    for hand, kind in ((model_o, mujoco.mjtGeom.mjGEOM_SPHERE),
                       (t42, mujoco.mjtGeom.mjGEOM_CAPSULE)):
        _, m, _ = compiled(hand, objects_for(hand.name)[0])
        for f, name in enumerate(hand.finger_names):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{name}_tip")
            assert m.geom_type[g] == kind
            centre = m.geom_pos[g]
            s, t = hand.contact_st[f]
            assert np.linalg.norm(np.array([s, t, 0.0]) - centre) == pytest.approx(
                m.geom_size[g, 0])


def test_unmodellable_hand_feature_names_the_yaml_key():
    text = Path(load_hand("model_o").source).read_text(encoding="utf-8")
    bad = text.replace("proximal: [0.0, 3.0]", "proximal: [0.1, 3.0]")
    with pytest.raises(HandDescriptionError, match=r"joint_limits\.proximal"):
        check_hand(parse_hand(bad))
    bad = text.replace("contact: [0.0375, 0.0098]\n  - name: left",
                       "contact: [0.0375, -0.002]\n  - name: left")
    with pytest.raises(HandDescriptionError, match=r"fingers\[0\]\.contact"):
        PhysicsWorld(parse_hand(bad), "C")


def test_bad_settings_are_input_errors():
    with pytest.raises(InputError, match="tendon_stiffness"):
        PhysicsParams(tendon_stiffness=-1.0)
    with pytest.raises(InputError, match="timestep"):
        PhysicsParams(timestep=0.01)


# --------------------------------------------------------------------------- the grasp


@pytest.mark.parametrize("obj", objects_for("model_o"))
def test_grasp_closes_and_holds_each_object_under_gravity(model_o, obj):
    """Every fingertip presses the object, nothing else touches it, and half a second
    more of gravity moves it by less than 0.1 mm."""
    w = PhysicsWorld(model_o, obj, seed=1, noise=QUIET)
    assert np.linalg.norm(w.model.opt.gravity) == pytest.approx(9.81)
    assert 0.05 <= w.scene.object_mass <= 0.15
    cons = w.contacts()
    assert {c["finger"] for c in cons if c["tip"]} == set(range(3))
    assert all(c["tip"] for c in cons if c["force"] > 1e-3)          # no palm, no links
    assert np.all(w.tip_forces() > 0.5)
    before = w.object_in_hand
    tl = w.initial_frames(15)                                       # 0.5 s at 30 Hz
    assert [f.phase for f in tl.frames] == ["initial"] * 15
    assert np.linalg.norm(w.object_in_hand[:3, 3] - before[:3, 3]) < 1e-4
    # the truth is MuJoCo's joints, in joint_names order, inside the limits
    c = tl.frames[-1].c_true
    assert c.shape == (6,)
    assert np.all(c[0::2] > 0) and np.all(c[1::2] > 0)
    # the tag rides on the object's top
    top = w.object_in_hand[:3, 3] + w.object_in_hand[:3, 2] * 0.5 * w.object.height
    assert np.linalg.norm(w.pom_in_hand[:3, 3] - top) < 0.006


def test_t42_grasp_holds(t42):
    w = PhysicsWorld(t42, "LC", seed=0, noise=QUIET)
    assert np.all(w.tip_forces() > 0.5)
    assert w.c.shape == (4,)


def test_missing_contact_raises_grasp_error_naming_the_finger(model_o):
    with pytest.raises(GraspError, match=r"finger left:") as err:
        PhysicsWorld(model_o, "C", params=PhysicsParams(object_offset=(0.015, 0.0, 0.0)))
    assert err.value.exit_code == 5
    assert "finger right" not in str(err.value) and "finger thumb" not in str(err.value)


# --------------------------------------------------------------------------- steps


def test_twiddle_moves_the_tag_as_gamma_predicts_with_a_stiff_tendon(model_o):
    """Moving one finger at a time (stiff tendon, no noise): the tag moves in the
    direction Lambda(Gamma) predicts from the true joints, cosine > 0.8.

    A first squeeze of every finger seats the grasp: the first move after closing on the
    held object also releases the friction stored while it was held (docs/physics-world.md).
    """
    w = PhysicsWorld(model_o, "C", seed=2, noise=QUIET,
                     params=PhysicsParams(tendon_stiffness=1e6))
    assert w.step_frames(np.full(3, 0.08)).ok
    for f, sign in ((0, 1), (1, 1), (2, 1), (0, -0.5)):
        du = np.zeros(3)
        du[f] = 0.12 * sign
        c_prev, pom_prev = w.c, w.pom_in_hand
        tl = w.step_frames(du)
        assert tl.ok, tl.reason
        c_g, failed = gamma(model_o, c_prev[None], du[None], compiled=False)
        assert not failed[0]
        G = grasp_frames_of_numpy(model_o, np.concatenate([c_prev[None], c_g]))
        pred = propagate_pom(G[:1], G[1:], pom_prev)[0]
        d_pred = pred[:3, 3] - pom_prev[:3, 3]
        d_true = w.pom_in_hand[:3, 3] - pom_prev[:3, 3]
        cos = d_pred @ d_true / (np.linalg.norm(d_pred) * np.linalg.norm(d_true))
        assert cos > 0.8, (f, cos)
        assert np.linalg.norm(d_true) > 5e-4


def test_step_timeline_phases_and_clock(world_c):
    """Frames on the camera clock after the command; moving, settling, then dwell frames
    after the settled instant, which comes after rest and at least settle_s."""
    w = PhysicsWorld(world_c.hand, "C", seed=0)
    w.initial_frames()
    t0 = w.t_ns
    tl = w.step_frames(np.array([0.05, 0.03, 0.04]))
    assert tl.ok, tl.reason
    n = w.noise
    assert tl.t_command_ns == t0 + 1_000_000
    assert tl.t_settled_ns >= tl.t_command_ns + round(n.settle_s * 1e9)
    phases = [f.phase for f in tl.frames]
    assert phases[0] == "moving" and phases[-1] == "dwell"
    order = {"moving": 0, "settling": 1, "dwell": 2}
    assert [order[p] for p in phases] == sorted(order[p] for p in phases)
    for f in tl.frames:
        assert f.t_ns % n.period_ns == 0
        assert (f.phase == "dwell") == (f.t_ns > tl.t_settled_ns)
        assert (f.phase == "moving") == (f.t_ns < tl.t_command_ns + round(n.motion_s * 1e9))
    assert len(tl.usable()) == int(n.dwell_s * n.frame_rate + 1e-9)
    assert 0 < w.last_settle_s < w.params.max_settle_s
    np.testing.assert_allclose(w.u_command, w.u0 + np.array([0.05, 0.03, 0.04]))
    # currents from the tendon tension, closing positive
    assert np.all(tl.frames[-1].motor_current[w._finger_idx] > 0)


def test_same_seed_same_run_different_seed_different_grasp(model_o):
    def run(seed):
        w = PhysicsWorld(model_o, "SC", seed=seed)
        out = [w.initial_frames(2)]
        out += [w.step_frames(du) for du in ([0.05, -0.03, 0.02], [-0.02, 0.04, 0.01])]
        return w, out

    a, ta = run(3)
    b, tb = run(3)
    np.testing.assert_array_equal(a.c0, b.c0)
    for x, y in zip(ta, tb, strict=True):
        assert x.ok == y.ok
        for f, g in zip(x.frames, y.frames, strict=True):
            assert f.t_ns == g.t_ns and f.phase == g.phase
            np.testing.assert_array_equal(f.c_true, g.c_true)
            np.testing.assert_array_equal(f.tag_in_camera, g.tag_in_camera)
            np.testing.assert_array_equal(f.motor_current, g.motor_current)
    c, _ = run(4)
    assert np.max(np.abs(c.c0 - a.c0)) > 1e-4


def test_refused_move_leaves_the_state_unchanged(model_o):
    """Opening every finger by 0.5 rad drops the object: refused with the reason, and the
    world is as it was (a move after it equals the same move without the refusal)."""
    a = PhysicsWorld(model_o, "C", seed=5, noise=QUIET)
    b = PhysicsWorld(model_o, "C", seed=5, noise=QUIET)
    c0, pom0, t0, uc0 = a.c, a.pom_in_hand, a.t_ns, a.u_command.copy()
    tl = a.step_frames(np.full(3, -0.5))
    assert not tl.ok and tl.frames == []
    assert "lost the object" in tl.reason or "drop" in tl.reason
    assert a.refused == 1
    np.testing.assert_array_equal(a.c, c0)
    np.testing.assert_array_equal(a.pom_in_hand, pom0)
    np.testing.assert_array_equal(a.u_command, uc0)
    assert a.t_ns == t0
    du = np.array([0.04, 0.02, -0.03])
    ta, tb = a.step_frames(du), b.step_frames(du)
    assert ta.ok and tb.ok
    np.testing.assert_allclose(a.c, b.c, atol=1e-12)
    np.testing.assert_allclose(a.pom_in_hand, b.pom_in_hand, atol=1e-12)
    assert [f.t_ns for f in ta.frames] == [f.t_ns for f in tb.frames]


def test_departures_are_measured_and_small_for_a_small_move(world_c):
    w = PhysicsWorld(world_c.hand, "C", seed=0, noise=QUIET)
    tl, dep = measure_step(w, np.array([0.06, 0.04, 0.05]))
    assert tl.ok and dep is not None
    assert dep.roll_mm.shape == (3,) and np.all(np.isfinite(dep.roll_mm))
    assert np.all(dep.slide_mm <= dep.roll_mm + 1.0)
    assert 0.0 < dep.stretch_fraction < 1.0
    # the contact sits on the round within a radius-and-a-half of the YAML point
    assert np.all(dep.contact_offset_mm < 1.5e3 * w.scene.tip_radius)
    # knowing the tendon take-up explains most of Gamma's miss
    assert dep.gamma_stretch_miss_rad < dep.gamma_miss_rad
    assert dep.lambda_miss_mm < dep.tag_move_mm + 1.0


# --------------------------------------------------------------------------- backend


def test_records_an_ordinary_twiddle_log(tmp_path, model_o):
    """record_twiddle drives the physics world like any backend; read_log reads it back."""
    w = PhysicsWorld(model_o, "C", seed=0)
    assert isinstance(w, TwiddleBackend)
    path = tmp_path / "phys.mcap"
    hand_yaml = Path(model_o.source).read_text(encoding="utf-8")
    rng = np.random.default_rng(7)
    with LogWriter(path, hand_yaml=hand_yaml, sim_model=w.sim_model(),
                   metadata={"backend": "physics"}) as writer:
        summary = record_twiddle(w, writer, steps=3, amplitude=0.15, rng=rng)
    assert summary.steps_done == 3
    log = read_log(path)
    steps = log.steps()
    assert len(steps) == 3
    for s in steps:
        assert s.settled
        assert len(s.frames_t) == 9
        assert s.truth is not None and s.truth.shape == (6,)
    np.testing.assert_allclose(steps[-1].u[model_o.finger_columns], w.u_command, atol=1e-12)
    np.testing.assert_allclose(steps[-1].truth, w.c, atol=1e-12)
