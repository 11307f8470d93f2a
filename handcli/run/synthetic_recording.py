"""A lab-style CSV recording made in a simulated world, with the truth beside it.

For testing and documenting ``log import`` -> ``calibrate hand --from-log`` ->
``predict``: the model world (:class:`handcli.sim.world.SimWorld`, whose physics is
Gamma of a TRUE hand) or the physics world (:class:`handcli.sim.physics.world.
PhysicsWorld`, a MuJoCo hand built from the TRUE hand) twiddles continuously (the
hand never waits to settle), a "tracker" samples the object's pose at ``rate`` Hz in
its own frame, and the motors are read back at ``motor_rate`` Hz in Dynamixel ticks
(held between readings), with a sign and a zero offset per motor, as the public T42
recordings are laid out:
``time tx ty tz rx ry rz`` (UNIX s, m, rad; R = Rz Ry Rx) and one column per motor.

``python -m handcli.run.synthetic_recording OUT.csv [--hand t42] [--seconds 90]``
writes one and prints the truth as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.description import load_hand
from handcli.errors import GraspError
from handcli.model import se3
from handcli.model.hand import HandModel
from handcli.run.config import WorldSettings
from handcli.run.policy import random_twiddle
from handcli.run.worlds import make_world
from handcli.sim.world import Mismatch, NoiseModel

Array = NDArray[np.float64]
TICKS_PER_TURN = 4096
UNIX_START_S = 1_700_000_000.0


MAX_REFUSED = 50
"""Moves refused in a row (the world would lose the grasp) before a recording gives up."""


@dataclass
class SyntheticRecording:
    """The CSV text and the truth it was made from.

    truth: camera_in_hand (the tracker frame in the hand frame, 4x4), c0, u0 (rad from
    the true zero), pom_in_grasp, motor_zero_ticks, motor_sign, the true hand.
    """

    csv_text: str
    truth: dict[str, Any]
    true_hand: HandModel
    rows: int


def euler_xyz_from_matrix(R: Array) -> Array:
    """(N, 3) extrinsic x-y-z Euler angles (R = Rz(c) Ry(b) Rx(a)) of (N, 3, 3), rad."""
    a = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    b = np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))
    c = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.stack([a, b, c], axis=1)


def true_hand_of(hand: HandModel, lean: float = 0.0, r_m_factor: float = 1.0,
                 contact_shift: tuple[float, float] = (0.0, 0.0),
                 link_factor: float = 1.0) -> HandModel:
    """A 'true' hand differing from the description: every finger leaning ``lean`` rad
    further outward, r_m scaled, every contact shifted [along, inward] (m), the
    proximal link scaled."""
    up = np.cos(lean) * hand.up - np.sin(lean) * hand.inward
    inward = np.sin(lean) * hand.up + np.cos(lean) * hand.inward
    return hand.replace(up=up, inward=inward, r_m=hand.r_m * r_m_factor,
                        contact_st=hand.contact_st + np.asarray(contact_shift),
                        link_proximal=hand.link_proximal * link_factor)


def make_recording(true_hand: HandModel, *, seconds: float = 90.0, rate: float = 100.0,
                   motor_rate: float = 16.0, seed: int = 0, amplitude: float = 0.08,
                   window: float = 0.35, move_s: float = 0.4,
                   tag_pos_sigma: float = 0.0003, tag_rot_sigma: float = 0.004,
                   zero_ticks: tuple[int, ...] | None = None,
                   sign: tuple[int, ...] | None = None, dead_zone: float = 0.0,
                   stick_slip: float = 0.0, rolling: float = 0.0, world: str = "model"
                   ) -> SyntheticRecording:
    """Twiddle the model world of ``true_hand`` continuously for ``seconds`` and lay the
    samples out as a lab's CSV (see the module docstring).

    Args:
        amplitude: largest motor move per twiddle, rad; window: how far from the
            grasp's motor positions the twiddles may go, rad; move_s: each twiddle
            takes this long and the next starts at once.
        zero_ticks, sign: per finger motor, the reading at the true zero and the
            direction (default 2048 + 300 k and alternating signs).
        world: "model" (the paper's motion model of ``true_hand``) or "physics" (the
            MuJoCo hand built from ``true_hand``: stretching tendons, rolling and
            sliding contacts, gravity; needs the physics extra).

    Departures from the paper's model (all 0 by default), to see what ``predict``
    shows for each (docs/recorded-data.md):

        dead_zone: rad of motor shaft; the reading runs dead_zone / 2 ahead of the
            tendon in the direction of the motor's last move (backlash: after a
            reversal the reading turns by dead_zone before the hand moves).
        stick_slip: m; the object's recorded pose holds until the model's pose has
            moved this far from it, then jumps there (the object sticks, then slips).
        rolling: rad of object rotation in the grasp (about the tracked frame's x
            axis, with a 10 mm rolling radius along its y axis) per rad of mean motor
            travel: the object is not fixed in the grasp frame (eq. 6).
    """
    F = true_hand.n_fingers
    zero_ticks = zero_ticks or tuple(2048 + 300 * k for k in range(F))
    sign = sign or tuple(1 if k % 2 == 0 else -1 for k in range(F))
    noise = NoiseModel(tag_pos_sigma=tag_pos_sigma, tag_rot_sigma=tag_rot_sigma,
                       motor_sigma=0.0, frame_rate=rate, settle_s=move_s, motion_s=move_s,
                       dwell_s=0.0)
    sim: Any = make_world(true_hand, WorldSettings(kind=world, noise=noise,
                                                   mismatch=Mismatch.none()),
                          seed, window=window, palm_tag=False)
    rng = np.random.default_rng(seed + 1000)
    t, poses, motors = [], [], []
    first = sim.initial_frames(3)
    for fr in first.frames:
        t.append(fr.t_ns)
        poses.append(fr.tag_in_camera)
        motors.append(np.asarray(fr.motor_position, float)[true_hand.finger_columns])
    end_ns = int(seconds * 1e9)
    refused = 0
    while t[-1] < end_ns:
        du = random_twiddle(rng, sim.u0, sim.u_command, amplitude, window)
        tl = sim.step_frames(du)
        if not tl.ok:
            refused += 1
            if refused >= MAX_REFUSED:
                raise GraspError(
                    f"recording: expected the {world} world to take a move, found "
                    f"{refused} refused in a row at {t[-1] * 1e-9:.1f} s, motors "
                    f"{np.round(sim.u_command - sim.u0, 3).tolist()} rad from the "
                    f"grasp's (a smaller window or amplitude keeps the grasp)")
            continue
        refused = 0
        for fr in tl.frames:
            if fr.tag_in_camera is None:
                continue
            t.append(fr.t_ns)
            poses.append(fr.tag_in_camera)
            motors.append(np.asarray(fr.motor_position, float)[true_hand.finger_columns])
    T = np.array(t, dtype=np.int64)
    Z = np.array(poses)
    U = np.array(motors)
    if rolling:
        ang = rolling * np.mean(U - U[0], axis=1)
        roll = se3.make_pose(se3.matrix_from_rotvec(ang[:, None] * [1.0, 0.0, 0.0]),
                             ang[:, None] * [0.0, 0.01, 0.0])
        Z = Z @ roll
    if stick_slip:
        held = Z[0]
        for i in range(len(Z)):
            if np.linalg.norm(Z[i, :3, 3] - held[:3, 3]) > stick_slip:
                held = Z[i]
            else:
                Z[i] = held
    if dead_zone:
        direction = np.zeros(F)
        shown = U.copy()
        for i in range(1, len(U)):
            moved = np.sign(U[i] - U[i - 1])
            direction = np.where(moved != 0, moved, direction)
            shown[i] = U[i] + 0.5 * dead_zone * direction
        U = shown
    # motor read-back at motor_rate: the reading taken at the first sample of each
    # motor period, held until the next
    period = round(1e9 / motor_rate)
    slot = (T - T[0]) // period
    first_of_slot = np.r_[0, np.flatnonzero(np.diff(slot)) + 1]
    held = np.repeat(first_of_slot, np.diff(np.r_[first_of_slot, len(T)]))
    ticks = np.round(np.asarray(sign)[None] * U[held] / (2 * math.pi / TICKS_PER_TURN)
                     + np.asarray(zero_ticks)[None]).astype(np.int64)
    eul = euler_xyz_from_matrix(Z[:, :3, :3])
    names = list(true_hand.finger_motor)
    lines = ["time,tx,ty,tz,rx,ry,rz," + ",".join(f"motor_{n}" for n in names)]
    ts = UNIX_START_S + T * 1e-9
    for i in range(len(T)):
        p = Z[i, :3, 3]
        lines.append(f"{ts[i]:.6f},{p[0]:.7f},{p[1]:.7f},{p[2]:.7f},{eul[i, 0]:.7f},"
                     f"{eul[i, 1]:.7f},{eul[i, 2]:.7f}," + ",".join(str(int(v))
                                                                  for v in ticks[i]))
    truth = {
        "camera_in_hand": sim.camera_in_hand.tolist(),
        "c0": sim.c0.tolist(), "u0": sim.u0.tolist(),
        "world": world,
        "motor_zero_ticks": list(zero_ticks), "motor_sign": list(sign),
        "motor_names": names, "seconds": float((T[-1] - T[0]) * 1e-9), "rate_hz": rate,
        "motor_rate_hz": motor_rate, "r_m": true_hand.r_m,
        "link_proximal": true_hand.link_proximal,
        "contact_st": true_hand.contact_st.tolist(),
        "departures": {"dead_zone_rad": dead_zone, "stick_slip_m": stick_slip,
                       "rolling_rad_per_rad": rolling},
    }
    if world == "model":
        truth["pom_in_grasp"] = sim.pom_in_grasp.tolist()
    return SyntheticRecording("\n".join(lines) + "\n", truth, true_hand, len(T))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--hand", default="t42")
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lean", type=float, default=0.0,
                    help="the true fingers lean this much further outward, rad")
    ap.add_argument("--r-m-factor", type=float, default=1.0,
                    help="the true motor pulley is this much larger")
    ap.add_argument("--pos-sigma", type=float, default=0.0003, help="tracker noise, m")
    ap.add_argument("--rot-sigma", type=float, default=0.004, help="tracker noise, rad")
    ap.add_argument("--window", type=float, default=0.35, help="motor range, +-rad")
    ap.add_argument("--amplitude", type=float, default=0.08, help="largest move, rad")
    ap.add_argument("--world", choices=("model", "physics"), default="model",
                    help="the world the recording is made in")
    for name in ("dead-zone", "stick-slip", "rolling"):
        ap.add_argument(f"--{name}", type=float, default=0.0,
                        help="a departure from the model (see make_recording)")
    a = ap.parse_args(argv)
    hand = load_hand(a.hand)
    rec = make_recording(true_hand_of(hand, a.lean, a.r_m_factor), seconds=a.seconds,
                         seed=a.seed, tag_pos_sigma=a.pos_sigma, tag_rot_sigma=a.rot_sigma,
                         window=a.window, amplitude=a.amplitude, dead_zone=a.dead_zone,
                         stick_slip=a.stick_slip, rolling=a.rolling, world=a.world)
    with open(a.out, "w", encoding="utf-8") as fh:
        fh.write(rec.csv_text)
    json.dump({"rows": rec.rows, **rec.truth}, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
