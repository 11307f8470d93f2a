"""How well the data can fix the joints when the hand's parameters are uncertain.

In the model world with a lab's calibration errors the true hand differs from its
description (each finger's pulleys and springs, contact points 3 mm off, the
camera-to-hand transform 1 mm and 0.5 degree off). The whole-history fit that also
estimates those parameters under their priors (``estimation.point: model``) carries
them in its std (``std_with_model``). This script asks what that std can reach: the
information the moves and tag poses hold about the joints once the parameters are
marginalised, a bound on any estimator given the same priors.

Each run is the online estimator on a seeded model world (active twiddles, the CLI's
defaults) with ``estimation.refine_model`` on, so that the run goes on until the std
with the hand's parameters is below 0.01 rad or ``--steps`` iterations have passed.
After the run, at each of ``--at`` iterations, the history up to there is fitted again
starting from the TRUE joints of that iteration, with the hand's parameters (their
Laplace std is the bound with the parameters marginalised, at the truth's optimum) and
with the hand as described (the fixed-hand bound); beside them, the estimator's own
largest joint error at that iteration.

Rows (``--rows``): ``contacts-3mm`` (the default world and the estimator's default
3 mm contact prior) and ``contacts-1mm`` (the world's contact points 1 mm off and the
estimator's prior 1 mm: a hand whose contacts were calibrated).

    python benchmarks/hand_parameter_bound.py [--per-object 3] [--first-seed 0]
        [--steps 30] [--at 5,10,20,30] [--rows contacts-3mm,contacts-1mm] [--jobs 2]
        [--json [PATH]]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np
from _parallel import Runner, add_parallel_options, single_threaded_kernels
from _results import add_json_option, emit  # benchmarks/_results.py
from physics_oracle_ladder import estimate_kept  # the estimator, kept after the run
from std_coverage import OBJECTS

from handcli.description import load_hand
from handcli.estimation.refine import History, refine
from handcli.estimation.session import Estimation
from handcli.run.config import load_config
from handcli.run.recorder import NullRecorder
from handcli.run.worlds import make_world

ROWS = {"contacts-3mm": 0.003, "contacts-1mm": 0.001}
"""Each row's contact error: the world's std per coordinate and the estimator's prior, m."""


def _bound_at(est: Estimation, k: int) -> dict:
    """The fits of the first k steps of ``est``'s history from the true joints after
    step k: the largest joint std with the hand's parameters and with the hand as
    described, and their cost per residual (None where the fit failed)."""
    rec = est.records[k - 1]
    hist = History(est.hist.initial, est.hist.du[:k], est.hist.obs[:k])
    s = est.settings
    out: dict = {"iteration": k, "estimate_max_abs_error_rad": rec.max_abs_error_rad,
                 "estimate_max_std_rad": float(np.max(rec.std))}
    for key, extra in (("with_parameters", est.model_fit_args()), ("as_described", {})):
        r = refine(est.fit_hand(), hist, rec.truth, s.sigma_p, s.sigma_r, est.prior_u,
                   s.tendon_slack, **extra)
        ok = r.ok and bool(np.all(np.isfinite(r.std)))
        out[key] = {"max_std_rad": float(np.max(r.std)) if ok else None,
                    "cost_per_residual": float(r.cost_per_residual) if ok else None,
                    "max_abs_error_rad": float(np.max(np.abs(r.c - rec.truth))) if ok
                    else None}
    return out


def run_one(spec: dict) -> dict:
    single_threaded_kernels()
    cfg = load_config(None)
    contact = ROWS[spec["row"]]
    w = dataclasses.replace(cfg.world, kind="model", object=spec["object"])
    w = dataclasses.replace(w, mismatch=dataclasses.replace(w.mismatch,
                                                            contact_sigma=contact))
    est_cfg = dataclasses.replace(cfg.estimation, refine_model=True, contact_prior=contact)
    tw = dataclasses.replace(cfg.twiddle, max_steps=spec["steps"])
    hand = load_hand(spec["hand"])
    world = make_world(hand, w, spec["seed"])
    t0 = time.process_time()
    res, est = estimate_kept(world, cfg.filter_for(hand), np.random.default_rng(
        [spec["seed"], 17]), NullRecorder(), twiddle=tw, estimation=est_cfg)
    at = [k for k in spec["at"] if k <= len(est.records)]
    return {**spec, "status": res.status, "iterations": res.iterations,
            "bounds": [_bound_at(est, k) for k in at], "cpu_s": time.process_time() - t0}


def summarise(rows: list[dict], at: list[int]) -> dict:
    """Per iteration of ``at``: medians over the runs that reached it."""
    out = {}
    for k in at:
        b = [x for r in rows for x in r["bounds"] if x["iteration"] == k]

        def med(vals: list) -> float | None:
            v = [x for x in vals if x is not None]
            return float(np.median(v)) if v else None
        out[str(k)] = {
            "runs": len(b),
            "bound_with_parameters_max_std_median": med(
                [x["with_parameters"]["max_std_rad"] for x in b]),
            "bound_as_described_max_std_median": med(
                [x["as_described"]["max_std_rad"] for x in b]),
            "fit_from_truth_with_parameters_error_median": med(
                [x["with_parameters"]["max_abs_error_rad"] for x in b]),
            "estimate_max_abs_error_median": med(
                [x["estimate_max_abs_error_rad"] for x in b])}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-object", type=int, default=3, help="seeds per object preset")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--at", default="5,10,20,30")
    ap.add_argument("--rows", default=",".join(ROWS))
    add_parallel_options(ap)
    add_json_option(ap, "every run and each row's summary")
    a = ap.parse_args()
    at = [int(k) for k in a.at.split(",") if k]
    rows_named = [r for r in a.rows.split(",") if r]
    for r in rows_named:
        if r not in ROWS:
            ap.error(f"--rows: expected names from {', '.join(ROWS)}, found {r!r}")
    objects = [(h, o) for h, objs in OBJECTS.items() for o in objs]
    specs = [{"row": row, "hand": h, "object": o, "seed": a.first_seed + i * len(objects) + j,
              "steps": a.steps, "at": at}
             for row in rows_named for i in range(a.per_object)
             for j, (h, o) in enumerate(objects)]
    done = []
    with Runner(a.jobs, a.scheduler) as pool:
        for n, r in enumerate(pool.map(run_one, specs), 1):
            done.append(r)
            last = r["bounds"][-1] if r["bounds"] else None
            print(f"[{n}/{len(specs)}] {r['row']} {r['hand']} {r['object']} seed "
                  f"{r['seed']}: {r['status']} after {r['iterations']}"
                  + (f"; at {last['iteration']}: bound {last['with_parameters']['max_std_rad']}"
                     f", error {last['estimate_max_abs_error_rad']:.3f}" if last else ""),
                  file=sys.stderr, flush=True)
    summary = {row: summarise([r for r in done if r["row"] == row], at) for row in rows_named}
    for row, s in summary.items():
        for k, v in s.items():
            b, f, e = (v["bound_with_parameters_max_std_median"],
                       v["bound_as_described_max_std_median"],
                       v["estimate_max_abs_error_median"])
            print(f"{row} at {k}: {v['runs']} runs; largest joint std with the hand's "
                  f"parameters (median) {b if b is None else round(b, 4)}, as described "
                  f"{f if f is None else round(f, 4)}; estimate's largest error (median) "
                  f"{e if e is None else round(e, 3)}", flush=True)
    emit(a.json, __file__, {"args": vars(a), "summary": summary, "runs": done})


if __name__ == "__main__":
    main()
