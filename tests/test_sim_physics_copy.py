"""A deep copy of the physics world is a second, independent world in the same state
(what benchmarks/table2.py needs to run both controllers from one grasp and estimate).

Oracles: the original world itself (the copy's next step against the original's, for
the same move, bit for bit) and a snapshot of the original taken before the copy was
moved (unchanged afterwards)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

pytest.importorskip("mujoco")

from handcli.sim.physics.world import PhysicsWorld


def _frames(tl) -> list:
    """Every number a step's frames carry, for an exact comparison."""
    out = [tl.ok, tl.reason, tl.t_command_ns, tl.t_settled_ns, tl.t_end_ns,
           np.asarray(tl.u_command).tolist()]
    for f in tl.frames:
        out.append((f.t_ns, f.phase,
                    None if f.tag_in_camera is None else f.tag_in_camera.tolist(),
                    None if f.palm_in_camera is None else f.palm_in_camera.tolist(),
                    f.c_true.tolist(), f.motor_position.tolist(), f.motor_velocity.tolist(),
                    f.motor_current.tolist()))
    return out


def _state(w: PhysicsWorld) -> list:
    """The world's state: MuJoCo's, the motors', the clocks and the noise generator's."""
    return [w.data.qpos.tolist(), w.data.qvel.tolist(), w.data.qacc_warmstart.tolist(),
            w.data.time, w.model.tendon_lengthspring.tolist(), w.u.tolist(),
            w.u_command.tolist(), w.t_ns, w._t_phys, w._frame_k, w.refused,
            list(w.settle_times_s), w.pom_in_hand.tolist(),
            repr(w.rng.bit_generator.state)]


@pytest.fixture
def moved_world(model_o) -> PhysicsWorld:
    """A Model O world on the cylinder after two accepted moves (velocities, warm start
    and settle history are not those of a fresh grasp)."""
    w = PhysicsWorld(model_o, "C", seed=3)
    for du in ([0.05, 0.05, 0.05], [-0.03, 0.04, 0.0]):
        assert w.step_frames(du).ok
    return w


def test_a_copy_steps_as_the_original_bit_for_bit(moved_world):
    a = moved_world
    b = copy.deepcopy(a)
    assert b.model is not a.model and b.data is not a.data and b.rng is not a.rng
    assert _state(b) == _state(a)
    for du in ([0.08, -0.04, 0.02], [-0.05, 0.02, 0.06]):
        ta, tb = copy.deepcopy(a).step_frames(du), b.step_frames(du)
        assert ta.ok and tb.ok
        assert _frames(tb) == _frames(ta)
        a_next = copy.deepcopy(a)
        a_next.step_frames(du)
        a = a_next
        assert _state(b) == _state(a)


def test_moving_the_copy_leaves_the_original_as_it_was(moved_world):
    a = moved_world
    before = _state(a)
    b = copy.deepcopy(a)
    assert b.step_frames([0.1, 0.1, -0.05]).ok
    b.model.tendon_lengthspring[:] += 1e-3        # even a direct edit of the copy's model
    assert _state(b) != before
    assert _state(a) == before
    # and the original then steps as a copy of it taken before the copy moved
    c = copy.deepcopy(a)
    assert _frames(a.step_frames([0.02, 0.0, 0.03])) == _frames(c.step_frames(
        [0.02, 0.0, 0.03]))
