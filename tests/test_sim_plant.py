"""SimPlant: the simulated hand behind the servo emulator, driven through dynamixel_sdk."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from handcli.description import load_hand
from handcli.devices.dynamixel import DynamixelHand, open_port
from handcli.devices.servo_emulator import RAD_PER_TICK, Plant
from handcli.run.virtual import SimPlant, sim_calibration
from handcli.sim.world import Mismatch, SimWorld


@pytest.fixture
def world():
    # a grasp screened to follow moves over the window: the moves below must be taken
    # (the default, unscreened grasp of this seed refuses some of them)
    return SimWorld(load_hand("model_o"), "C", seed=3, mismatch=Mismatch(screen_grasp=True))


pytestmark = pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py


def wait_until(pred, timeout=30.0):
    """Poll until pred() holds (the servos follow their goals in wall-clock time, so a
    loaded machine is slower; a generous limit, met as soon as they are there)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_plant_protocol_without_the_bus(world):
    """Pure stepping: positions follow the goal, the world follows by Gamma (eq. 16)."""
    plant = SimPlant(world)
    assert isinstance(plant, Plant)
    hand = world.hand
    right = hand.motors[1]
    x0, v0, i0 = plant.present(right.id)
    assert x0 == pytest.approx(math.pi + right.direction * world.u[0])
    assert v0 == 0.0 and i0 > 0  # the tendon carries load in the grasp
    goal = {m.id: plant.present(m.id)[0] for m in hand.motors}
    left = hand.motors[2]  # direction -1: closing lowers the raw angle
    goal[left.id] -= 0.1
    c_before = world.c.copy()
    u_left = world.u[1]
    for _ in range(300):
        plant.command(goal)
        plant.advance(0.002)
    assert plant.present(left.id)[0] == pytest.approx(goal[left.id], abs=1e-6)
    assert world.u[1] == pytest.approx(u_left + 0.1, abs=1e-6)   # u = dir * (raw - zero)
    np.testing.assert_allclose(world.true_hand.tendon_motor(world.c), world.u, atol=1e-9)
    assert np.abs(world.c - c_before).max() > 0.01
    assert world.t_ns == pytest.approx(0.6e9, abs=1e3)
    # an impossible goal stalls the motors instead of breaking the grasp
    c_now = world.c.copy()
    goal[right.id] += right.direction * 3.0
    for _ in range(100):
        plant.command(goal)
        plant.advance(0.002)
    assert plant.stalls > 0
    np.testing.assert_allclose(world.true_hand.tendon_motor(world.c), world.u, atol=1e-9)
    # it stopped short of the goal, at the edge of what the grasp allows (joint limits)
    assert abs(plant.present(right.id)[0] - goal[right.id]) > 1.0
    assert np.abs(world.c - c_now).max() > 0.05
    lim = world.true_hand.limits
    assert np.all(world.c[0::2] <= lim[0, 1]) and np.all(world.c[1::2] <= lim[1, 1] + 1e-9)


def test_dynamixel_hand_moves_the_simulated_hand(world):
    """Commands through dynamixel_sdk and the emulator reach the world; reads report it."""
    hand = world.hand
    plant = SimPlant(world)
    cal = sim_calibration(world)
    with open_port("virtual", hand.motors, plant=plant) as port, \
            DynamixelHand(port, hand.motors, cal, baud=57600) as dh:
        dh.torque(True)
        u_read, _vel, cur = dh.read()
        np.testing.assert_allclose(u_read, world.u_all, atol=RAD_PER_TICK)
        # currents are reported closing-positive for every finger (directions applied)
        assert np.all(cur[1:] > 0)
        target = world.u_all.copy()
        target[1:] += np.array([0.08, -0.05, 0.06])
        dh.command(target)
        assert wait_until(lambda: np.allclose(dh.read()[0], target, atol=2 * RAD_PER_TICK))
        # the simulated hand comes to rest where the servos say (it follows them at most
        # 10 ms behind while they move), and its truth follows eq. 16
        assert wait_until(lambda: np.allclose(world.u, target[1:], atol=RAD_PER_TICK))
        np.testing.assert_allclose(world.true_hand.tendon_motor(world.c), world.u, atol=1e-9)
        np.testing.assert_allclose(dh.read()[0], world.u_all, atol=RAD_PER_TICK)
