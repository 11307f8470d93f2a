"""Table 2 reproduction (handwriting "I", "J", "R" and random SE(3) waypoints), in simulation.

Runs on a simple internal loop for now (not yet the full simulator + particle filter):

* true hand: the Model O with its pulley radii r_p, r_d and spring constants k_p, k_d
  each off from nominal by a random factor in 1 +- ``--mismatch`` (default 5 %), drawn
  per trial; the controller uses the nominal hand.
* grasp: fresh per trial, ``sample_grasps(true hand, width 34 mm)`` (the cylinder "C"),
  the first candidate with every joint in [0.3, 1.0] rad; POM 50 mm above the grasp
  centre (the tag on the top of the 100 mm cylinder), axes of the grasp frame.
* estimate: the true configuration plus N(0, ``--est-sigma``) rad per joint (default
  0.02 rad, a converged filter); tracking: the estimate propagated by Gamma on the
  nominal hand after each move (open-loop dead reckoning, a stand-in for the
  100-particle tracker, which would do better).
* perception: true POM + N(0, ``--tag-sigma`` m) per axis and N(0, ``--tag-rot-sigma``)
  rad rotation per look (defaults 0.1 mm, 0.002 rad: a few averaged frames).
* execution: the commanded move plus N(0, ``--motor-sigma``) rad per motor (default
  0.002 rad, about 1.3 encoder ticks).
* safe window: u0 +- 1.0 rad per finger motor.
* letters: height 18 mm, 6 mm spacing (12 mm on the long edge of the "J"), centred on
  the POM in the plane normal to the hand's z axis; tol 0.2 mm, maxIter 10.
* SE(3): 30 trials, each a fresh grasp and one waypoint within +-5 mm and +-0.2 rad
  roll and pitch (hand x and y axes) of the POM. "paper": the goal is drawn at random
  as in the paper; with three motors most such 5-D goals are not reachable at all, so
  the controller's least-squares compromise is what is measured (no reachability
  check). "reachable": the goal is the true POM after a random motor move within
  +-0.4 rad, kept when inside the same ranges.

Errors are TRUE errors (the simulated POM against the waypoint), not the loop's
noisy belief. Iterations are moves per waypoint. Unreachable waypoints (predicted
before moving and skipped) count with their error at the time they were skipped.

    python benchmarks/table2.py [--trials 5] [--se3-trials 30] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass

import numpy as np

from handcli.control.controller import ROT_WEIGHT, reach
from handcli.control.letters import lay_in_plane, letter_waypoints
from handcli.model.grasp_frame import grasp_frame
from handcli.model.grasps import sample_grasps
from handcli.model.hand import HandModel, load_hand
from handcli.model.kinematics import contacts
from handcli.model.motion import gamma
from handcli.model.pom import lambda_pom
from handcli.model.se3 import geodesic_angle, make_pose, matrix_from_rotvec

PAPER = {"I": (0.73, 4.2), "J": (1.02, 6.1), "R": (0.96, 7.1), "SE3": (1.9, 0.09)}


@dataclass
class Noise:
    mismatch: float = 0.05
    est_sigma: float = 0.02
    tag_sigma: float = 1e-4
    tag_rot_sigma: float = 0.002
    motor_sigma: float = 0.002
    window: float = 1.0


class Plant:
    """Internal stand-in for the simulator: the true hand, noisy eyes and motors."""

    def __init__(self, nominal: HandModel, rng: np.random.Generator, noise: Noise) -> None:
        f = 1.0 + rng.uniform(-noise.mismatch, noise.mismatch, 4)
        self.true = nominal.replace(r_p=nominal.r_p * f[0], r_d=nominal.r_d * f[1],
                                    k_p=nominal.k_p * f[2], k_d=nominal.k_d * f[3])
        self.nominal, self.rng, self.noise = nominal, rng, noise
        cands = sample_grasps(self.true, rng, 64, width=0.034)
        mid = np.all((cands >= 0.3) & (cands <= 1.0), axis=1)
        self.c = (cands[mid] if mid.any() else cands)[0].copy()
        G = grasp_frame(contacts(self.true, self.c[None]))[0]
        self.pom = make_pose(G[:3, :3], G[:3, 3] + [0.0, 0.0, 0.05])
        self.u = self.true.tendon_motor(self.c)
        self.u0 = self.u.copy()
        self.c_est = self.c + rng.normal(0.0, noise.est_sigma, self.c.shape)
        self.refused = 0

    def perceive(self) -> np.ndarray:
        n = self.noise
        R = matrix_from_rotvec(self.rng.normal(0.0, n.tag_rot_sigma, 3)) @ self.pom[:3, :3]
        return make_pose(R, self.pom[:3, 3] + self.rng.normal(0.0, n.tag_sigma, 3))

    def execute(self, du: np.ndarray) -> bool:
        du_true = du + self.rng.normal(0.0, self.noise.motor_sigma, du.shape)
        c_new, failed = gamma(self.true, self.c[None], du_true[None])
        if failed[0]:
            self.refused += 1
            return False
        self.pom = lambda_pom(self.true, self.c[None], c_new, self.pom)[0]
        self.c, self.u = c_new[0], self.u + du
        return True

    def track(self, du: np.ndarray, pom_before: np.ndarray, pom_after) -> np.ndarray:
        c_new, failed = gamma(self.nominal, self.c_est[None], du[None])
        if not failed[0]:
            self.c_est = c_new[0]
        return self.c_est.copy()

    def reach(self, goal: np.ndarray, **kw):
        r = reach(goal, self.perceive, self.track, self.execute, self.nominal, self.c_est,
                  self.u, (self.u0 - self.noise.window, self.u0 + self.noise.window), **kw)
        self.c_est = r.c
        g = goal[:3, 3] if goal.shape == (4, 4) else goal
        e_m = float(np.linalg.norm(self.pom[:3, 3] - g))
        e_r = float(geodesic_angle(goal[:3, :3], self.pom[:3, :3])) if goal.shape == (4, 4) \
            else None
        return r, e_m, e_r


def letters(trials: int, seed: int, controller: str, noise: Noise, height: float) -> dict:
    nominal = load_hand("model_o")
    out = {}
    for k, L in enumerate("IJR"):
        errs, iters, reached, unreachable, ok_errs = [], [], 0, 0, []
        for t in range(trials):
            plant = Plant(nominal, np.random.default_rng([seed, k, t]), noise)
            wps = lay_in_plane(letter_waypoints(L, height=height).points, plant.pom)
            for w in wps:
                r, e_m, _ = plant.reach(w, controller=controller, max_iter=10, tol=2e-4)
                errs.append(e_m)
                iters.append(r.iterations)
                reached += r.reached
                unreachable += not r.reachable
                if r.reachable:
                    ok_errs.append(e_m)
        out[L] = {"mean_error_mm": 1e3 * float(np.mean(errs)),
                  "std_error_mm": 1e3 * float(np.std(errs)),
                  "mean_error_mm_reachable": 1e3 * float(np.mean(ok_errs)) if ok_errs
                  else None,
                  "mean_iterations": float(np.mean(iters)), "std_iterations": float(
                      np.std(iters)), "waypoints": len(errs), "reached": reached,
                  "unreachable": unreachable, "paper_error_mm": PAPER[L][0],
                  "paper_iterations": PAPER[L][1]}
    return out


def se3(trials: int, seed: int, controller: str, noise: Noise, mode: str) -> dict:
    nominal = load_hand("model_o")
    errs_m, errs_r, iters, reached, skipped = [], [], [], 0, 0
    for t in range(trials):
        rng = np.random.default_rng([seed, 99, t])
        plant = Plant(nominal, rng, noise)
        p0, R0 = plant.pom[:3, 3], plant.pom[:3, :3]
        if mode == "paper":
            rp = rng.uniform(-0.2, 0.2, 2)
            goal = make_pose(matrix_from_rotvec([rp[0], 0, 0]) @ matrix_from_rotvec(
                [0, rp[1], 0]) @ R0, p0 + rng.uniform(-0.005, 0.005, 3))
        else:
            goal = None
            for _ in range(50):
                du = rng.uniform(-0.4, 0.4, 3)
                c_new, failed = gamma(plant.true, plant.c[None], du[None])
                if failed[0]:
                    continue
                g = lambda_pom(plant.true, plant.c[None], c_new, plant.pom)[0]
                if np.all(np.abs(g[:3, 3] - p0) <= 0.005) and float(
                        geodesic_angle(g[:3, :3], R0)) <= 0.2:
                    goal = g
                    break
            if goal is None:
                skipped += 1
                continue
        r, e_m, e_r = plant.reach(goal, controller=controller, rows="se3", max_iter=10,
                                  tol=2e-4, tol_rot=0.005, check_reachable=mode != "paper")
        errs_m.append(e_m)
        errs_r.append(e_r)
        iters.append(r.iterations)
        reached += r.reached
    return {"mode": mode, "trials": len(errs_m), "skipped_no_goal": skipped,
            "mean_error_mm": 1e3 * float(np.mean(errs_m)),
            "mean_error_rad": float(np.mean(errs_r)), "mean_iterations": float(np.mean(iters)),
            "reached": reached, "paper_error_mm": PAPER["SE3"][0],
            "paper_error_rad": PAPER["SE3"][1], "rot_weight_m_per_rad": ROT_WEIGHT}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--se3-trials", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--height", type=float, default=0.018)
    ap.add_argument("--controllers", default="dls,transpose")
    ap.add_argument("--mismatch", type=float, default=Noise.mismatch)
    ap.add_argument("--est-sigma", type=float, default=Noise.est_sigma)
    ap.add_argument("--tag-sigma", type=float, default=Noise.tag_sigma)
    ap.add_argument("--tag-rot-sigma", type=float, default=Noise.tag_rot_sigma)
    ap.add_argument("--motor-sigma", type=float, default=Noise.motor_sigma)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    noise = Noise(a.mismatch, a.est_sigma, a.tag_sigma, a.tag_rot_sigma, a.motor_sigma)
    t0 = time.perf_counter()
    res: dict = {"noise_model": noise.__dict__, "height_m": a.height, "loop": "internal",
                 "controllers": {}}
    for ctl in a.controllers.split(","):
        res["controllers"][ctl] = {
            "letters": letters(a.trials, a.seed, ctl, noise, a.height),
            "se3_paper": se3(a.se3_trials, a.seed, ctl, noise, "paper"),
            "se3_reachable": se3(a.se3_trials, a.seed, ctl, noise, "reachable")}
    res["seconds"] = time.perf_counter() - t0
    if a.json:
        print(json.dumps(res))
        return
    print(f"noise model: {noise.__dict__}; letters {a.height * 1e3:.0f} mm, {a.trials} trials")
    for ctl, r in res["controllers"].items():
        print(f"\n[{ctl}]  letter: error mm (paper) [over predicted-reachable] | "
              "iterations/waypoint (paper) | reached")
        for L, v in r["letters"].items():
            ok = v["mean_error_mm_reachable"]
            print(f"  {L}: {v['mean_error_mm']:.3f} ({v['paper_error_mm']}) "
                  f"[{ok if ok is None else round(ok, 3)}] | "
                  f"{v['mean_iterations']:.2f} ({v['paper_iterations']}) | "
                  f"{v['reached']}/{v['waypoints']} ({v['unreachable']} unreachable)")
        for key in ("se3_paper", "se3_reachable"):
            v = r[key]
            print(f"  SE(3) {v['mode']:9s}: {v['mean_error_mm']:.3f} mm, "
                  f"{v['mean_error_rad']:.4f} rad (paper 1.9 mm, 0.09 rad), "
                  f"{v['mean_iterations']:.2f} iterations, reached {v['reached']}/{v['trials']}")
    print(f"\n{res['seconds']:.1f} s")


if __name__ == "__main__":
    main()
