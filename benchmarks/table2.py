"""Table 2 reproduction (handwriting "I", "J", "R" and random SE(3) waypoints), in simulation.

The real loop, as ``handcli write --sim`` runs it (:mod:`handcli.run.write`):

* world: :class:`~handcli.sim.world.SimWorld` on the Model O holding the cylinder "C"
  (40 mm x 100 mm, POM tag on top, 50 mm above the grasp centre), a fresh grasp per
  trial (seeded), grasp chosen to tolerate the +-``--window`` motor window;
* noise model (the simulator's defaults, declared in the log's sim_model): tag noise
  0.5 mm per axis and 0.01 rad per camera frame, 30 frames/s, 9 settled frames averaged
  per step (SE(3) robust mean); motor noise 0.002 rad (the motor reaches the command
  plus N(0, 0.002^2)), readings quantised to 4096 ticks/turn; the true hand differs
  from the controller's nominal one: pulley radii 2 %, spring constants 10 %,
  contact points 0.5 mm (random per trial);
* estimate: Algorithm 2 online (active twiddles of 0.3 rad, 0.6 rad once sharp,
  ``--particles`` particles, tendon prior) to convergence, fresh per trial; then the
  100-particle tracker, stepped after every move with the measured motor delta and
  the observation;
* control: Algorithm 3 (maxIter 10), tolerance ``--tol`` (0.3 mm on the fused POM; one
  step's perception is ~0.27 mm noisy in norm), translation rows for letters, SE(3)
  rows (w = 0.02 m/rad, tol_rot 0.01 rad) for the pose test; safe window u_start +-
  ``--window`` rad; both controllers (dls, transpose) start from the same world and
  estimate (deep copies);
* letters: ``--height`` (12 mm default: the Model O's in-plane workspace around this
  grasp is small; the paper's letters look about 18 mm), 6 mm spacing (12 mm on the
  long edge of the "J"), in the plane through the POM normal to the hand's z axis, at
  the offset the model predicts reachable (``--place auto``, as ``handcli write``;
  ``--place centre``: centred on the POM); the controller acts on the POM filter's
  fused pose and checks each move on the model (docs/control.md);
* SE(3): 30 trials, one goal each within +-5 mm and +-0.2 rad roll and pitch of the
  POM. "paper": drawn at random as in the paper (most such 5-D goals are not
  reachable with three motors; the least-squares compromise is measured, no
  reachability check). "reachable": the TRUE POM after a random move of the true hand
  within +-0.4 rad, kept when inside the same ranges (with the reachability check).

``--world physics``: the same pipeline in the MuJoCo physics world
(:class:`~handcli.sim.physics.world.PhysicsWorld` at its defaults, docs/physics-world.md;
``run.worlds.make_world``), a fresh grasp per trial and regrasp. As on hardware the
controller steers by the estimate and the observed tag only (the physics has no
motion model to ask), ``write`` refuses to start on an estimate that is not converged
(``--force``: writes anyway, to measure the steering there), and the errors are the
physics world's true POM against the waypoint. SE(3) there: the paper-style goals as
above; the reachable goals are the true POM after a random move (+-0.4 rad) of a copy
of the world, driven by its own physics (``copy.deepcopy`` of a PhysicsWorld is exact);
the oracle is not run (it searches with Gamma, the model world's motion, which is no
ground truth for the physics world).

Errors are TRUE errors (the simulated POM against the waypoint at the end of its
iterations). Unreachable waypoints (predicted before moving, skipped) count with their
error at skip time in the first mean; the bracketed mean is over the others.
Compute per iteration = everything the loop spends outside the backend (Jacobian,
step, the model check of the move) + the tracking update.

    python benchmarks/table2.py [--trials 5] [--se3-trials 30] [--seed 0]
        [--world model|physics] [--force] [--place auto|centre]
        [--jobs N | --scheduler ADDRESS] [--json [PATH]]

Trials are independent and run in parallel with ``--jobs N`` (local processes) or on
a Dask cluster with ``--scheduler ADDRESS`` (benchmarks/_parallel.py); the results do
not depend on where they ran.

Per letter (and SE(3) mode) the document gives the waypoints' error mean, std,
median and worst, and their iterations' mean, median and worst.
``benchmarks/results/table2.json`` (model world) and ``table2_physics.json`` (physics
world) are the documents the README's Table 2 blocks are rendered from
(``benchmarks/render_readme.py``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import time
from typing import Any

import numpy as np
from _parallel import (  # benchmarks/_parallel.py
    Runner,
    add_parallel_options,
    single_threaded_kernels,
)
from _results import STDOUT, add_json_option, write_document  # benchmarks/_results.py

from handcli.control.controller import ROT_WEIGHT, WRITE_TOL, ControlSettings
from handcli.description import load_hand
from handcli.errors import GraspError, NotConvergedError
from handcli.estimation.filter import FilterSettings
from handcli.model.motion import gamma
from handcli.model.pom import lambda_pom
from handcli.model.se3 import geodesic_angle, make_pose, matrix_from_rotvec, rotvec_from_matrix
from handcli.run.config import Config, WorldSettings, load_config
from handcli.run.online import estimate_online
from handcli.run.policy import TwiddleSettings
from handcli.run.recorder import NullRecorder
from handcli.run.worlds import make_world
from handcli.run.write import REGRASP_SEED, choose_grasp, start_session, text_path, write_path
from handcli.sim.world import Mismatch

PAPER = {"I": (0.73, 4.2), "J": (1.02, 6.1), "R": (0.96, 7.1), "SE3": (1.9, 0.09)}
ORACLE_NOTE = ("the SE(3) oracle (the best move on the true hand) searches with the "
               "paper's motion model Gamma, which is the model world's motion but not the "
               "physics world's: it is run in the model world only")


def world_kind(a: argparse.Namespace) -> str:
    """The simulated world of the run: "model" (SimWorld) or "physics" (PhysicsWorld)."""
    return getattr(a, "world", "model")


def world_settings(a: argparse.Namespace) -> WorldSettings:
    """The world section of the run's configuration (its kind and object, the rest the
    defaults: the model world's noise and a lab's errors, the physics world's settings)."""
    return load_config(None, {"world.kind": world_kind(a), "world.object": a.object}).world


def _trial(seed: int, a: argparse.Namespace):
    hand = load_hand("model_o")
    world = make_world(hand, world_settings(a), seed, window=a.window)
    settings = FilterSettings(n_particles=a.particles)
    rng = np.random.default_rng([seed, 5])
    steps = getattr(a, "max_steps", None)
    twiddle = TwiddleSettings() if steps is None else dataclasses.replace(
        TwiddleSettings(), max_steps=steps)
    est = estimate_online(world, settings, rng, NullRecorder(), twiddle=twiddle,
                          return_to_start=True)  # as write
    return world, settings, rng, est


def _session(world, settings, rng, est, a, controller: str):
    w, r = copy.deepcopy(world), copy.deepcopy(rng)
    s = start_session(w, est.particles, settings, r, a.window, NullRecorder(),
                      settings=ControlSettings(controller=controller, tol=a.tol),
                      true_pom=lambda: w.pom_in_hand, weights=est.weights, point=est.mean)
    return w, s


def _stats(outcomes: list, key_iters: bool = True) -> dict:
    if not outcomes:
        return {"waypoints": 0, "reached": 0, "unreachable": 0, "mean_error_mm": None,
                "std_error_mm": None, "median_error_mm": None, "max_error_mm": None,
                "median_iterations": None, "max_iterations": None,
                "mean_error_mm_reachable": None,
                "mean_iterations": None, "mean_iterations_reachable": None,
                "compute_ms": []}
    e = np.array([o.error_m for o in outcomes])
    it = np.array([o.result.iterations for o in outcomes])
    ok = np.array([o.result.reachable for o in outcomes], dtype=bool)
    ctl = [c + t for o in outcomes for c, t in zip(o.controller_ms, o.track_ms, strict=True)]
    return {"waypoints": len(outcomes), "reached": int(sum(o.result.reached for o in outcomes)),
            "unreachable": int((~ok).sum()),
            "mean_error_mm": 1e3 * float(e.mean()), "std_error_mm": 1e3 * float(e.std()),
            "median_error_mm": 1e3 * float(np.median(e)), "max_error_mm": 1e3 * float(e.max()),
            "median_iterations": float(np.median(it)), "max_iterations": int(it.max()),
            "mean_error_mm_reachable": 1e3 * float(e[ok].mean()) if ok.any() else None,
            "mean_iterations": float(it.mean()),
            "mean_iterations_reachable": float(it[ok].mean()) if ok.any() else None,
            "compute_ms": ctl}


def _config(a: argparse.Namespace, controller: str) -> Config:
    """The write pipeline's configuration of this benchmark (as ``handcli write`` takes
    it, with the benchmark's window, tolerance, placement and regrasps)."""
    steps = getattr(a, "max_steps", None)
    return load_config(None, {"particles": a.particles, "control.controller": controller,
                              **({} if steps is None else {"twiddle.max_steps": steps}),
                              "control.tol": a.tol, "writing.window": a.window,
                              "writing.height": a.height, "writing.place": a.place,
                              "writing.max_regrasps": a.regrasps,
                              "writing.require_converged": not getattr(a, "force", False),
                              "world.kind": world_kind(a), "world.object": a.object})


def trial_seed(L: str, t: int, a: argparse.Namespace) -> int:
    """The seed of letter ``L``'s trial ``t`` (its first grasp's world)."""
    return a.seed + 100 * "IJR".index(L) + t


def write_trial(L: str, t: int, c: str, a: argparse.Namespace,
                mismatch: Mismatch | None = None) -> tuple[int, Any, list]:
    """Letter ``L``, trial ``t``, with controller ``c``: the write pipeline as ``handcli
    write`` runs it (estimate, regrasps, place, write) in the worlds of ``--world`` (the
    model world: of ``mismatch``, None: its default, a lab's errors). The controller
    steers by the estimate and the observed tag; the errors are measured from the
    world's true POM. Returns the trial's seed, the grasp written on and the outcomes
    of its waypoints; NotConvergedError where the pipeline refuses to write, GraspError
    where a physics world's grasp does not close or hold."""
    hand = load_hand("model_o")
    base = trial_seed(L, t, a)
    cfg = _config(a, c)
    path = text_path(L, cfg.writing)
    world = cfg.world if mismatch is None else dataclasses.replace(cfg.world,
                                                                   mismatch=mismatch)
    worlds = (make_world(hand, world, base + REGRASP_SEED * r, window=a.window)
              for r in range(a.regrasps + 1))
    grasp = choose_grasp(worlds, cfg, np.random.default_rng([base, 5]), NullRecorder(),
                         path, true_pom=lambda b: (lambda: b.pom_in_hand))
    return base, grasp, write_path(grasp, L, path).outcomes


def letter_run(spec: tuple) -> dict:
    """One letter trial with one controller (picklable, for --jobs): spec = (letter,
    trial, controller, args). The outcomes of its waypoints (:func:`write_trial`), or
    why the pipeline refused to write."""
    L, t, c, a = spec
    single_threaded_kernels()
    try:
        base, grasp, outcomes = write_trial(L, t, c, a)
    except NotConvergedError as exc:   # write refuses, as the CLI does
        # choose_grasp refuses only once it has regrasped max_regrasps times
        return {"letter": L, "trial": t, "seed": trial_seed(L, t, a), "refused": str(exc),
                "status": exc.status, "regrasps": a.regrasps}
    except GraspError as exc:          # a physics world's grasp: the CLI exits 5
        return {"letter": L, "trial": t, "seed": trial_seed(L, t, a),
                "refused": f"no grasp: {exc}", "status": None, "grasp_error": True}
    est = grasp.estimate
    return {"letter": L, "trial": t, "seed": base, "refused": None, "outcomes": outcomes,
            "regrasps": grasp.regrasps, "status": est.status,
            "max_abs_error_rad": est.max_abs_error_rad, "iterations": est.iterations}


def letters(a: argparse.Namespace, controllers: list[str], log, pool: Runner) -> dict:
    """Fig. 10's letters through the library's write pipeline (``handcli.run.write``:
    estimate, regrasp while the model predicts the letter does not fit, track, place,
    Algorithm 3), once per controller on the same seeds (the same grasps and
    estimates: the pipeline is deterministic given its seeds)."""
    out: dict = {c: {} for c in controllers}
    est_err = []
    todo = [(L, t, c, a) for L in "IJR" for t in range(a.trials) for c in controllers]
    runs: dict = {(L, c): [] for L in "IJR" for c in controllers}
    counts = {L: {"regrasps": 0, "refused": 0, "grasp_errors": 0, "refused_regrasps": 0,
                  "statuses": {"converged": 0, "not_converged": 0, "model_mismatch": 0}}
              for L in "IJR"}
    for (L, t, c, _a), r in zip(todo, pool.map(letter_run, todo), strict=True):
        first = c == controllers[0]
        if first and r.get("status") in counts[L]["statuses"]:
            counts[L]["statuses"][r["status"]] += 1
        if r["refused"] is not None:
            if first:
                counts[L]["refused"] += 1
                counts[L]["grasp_errors"] += int(r.get("grasp_error", False))
                counts[L]["refused_regrasps"] += r.get("regrasps", 0)
                log(f"{L} trial {t + 1}/{a.trials} (seed {r['seed']}): not written: "
                    f"{r['refused']}")
            continue
        runs[L, c] += r["outcomes"]
        if first:
            counts[L]["regrasps"] += r["regrasps"]
            est_err.append(r["max_abs_error_rad"])
            log(f"{L} trial {t + 1}/{a.trials} (seed {r['seed']}, {r['regrasps']} "
                f"regrasps, estimate {r['status']}, max error "
                f"{r['max_abs_error_rad']:.3f} rad, {r['iterations']} iterations)")
    for L in "IJR":
        for c in controllers:
            st = _stats(runs[L, c])
            st.update(paper_error_mm=PAPER[L][0], paper_iterations=PAPER[L][1],
                      regrasps=counts[L]["regrasps"], refused_trials=counts[L]["refused"],
                      grasp_error_trials=counts[L]["grasp_errors"],
                      regrasps_in_refused_trials=counts[L]["refused_regrasps"],
                      estimate_statuses=counts[L]["statuses"])
            out[c][L] = st
    return {"by_controller": out, "estimate_max_error_rad": est_err}


def _paper_goal(rng: np.random.Generator, pom: np.ndarray) -> np.ndarray:
    rp = rng.uniform(-0.2, 0.2, 2)
    R = matrix_from_rotvec([rp[0], 0, 0]) @ matrix_from_rotvec([0, rp[1], 0]) @ pom[:3, :3]
    return make_pose(R, pom[:3, 3] + rng.uniform(-0.005, 0.005, 3))


def _reachable_goal(rng: np.random.Generator, world) -> np.ndarray | None:
    p0, R0 = world.pom_in_hand[:3, 3], world.pom_in_hand[:3, :3]
    for _ in range(50):
        du = rng.uniform(-0.4, 0.4, 3)
        u = world.u_command + du
        if np.any(np.abs(u - world.u_command) > 0.4):
            continue
        c_new, failed = gamma(world.true_hand, world.c[None], du[None])
        if failed[0]:
            continue
        g = lambda_pom(world.true_hand, world.c[None], c_new, world.pom_in_hand)[0]
        if np.all(np.abs(g[:3, 3] - p0) <= 0.005) and float(geodesic_angle(g[:3, :3],
                                                                           R0)) <= 0.2:
            return g
    return None


def _driven_goal(rng: np.random.Generator, world) -> np.ndarray | None:
    """A reachable SE(3) goal in a world without a motion model to ask (the physics
    world): the TRUE POM after a random move (each motor within +-0.4 rad) of a copy of
    the world, driven by its own physics from the current state, kept when it is
    within +-5 mm and 0.2 rad of the POM now (as :func:`_reachable_goal`). The world
    itself does not move; its copies draw their motor noise from copies of its noise
    generator. None when 50 moves gave no such goal."""
    p0, R0 = world.pom_in_hand[:3, 3], world.pom_in_hand[:3, :3]
    for _ in range(50):
        probe = copy.deepcopy(world)
        if not probe.move(rng.uniform(-0.4, 0.4, 3)):
            continue                    # the physics refused the move (the grasp breaks)
        g = probe.pom_in_hand
        if np.all(np.abs(g[:3, 3] - p0) <= 0.005) and float(geodesic_angle(g[:3, :3],
                                                                           R0)) <= 0.2:
            return g
    return None


def se3_oracle(world, goal: np.ndarray, rot_weight: float, window: float
               ) -> tuple[float, float]:
    """The best any controller could do for one SE(3) goal: scipy's Nelder-Mead over the
    three finger-motor moves (within +-window of the current command), on the TRUE hand
    and configuration, without noise, minimising |p - p_goal|^2 + w^2 |log(R_goal R^T)|^2
    (the controller's weighted error, w = rot_weight m/rad). Six starting points; the
    move is followed in four Gamma substeps, as the simulator does. Returns the
    position error (m) and the orientation error (rad) at the optimum."""
    from scipy.optimize import minimize

    th, c0, pom0 = world.true_hand, world.c[None], world.pom_in_hand

    def pose(du: np.ndarray) -> np.ndarray | None:
        c = c0
        for _ in range(4):
            c, failed = gamma(th, c, du[None] / 4)
            if failed[0]:
                return None
        return lambda_pom(th, c0, c, pom0)[0]

    def cost(du: np.ndarray) -> float:
        P = None if np.max(np.abs(du)) > window else pose(du)
        if P is None:
            return 1.0     # outside the window or the grasp breaks: worse than any pose
        e = P[:3, 3] - goal[:3, 3]
        rv = rotvec_from_matrix(goal[:3, :3] @ P[:3, :3].T)
        return float(e @ e + rot_weight ** 2 * rv @ rv)

    starts = [(0, 0, 0), (0.3, 0.3, 0.3), (-0.3, -0.3, -0.3), (0.3, -0.3, 0),
              (-0.3, 0.3, 0), (0, 0.3, -0.3)]
    best = min((minimize(cost, np.array(x, dtype=float), method="Nelder-Mead",
                         options={"xatol": 1e-5, "fatol": 1e-14, "maxiter": 600})
                for x in starts), key=lambda r: r.fun)
    P = pose(best.x)
    if P is None:
        P = pom0
    return (float(np.linalg.norm(P[:3, 3] - goal[:3, 3])),
            float(geodesic_angle(goal[:3, :3], P[:3, :3])))


def se3_run(spec: tuple) -> dict:
    """One SE(3) trial (picklable, for --jobs): spec = (trial, controllers, args). A
    fresh estimate, then one paper-style and one reachable goal for every controller
    from the same world and estimate; the oracle's answers for the goals (the model
    world only: :data:`ORACLE_NOTE`). In the physics world the reachable goal is one
    the world reached when driven (:func:`_driven_goal`)."""
    t, controllers, a = spec
    single_threaded_kernels()
    seed = a.seed + 1000 + t
    physics = world_kind(a) == "physics"
    weights = [] if physics else [float(x) for x in a.oracle_weights.split(",") if x]
    out: dict = {"seed": seed, "outcomes": {m: {} for m in ("paper", "reachable")},
                 "oracle": {w: [] for w in weights}, "oracle_check": [], "skipped": 0,
                 "status": None, "iterations": None, "grasp_error": None}
    try:
        world, settings, rng, est = _trial(seed, a)
    except GraspError as exc:          # a physics world's grasp does not close or hold
        out["grasp_error"] = str(exc)
        return out
    out["status"], out["iterations"] = est.status, est.iterations
    grng = np.random.default_rng([seed, 99])
    for mode in ("paper", "reachable"):
        goal = None
        for c in controllers:
            w, s = _session(world, settings, rng, est, a, c)
            if goal is None:
                goal = (_paper_goal(grng, w.pom_in_hand) if mode == "paper"
                        else _driven_goal(grng, w) if physics else _reachable_goal(grng, w))
                if goal is None:
                    out["skipped"] += 1
                    break
                if mode == "paper":
                    for wt in weights:
                        out["oracle"][wt].append(se3_oracle(w, goal, wt, a.window))
                elif weights:   # the oracle's self-check: these goals it must reach
                    out["oracle_check"].append(se3_oracle(w, goal, ROT_WEIGHT, a.window))
            out["outcomes"][mode][c] = s.reach_goal(goal, "se3",
                                                    check_reachable=mode != "paper")
    return out


def se3(a: argparse.Namespace, controllers: list[str], log, pool: Runner) -> dict:
    res: dict = {m: {c: [] for c in controllers} for m in ("paper", "reachable")}
    weights = [float(x) for x in a.oracle_weights.split(",") if x]
    oracle: dict = {w: [] for w in weights}
    oracle_check: list = []
    skipped = 0
    statuses = {"converged": 0, "not_converged": 0, "model_mismatch": 0}
    grasp_errors = 0
    todo = [(t, controllers, a) for t in range(a.se3_trials)]
    for t, r in enumerate(pool.map(se3_run, todo)):
        if r.get("grasp_error"):
            grasp_errors += 1
            log(f"SE(3) trial {t + 1}/{a.se3_trials} (seed {r['seed']}): no grasp: "
                f"{r['grasp_error']}")
            continue
        if r.get("status") in statuses:
            statuses[r["status"]] += 1
        for mode, by_c in r["outcomes"].items():
            for c, o in by_c.items():
                res[mode][c].append(o)
        for wt, v in r["oracle"].items():
            oracle[wt] += v
        oracle_check += r["oracle_check"]
        skipped += r["skipped"]
        log(f"SE(3) trial {t + 1}/{a.se3_trials} (seed {r['seed']})")
    out: dict = {}
    for mode, by_c in res.items():
        out[mode] = {}
        for c, outs in by_c.items():
            st = _stats(outs)
            st["mean_error_rad"] = float(np.mean([o.true_error_rad for o in outs])) \
                if outs else None
            st["median_error_rad"] = float(np.median([o.true_error_rad for o in outs])) \
                if outs else None
            st["max_error_rad"] = float(np.max([o.true_error_rad for o in outs])) \
                if outs else None
            st.update(paper_error_mm=PAPER["SE3"][0], paper_error_rad=PAPER["SE3"][1])
            out[mode][c] = st
    out["skipped_no_reachable_goal"] = skipped
    out["estimate_statuses"] = statuses
    out["grasp_error_trials"] = grasp_errors
    if world_kind(a) == "physics":
        out["reachable_goals"] = "driven: the true POM after a random move of the physics world"
        out["oracle_note"] = ORACLE_NOTE
    out["oracle_paper"] = [
        {"rot_weight_m_per_rad": wt, "controller_weight": wt == ROT_WEIGHT,
         "mean_error_mm": 1e3 * float(np.mean([e[0] for e in v])),
         "mean_error_rad": float(np.mean([e[1] for e in v]))}
        for wt, v in oracle.items() if v]
    if oracle_check:
        out["oracle_reachable"] = {
            "rot_weight_m_per_rad": ROT_WEIGHT,
            "mean_error_mm": 1e3 * float(np.mean([e[0] for e in oracle_check])),
            "mean_error_rad": float(np.mean([e[1] for e in oracle_check]))}
    return out


def _compute(letter_res: dict, se3_res: dict, c: str) -> dict:
    """Compute per iteration over every move of controller c: in all, and by part
    (the letters, the paper-style and the reachable SE(3) goals)."""
    def figures(v: list[float]) -> dict:
        v = np.array(v)
        if not len(v):
            return {"iterations": 0, "median_ms": None, "mean_ms": None, "p95_ms": None}
        return {"iterations": len(v), "median_ms": float(np.median(v)),
                "mean_ms": float(v.mean()), "p95_ms": float(np.percentile(v, 95))}

    parts = {"letters": [x for L in "IJR"
                         for x in letter_res["by_controller"][c][L].pop("compute_ms")]}
    for mode in ("paper", "reachable"):
        parts[f"se3_{mode}"] = se3_res[mode][c].pop("compute_ms")
    out = figures([x for v in parts.values() for x in v])
    out["by_part"] = {k: figures(v) for k, v in parts.items()}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--se3-trials", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--height", type=float, default=0.012)
    ap.add_argument("--window", type=float, default=1.0)
    ap.add_argument("--tol", type=float, default=WRITE_TOL)
    ap.add_argument("--particles", type=int, default=10_000)
    ap.add_argument("--object", default="C")
    ap.add_argument("--controllers", default="dls,transpose")
    ap.add_argument("--place", choices=["auto", "centre"], default="auto",
                    help="letters at the offset the model predicts reachable (auto) or "
                         "centred on the POM")
    ap.add_argument("--regrasps", type=int, default=3,
                    help="at most this many fresh grasps per letter trial when the model "
                         "predicts, from the estimate, that the letter does not fit (0: "
                         "write on the first grasp whatever the prediction)")
    ap.add_argument("--oracle-weights", default="0.005,0.02,0.05",
                    help="rotation weights (m/rad) at which the SE(3) oracle solves the "
                         "paper-style goals (empty: no oracle; the model world only)")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="at most this many twiddles per estimate (default: the "
                         "configuration's)")
    ap.add_argument("--world", default="model", choices=("model", "physics"),
                    help="the simulated world: the model world (SimWorld, a lab's errors) "
                         "or the MuJoCo physics world (PhysicsWorld, its defaults)")
    ap.add_argument("--force", action="store_true",
                    help="write on estimates that have not converged (as `handcli write "
                         "--force`): the steering measured where write would refuse")
    add_parallel_options(ap)
    add_json_option(ap, "one JSON object on stdout")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args()
    controllers = a.controllers.split(",")

    def log(msg: str) -> None:
        if not a.quiet:
            import sys

            print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    physics = a.world == "physics"
    w = world_settings(a)
    noise = {"sim_noise": w.noise.to_dict(),
             "mismatch": None if physics else w.mismatch.to_dict(),
             "object": a.object, "window_rad": a.window, "tol_m": a.tol,
             "particles": a.particles, "tracking_particles": 100, "height_m": a.height,
             "place": a.place, "max_regrasps": a.regrasps}
    if physics:
        noise.update(world="physics", physics=w.physics.to_dict())
        log(f"SE(3): {ORACLE_NOTE}")
    if a.force:
        noise["require_converged"] = False
    with Runner(a.jobs, a.scheduler) as pool:
        L = letters(a, controllers, log, pool)
        S = se3(a, controllers, log, pool)
    res = {"loop": f"handcli.run.write ({'PhysicsWorld' if physics else 'SimWorld'} + "
                   "estimate_online + Tracker)",
           "trials": a.trials, "se3_trials": a.se3_trials, "seed": a.seed,
           "noise_model": noise, "letters": L, "se3": S,
           "compute_per_iteration": {c: _compute(L, S, c) for c in controllers}}
    res["seconds"] = time.perf_counter() - t0
    if a.json == STDOUT:
        print(json.dumps(res))
        return
    if a.json:
        write_document(a.json, __file__, res)
    print(f"noise model: {json.dumps(noise)}")
    e = np.array(L["estimate_max_error_rad"])
    if len(e):
        print(f"letter estimates: max joint error median {np.median(e):.3f} rad, worst "
              f"{e.max():.3f} rad ({len(e)} trials)")
    for c in controllers:
        print(f"\n[{c}]  letter: error mm (paper) [over predicted-reachable] | "
              "iterations/waypoint (paper) [reachable] | reached")
        for k, v in L["by_controller"][c].items():
            if not v["waypoints"]:
                continue
            ok, itok = v["mean_error_mm_reachable"], v["mean_iterations_reachable"]
            print(f"  {k}: {v['mean_error_mm']:.3f} ({v['paper_error_mm']}) "
                  f"[{'-' if ok is None else f'{ok:.3f}'}] | {v['mean_iterations']:.2f} "
                  f"({v['paper_iterations']}) [{'-' if itok is None else f'{itok:.2f}'}] | "
                  f"{v['reached']}/{v['waypoints']} ({v['unreachable']} unreachable)")
        for mode in ("paper", "reachable"):
            v = S[mode][c]
            if not v["waypoints"]:
                continue
            print(f"  SE(3) {mode:9s}: {v['mean_error_mm']:.3f} mm, "
                  f"{v['mean_error_rad']:.4f} rad (paper 1.9 mm, 0.09 rad), "
                  f"{v['mean_iterations']:.2f} iterations, reached {v['reached']}/"
                  f"{v['waypoints']} ({v['unreachable']} unreachable)")
        if c == controllers[0]:
            for o in S["oracle_paper"]:
                print(f"  SE(3) paper, oracle (true hand, no noise, best move) at w = "
                      f"{o['rot_weight_m_per_rad']} m/rad: {o['mean_error_mm']:.3f} mm, "
                      f"{o['mean_error_rad']:.4f} rad"
                      + (" (the controllers' weighting)" if o["controller_weight"] else ""))
            if "oracle_note" in S:
                print(f"  SE(3): {S['oracle_note']}")
            o = S.get("oracle_reachable")
            if o:
                print(f"  SE(3) reachable, oracle (its self-check): {o['mean_error_mm']:.4f} "
                      f"mm, {o['mean_error_rad']:.5f} rad")
        cp = res["compute_per_iteration"][c]
        print(f"  compute per iteration (Jacobian + step + tracking): median "
              f"{cp['median_ms']:.2f} ms, mean {cp['mean_ms']:.2f}, p95 {cp['p95_ms']:.2f} "
              f"({cp['iterations']} iterations)")
        for part, f in cp["by_part"].items():
            if f["iterations"]:
                print(f"    {part}: median {f['median_ms']:.2f} ms, mean {f['mean_ms']:.2f}, "
                      f"p95 {f['p95_ms']:.2f} ({f['iterations']} iterations)")
    print(f"\n{res['seconds']:.1f} s")


if __name__ == "__main__":
    main()
