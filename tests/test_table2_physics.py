"""benchmarks/table2.py in the physics world: the write pipeline of one letter trial
on a MuJoCo world (tiny settings), write's refusal of an estimate that is not
converged, and the SE(3) goals reached by driving a copy of the world.

Oracles: the physics world's own true POM after the trial (the last waypoint's true
error recomputed from it), the status the estimate reports, and a replay of the
driven goal's move on another copy of the world."""

from __future__ import annotations

import argparse
import copy
import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from handcli.model.se3 import geodesic_angle
from handcli.sim.physics.world import PhysicsWorld

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def table2():
    sys.path.insert(0, str(BENCH))
    try:
        yield importlib.import_module("table2")
    finally:
        sys.path.remove(str(BENCH))


def _args(**kw) -> argparse.Namespace:
    a = dict(seed=0, object="C", window=1.0, particles=200, tol=3e-4, height=0.012,
             place="auto", regrasps=0, oracle_weights="0.02", world="physics",
             force=False, max_steps=4)
    a.update(kw)
    return argparse.Namespace(**a)


def test_a_physics_letter_trial_writes_by_the_estimate_and_measures_the_true_pom(table2):
    """--force: write on the (unconverged) estimate; every waypoint has an outcome and
    the last one's true error is the distance from its goal to the world's true POM."""
    a = _args(force=True)
    seed, grasp, outcomes = table2.write_trial("I", 0, "dls", a)
    assert seed == 0 and isinstance(grasp.backend, PhysicsWorld)
    assert grasp.estimate.status in ("converged", "not_converged", "model_mismatch")
    n = len(grasp.placement.waypoints) if grasp.placement is not None else None
    assert n is None or len(outcomes) == n
    assert outcomes and all(o.true_error_m is not None for o in outcomes)
    last = outcomes[-1]
    truth = grasp.backend.pom_in_hand
    assert last.true_error_m == pytest.approx(
        float(np.linalg.norm(last.goal_in_hand[:3, 3] - truth[:3, 3])), abs=1e-15)
    # the loop's own error is from the perceived POM, not the truth
    assert any(o.perceived_error_m != o.true_error_m for o in outcomes)


def test_write_refuses_an_estimate_that_is_not_converged_in_the_physics_world(table2):
    """Four twiddles with 200 particles do not converge; without --force the trial is
    refused and the status the estimate reported is recorded."""
    r = table2.letter_run(("I", 0, "dls", _args()))
    assert r["refused"] is not None and "not writing on it" in r["refused"]
    assert r["status"] in ("not_converged", "model_mismatch")


def test_a_driven_se3_goal_is_where_a_copy_of_the_world_went_and_the_world_stays(table2,
                                                                                  model_o):
    world = PhysicsWorld(model_o, "C", seed=1)
    before = (world.c.tolist(), world.pom_in_hand.tolist(), world.u_command.tolist(),
              world.t_ns, repr(world.rng.bit_generator.state))
    probe = copy.deepcopy(world)
    rng = np.random.default_rng(7)
    replay = copy.deepcopy(rng)
    goal = table2._driven_goal(rng, world)
    assert goal is not None
    assert (world.c.tolist(), world.pom_in_hand.tolist(), world.u_command.tolist(),
            world.t_ns, repr(world.rng.bit_generator.state)) == before
    p0 = world.pom_in_hand
    assert np.all(np.abs(goal[:3, 3] - p0[:3, 3]) <= 0.005)
    assert float(geodesic_angle(goal[:3, :3], p0[:3, :3])) <= 0.2
    # the goal is the true POM after one of the drawn moves, replayed on another copy
    hits = []
    for _ in range(50):
        w = copy.deepcopy(probe)
        if w.move(replay.uniform(-0.4, 0.4, 3)):
            hits.append(w.pom_in_hand)
            if np.array_equal(hits[-1], goal):
                break
    assert np.array_equal(hits[-1], goal)


def test_the_se3_oracle_is_not_run_in_the_physics_world(table2):
    """An SE(3) trial in the physics world: no oracle answers (it would search with the
    model's Gamma), a status for its estimate after at most --max-steps twiddles, and
    outcomes for both goal kinds."""
    r = table2.se3_run((0, ["dls"], _args(max_steps=2)))
    assert r["grasp_error"] is None and r["oracle"] == {} and r["oracle_check"] == []
    assert r["status"] in ("converged", "not_converged", "model_mismatch")
    assert 1 <= r["iterations"] <= 2
    assert set(r["outcomes"]["paper"]) == {"dls"}
    assert r["skipped"] == 1 or set(r["outcomes"]["reachable"]) == {"dls"}
