"""Does the elastic-tendon Gamma predict the physics world's joints better than Gamma?

For each hand and object (Model O: C, TTP, TP; T42: MC, LC), fingertip friction
(0.5, 1.0) and tendon stiffness (5e4, 2e5, 5e5 N/m), one :class:`PhysicsWorld`
(seed ``--seed``, no sensor noise) takes ``--steps`` accepted random twiddles
(:func:`handcli.run.policy.random_twiddle`, amplitude ``--amplitude``, moves from
``default_rng([seed, 1])``, as ``benchmarks/physics_departures.py``). Each step, from
the TRUE previous joints and the commanded move, it measures the largest joint miss
|c_pred - c_true| (rad) of:

- ``rigid``: the paper's Gamma (``handcli.model.motion.gamma``, eq. 7, 18);
- ``rigid_takeup``: Gamma told the tendon actually taken up (dl / r_m): the floor left
  by everything but the stretch;
- ``compliant_x{1, 2, 0.5}_eq``: :func:`handcli.model.compliance.compliant_gamma` with
  k = the world's stiffness times 1, 2, 0.5, the stretch at c_prev from the model's
  own equilibrium (the default; needs no motor calibration);
- ``compliant_x{...}_u``: the same with the stretch from the absolute motor positions,
  r_m u_prev - l(c_prev) (eq. C1; needs calibrated motor zeros);

and the tag prediction miss (Lambda, eq. 9, of the predicted joints against the true
tag, mm) of ``rigid`` and ``compliant_x1_eq``. At the grasp it reports the stretch
(r_m u0 - l(c0), in mm of tendon and rad of motor shaft), the band of
:func:`handcli.model.compliance.stretch_band` at the true joints and true k with the
fingertip force bound ``--max-tip-force`` (default 2 x the world's grip force) and
whether it covers the stretch, and the model's equilibrium tension against the true
one. Also timed, in the same run: ``gamma`` and ``compliant_gamma`` on 10,000 seeded
Model O particles (``--timing-particles``).

    python benchmarks/compliance_study.py [--objects C,TTP,TP,MC,LC] [--friction 0.5,1.0]
        [--stiffness 5e4,2e5,5e5] [--steps 20] [--amplitude 0.15] [--seed 0]
        [--max-tip-force 16] [--timing-particles 10000] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np
from _results import (  # benchmarks/_results.py
    STDOUT,
    add_json_option,
    print_world_row,
    write_document,
)

from handcli.description import load_hand
from handcli.errors import GraspError
from handcli.model.compliance import (
    compliant_gamma,
    equilibrium_tension,
    stable,
    stretch_band,
)
from handcli.model.grasps import sample_grasps
from handcli.model.motion import DEFAULT_OPTIONS, gamma
from handcli.run.policy import random_twiddle
from handcli.sim.objects import OBJECTS
from handcli.sim.physics.departures import lambda_numpy
from handcli.sim.physics.params import PhysicsParams
from handcli.sim.physics.world import PhysicsWorld
from handcli.sim.world import NoiseModel

FACTORS = (1.0, 2.0, 0.5)
MODES = ("eq", "u")


def _names() -> list[str]:
    out = ["rigid", "rigid_takeup"]
    for f in FACTORS:
        for mode in MODES:
            out.append(f"compliant_x{f:g}_{mode}")
    return out


def run_one(obj: str, friction: float, stiffness: float, steps: int, amplitude: float,
            seed: int, max_tip_force: float | None, max_tries: int = 80) -> dict:
    """One world: per-step misses of every predictor, and the grasp's stretch band."""
    preset = OBJECTS[obj]
    hand = load_hand(preset.hand)
    params = PhysicsParams(friction=friction, tendon_stiffness=stiffness)
    out: dict = {"object": obj, "hand": preset.hand, "friction": friction,
                 "tendon_stiffness": stiffness}
    try:
        world = PhysicsWorld(hand, obj, seed=seed, params=params,
                             noise=NoiseModel(0.0, 0.0, 0.0))
    except GraspError as exc:
        return out | {"error": str(exc)}
    f_max = 2.0 * params.grip_force if max_tip_force is None else max_tip_force
    c0 = world.c
    s0 = world.tendon_stretch()
    lo, hi = stretch_band(hand, c0[None], stiffness, f_max)
    T_eq, lam0, _ = equilibrium_tension(hand, c0[None])
    out["grasp"] = {
        "stretch_mm": (1e3 * s0).round(4).tolist(),
        "stretch_motor_rad": (s0 / hand.r_m).round(4).tolist(),
        "band_mm": [(1e3 * lo[0]).round(4).tolist(), (1e3 * hi[0]).round(4).tolist()],
        "band_motor_rad": [(lo[0] / hand.r_m).round(4).tolist(),
                           (hi[0] / hand.r_m).round(4).tolist()],
        "band_covers": bool(np.all((s0 >= lo[0]) & (s0 <= hi[0]))),
        "max_tip_force_n": f_max,
        "tip_force_n": world.tip_forces().round(3).tolist(),
        "tension_true_n": world.tendon_tension().round(2).tolist(),
        "tension_model_eq_n": T_eq[0].round(2).tolist(),
        "model_stable_at_grasp": bool(stable(hand, c0[None], lam0, stiffness)[0]),
    }
    rng = np.random.default_rng([seed, 1])
    names = _names()
    miss: dict[str, list[float]] = {n: [] for n in names}
    failed = {n: 0 for n in names}
    pred_mm: dict[str, list[float]] = {"rigid": [], "compliant_x1_eq": []}
    refused = tries = 0
    while len(miss["rigid"]) < steps and tries < max_tries:
        tries += 1
        du = random_twiddle(rng, world.u0, world.u_command, amplitude)
        c_prev, u_prev, len_prev = world.c, world.u.copy(), world.tendon_length()
        pom_prev = world.pom_in_hand
        if not world.step_frames(du).ok:
            refused += 1
            continue
        c_true, pom_true = world.c, world.pom_in_hand
        preds: dict[str, tuple[np.ndarray, bool]] = {}
        cg, fg = gamma(hand, c_prev[None], du[None], compiled=False)
        preds["rigid"] = (cg[0], bool(fg[0]))
        du_taken = (world.tendon_length() - len_prev) / hand.r_m
        ct, ft = gamma(hand, c_prev[None], du_taken[None], compiled=False)
        preds["rigid_takeup"] = (ct[0], bool(ft[0]))
        for f in FACTORS:
            k = stiffness * f
            ce, fe = compliant_gamma(hand, c_prev[None], du[None], k)
            preds[f"compliant_x{f:g}_eq"] = (ce[0], bool(fe[0]))
            cu, fu = compliant_gamma(hand, c_prev[None], du[None], k, u_prev=u_prev)
            preds[f"compliant_x{f:g}_u"] = (cu[0], bool(fu[0]))
        for n, (c_pred, fl) in preds.items():
            failed[n] += fl
            miss[n].append(float(np.max(np.abs(c_pred - c_true))))
        for n in pred_mm:
            lam = lambda_numpy(hand, c_prev, preds[n][0], pom_prev)
            pred_mm[n].append(1e3 * float(np.linalg.norm(lam[:3, 3] - pom_true[:3, 3])))
    out |= {"steps": len(miss["rigid"]), "refused": refused,
            "miss_rad": {n: v for n, v in miss.items()}, "failed": failed,
            "prediction_miss_mm": pred_mm}
    return out


def _stats(v: list[float]) -> dict:
    a = np.asarray(v, dtype=float)
    if not a.size:
        return {"median": None, "p90": None, "n": 0}
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "n": int(a.size)}


def summarise(rows: list[dict], by_friction: bool = False) -> list[dict]:
    """Pooled medians and p90 per hand and stiffness (every object; both frictions, or
    per friction with ``by_friction``)."""
    out = []
    good = [r for r in rows if "error" not in r]
    keys = sorted({(r["hand"], r["tendon_stiffness"], r["friction"] if by_friction else None)
                   for r in good}, key=lambda t: (t[0], t[1], t[2] or 0.0))
    for hand, k, mu in keys:
        rs = [r for r in good if r["hand"] == hand and r["tendon_stiffness"] == k and
              (mu is None or r["friction"] == mu)]
        row: dict = {"hand": hand, "tendon_stiffness": k, "worlds": len(rs),
                     "steps": sum(r["steps"] for r in rs)}
        if mu is not None:
            row["friction"] = mu
        row["miss_rad"] = {n: _stats([x for r in rs for x in r["miss_rad"][n]])
                           for n in _names()}
        row["failed"] = {n: sum(r["failed"][n] for r in rs) for n in _names()}
        row["prediction_miss_mm"] = {
            n: _stats([x for r in rs for x in r["prediction_miss_mm"][n]])
            for n in ("rigid", "compliant_x1_eq")}
        row["grasp_stretch_motor_rad"] = _stats(
            [x for r in rs for x in r["grasp"]["stretch_motor_rad"]])
        row["band_covers"] = f"{sum(r['grasp']['band_covers'] for r in rs)} / {len(rs)}"
        out.append(row)
    return out


def timing(n: int, repeats: int = 5, seed: int = 0) -> dict:
    """Wall-clock ms of gamma (compiled, warmed up) and compliant_gamma (compiled, k = 2e5
    N/m, default options and without continuation) on n Model O particles, moves
    uniform in +-0.15 rad, median of ``repeats``, on two particle sets:

    - ``random``: seeded ``sample_grasps`` (many are not rest states a tendon can hold:
      unstable or folding under the move, so they fail and the continuation re-solves
      the hard ones);
    - ``near_grasp``: the physics world's grasp of C (seed 0, k = 2e5) with N(0, 0.03^2)
      rad on every joint: what a filter holds once it has found the grasp.
    """
    hand = load_hand("model_o")
    rng = np.random.default_rng(seed)
    single = dataclasses.replace(DEFAULT_OPTIONS, substeps=1)
    c0 = PhysicsWorld(hand, "C", seed=0, params=PhysicsParams(tendon_stiffness=2e5),
                      noise=NoiseModel(0.0, 0.0, 0.0)).c
    sets = {"random": sample_grasps(hand, rng, n),
            "near_grasp": c0 + rng.normal(0.0, 0.03, size=(n, 2 * hand.n_fingers))}
    du = rng.uniform(-0.15, 0.15, size=(n, 3))

    def med(fn) -> float:
        fn()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
        return float(np.median(ts))

    out: dict = {"particles": n, "k_tendon": 2e5}
    for name, c in sets.items():
        _, failed = compliant_gamma(hand, c, du, 2e5)
        _, failed_g = gamma(hand, c, du)
        out[name] = {
            "gamma_ms": med(lambda c=c: gamma(hand, c, du)),
            "compliant_gamma_ms": med(lambda c=c: compliant_gamma(hand, c, du, 2e5)),
            "compliant_gamma_no_continuation_ms": med(
                lambda c=c: compliant_gamma(hand, c, du, 2e5, options=single)),
            "compliant_failed_fraction": float(failed.mean()),
            "gamma_failed_fraction": float(failed_g.mean())}
    return out


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="C,TTP,TP,MC,LC")
    ap.add_argument("--friction", default="0.5,1.0")
    ap.add_argument("--stiffness", default="5e4,2e5,5e5", help="tendon stiffness, N/m")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--amplitude", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-tip-force", type=float, default=None,
                    help="fingertip force bound of the stretch band, N (default 2 x grip)")
    ap.add_argument("--timing-particles", type=int, default=10000, help="0: no timing")
    add_json_option(ap, "the whole result as JSON on stdout")
    a = ap.parse_args(argv)
    rows = []
    for obj in [o.strip().upper() for o in a.objects.split(",") if o.strip()]:
        for mu in _floats(a.friction):
            for k in _floats(a.stiffness):
                row = run_one(obj, mu, k, a.steps, a.amplitude, a.seed, a.max_tip_force)
                rows.append(row)
                if a.json is None:
                    _print_row(row)
                    sys.stdout.flush()
    result = {"amplitude_rad": a.amplitude, "seed": a.seed, "steps": a.steps,
              "summary": summarise(rows), "summary_by_friction": summarise(rows, True),
              "rows": rows}
    if a.timing_particles > 0:
        result["timing"] = timing(a.timing_particles)
    if a.json is None:
        for s in result["summary"] + result["summary_by_friction"]:
            _print_summary(s)
        if "timing" in result:
            print("timing", result["timing"])
    elif a.json == STDOUT:
        print(json.dumps(result, indent=1))
    else:
        write_document(a.json, __file__, result)
    return 0


def _print_row(r: dict) -> None:
    if "error" in r:
        print_world_row(r, None)
        return
    med = {n: np.median(v) if v else float("nan") for n, v in r["miss_rad"].items()}
    g = r["grasp"]
    print_world_row(r, f"steps {r['steps']:2d} refused {r['refused']:2d} | miss rigid "
                    f"{med['rigid']:.4f} takeup {med['rigid_takeup']:.4f} compliant eq "
                    f"{med['compliant_x1_eq']:.4f} u {med['compliant_x1_u']:.4f} | x2 "
                    f"{med['compliant_x2_eq']:.4f} x0.5 {med['compliant_x0.5_eq']:.4f} | "
                    f"grasp stretch {np.round(g['stretch_motor_rad'], 3)} rad band covers "
                    f"{g['band_covers']}")


def _print_summary(s: dict) -> None:
    m = s["miss_rad"]
    parts = " ".join(f"{n} {m[n]['median']:.4f}/{m[n]['p90']:.4f}" for n in _names())
    mu = f" mu {s['friction']:g}" if "friction" in s else ""
    print(f"{s['hand']:>7} k {s['tendon_stiffness']:.0e}{mu} steps {s['steps']}: {parts}")


if __name__ == "__main__":
    raise SystemExit(main())
