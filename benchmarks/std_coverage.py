"""Honest uncertainty: does the reported std cover the error, in every world?

(Named so as not to shadow the ``coverage`` package, which numba imports when it is
installed: a script named ``coverage.py`` on the path is imported in its place.)

Runs the online estimator (``handcli estimate --sim``: active twiddles, the default
configuration) on many seeded worlds and reports, per world, the fraction of joints
whose error lies within 2 reported std (target: at least 0.90), the ratio of the
reported std to the error's actual spread (target: at most 3, an honest std and not a
huge one), the statuses (converged, not_converged, model_mismatch), and the accuracy
of the runs that report converged.

Worlds (``--worlds``):

- ``model``: the model world with its default calibration errors, every object
  preset of both hands;
- ``physics``: the MuJoCo world across the object presets, two friction values and
  two tendon stiffnesses (``--frictions``, ``--stiffnesses``); the estimator assumes
  the paper's inextensible tendon, or with ``--estimator-stiffness world`` the elastic
  Gamma with the world's stiffness (as a lab that measured its tendon).

Runs are independent and run in parallel with ``--jobs N`` (local processes) or on
a Dask cluster with ``--scheduler ADDRESS`` (benchmarks/_parallel.py); the results
do not depend on where they ran. Usage::

    python benchmarks/std_coverage.py --worlds model,physics --runs 100 --jobs 2 \\
        --json benchmarks/results/std_coverage.json

``--first-seed`` chooses the seed set: settings are chosen on one set and reported on
another (docs/experiments/ records which).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time

import numpy as np
from _parallel import (  # benchmarks/_parallel.py
    Runner,
    add_parallel_options,
    single_threaded_kernels,
)
from _results import STDOUT, add_json_option, write_document  # benchmarks/_results.py

from handcli.description import load_hand
from handcli.run.config import Config, load_config
from handcli.run.online import estimate_online
from handcli.run.recorder import NullRecorder
from handcli.run.worlds import make_world

OBJECTS = {"model_o": ("C", "SC", "TTP", "TP", "DC"), "t42": ("TC", "MC", "LC")}


def run_one(spec: dict) -> dict:
    """One seeded online estimate; returns its figures (picklable, for --jobs)."""
    single_threaded_kernels()
    cfg: Config = load_config(spec.get("config"))
    w = dataclasses.replace(cfg.world, kind=spec["world"], object=spec["object"])
    if spec["world"] == "physics":
        w = dataclasses.replace(w, physics=dataclasses.replace(
            w.physics, friction=spec["friction"], tendon_stiffness=spec["stiffness"]))
    cfg = dataclasses.replace(cfg, world=w)
    if spec.get("estimator_stiffness") == "world" and spec["world"] == "physics":
        # the estimator assumes the tendon stiffness the lab measured: the world's
        cfg = dataclasses.replace(cfg, estimation=dataclasses.replace(
            cfg.estimation, tendon_stiffness=spec["stiffness"],
            spring_scale=w.physics.spring_scale))
    hand = load_hand(spec["hand"])
    t0 = time.process_time()
    world = make_world(hand, cfg.world, spec["seed"])
    rng = np.random.default_rng([spec["seed"], 17])
    res = estimate_online(world, cfg.filter_for(hand), rng, NullRecorder(),
                          twiddle=cfg.twiddle, estimation=cfg.estimation)
    err = None if res.truth is None else (res.mean - res.truth)
    out = {k: spec[k] for k in ("world", "hand", "object", "seed", "friction", "stiffness",
                                "estimator_stiffness") if k in spec}
    out.update(status=res.status, iterations=res.iterations, refined=res.refined,
               fit_cost=res.fit_cost, cpu_s=time.process_time() - t0,
               std=res.std.tolist(),
               std_with_model=None if res.std_with_model is None
               else res.std_with_model.tolist(),
               crlb_std=None if res.crlb_std is None else res.crlb_std.tolist(),
               error=None if err is None else err.tolist(),
               max_abs_error_rad=res.max_abs_error_rad, notes=res.notes[-3:],
               fits={k: {q: (np.asarray(v).tolist() if q == "std" else v)
                         for q, v in f.items()} for k, f in res.fits.items()},
               std_filter=None if res.std_filter is None else res.std_filter.tolist(),
               transmission=None if res.transmission is None else list(res.transmission))
    return out


def specs(worlds: list[str], runs: int, first_seed: int, frictions: list[float],
          stiffnesses: list[float], hands: tuple[str, ...] = tuple(OBJECTS)) -> list[dict]:
    """``runs`` run specifications per world, cycling through its variants."""
    out = []
    for world in worlds:
        variants = [(h, o) for h, objs in OBJECTS.items() if h in hands for o in objs]
        if world == "physics":
            variants = [(h, o, f, k) for (h, o) in variants for f in frictions
                        for k in stiffnesses]
        cyc = itertools.cycle(variants)
        for i in range(runs):
            v = next(cyc)
            spec = {"world": world, "hand": v[0], "object": v[1], "seed": first_seed + i}
            if world == "physics":
                spec.update(friction=v[2], stiffness=v[3])
            out.append(spec)
    return out


def summarise(rows: list[dict]) -> dict:
    """Coverage, std/spread, statuses and accuracy of one world's runs."""
    statuses = {s: sum(r["status"] == s for r in rows)
                for s in ("converged", "not_converged", "model_mismatch")}
    e = np.array([r["error"] for r in rows if r["error"] is not None], dtype=object)
    inside, ratio = [], []
    for r in rows:
        if r["error"] is None:
            continue
        err, std = np.abs(np.array(r["error"])), np.array(r["std"])
        inside.extend((err <= 2.0 * std).tolist())
    errs = [np.array(r["error"]) for r in rows if r["error"] is not None]
    stds = [np.array(r["std"]) for r in rows if r["error"] is not None]
    if errs:
        E, S = np.concatenate(errs), np.concatenate(stds)
        spread = float(np.sqrt(np.mean(E ** 2)))        # the error's actual spread (RMS)
        ratio = float(np.median(S)) / spread if spread > 0 else None
    conv = [r for r in rows if r["status"] == "converged"]

    def dist(v: list[float]) -> dict | None:
        if not v:
            return None
        a = np.asarray(v, dtype=float)
        return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
                "max": float(np.max(a)), "mean": float(np.mean(a))}

    return {
        "runs": len(rows), "statuses": statuses,
        "coverage_2std": float(np.mean(inside)) if inside else None,
        "std_over_spread": ratio if errs else None,
        "max_error_converged": dist([r["max_abs_error_rad"] for r in conv]),
        "iterations_converged": dist([r["iterations"] for r in conv]),
        "max_error_all": dist([r["max_abs_error_rad"] for r in rows
                               if r["max_abs_error_rad"] is not None]),
        "cpu_s": dist([r["cpu_s"] for r in rows]),
        "n_errors": len(e),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", default="model,physics")
    ap.add_argument("--runs", type=int, default=100, help="runs per world")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frictions", default="0.5,1.0")
    ap.add_argument("--stiffnesses", default="5e4,5e5")
    ap.add_argument("--hands", default=",".join(OBJECTS), help="the hands whose objects "
                    "are run")
    ap.add_argument("--config", default=None, help="a configuration file for every run")
    ap.add_argument("--estimator-stiffness", choices=("rigid", "world"), default="rigid",
                    help="physics world: the estimator's tendon (rigid: the paper's "
                    "inextensible one; world: the elastic Gamma with the world's stiffness)")
    add_parallel_options(ap)
    add_json_option(ap, "every run and the summaries")
    a = ap.parse_args()
    worlds = [w for w in a.worlds.split(",") if w]
    todo = specs(worlds, a.runs, a.first_seed, [float(x) for x in a.frictions.split(",")],
                 [float(x) for x in a.stiffnesses.split(",")],
                 tuple(h for h in a.hands.split(",") if h))
    for s in todo:
        s["config"] = a.config
        s["estimator_stiffness"] = a.estimator_stiffness
    t0 = time.perf_counter()
    rows: list[dict] = []
    with Runner(a.jobs, a.scheduler) as pool:
        for k, r in enumerate(pool.map(run_one, todo), 1):
            rows.append(r)
            print(f"[{k}/{len(todo)}] {r['world']} {r['hand']} {r['object']} seed "
                  f"{r['seed']}: {r['status']}, {r['iterations']} it, max error "
                  f"{r['max_abs_error_rad']:.3f} rad, largest std {max(r['std']):.4f}",
                  file=sys.stderr, flush=True)
    summary = {w: summarise([r for r in rows if r["world"] == w]) for w in worlds}
    for w, s in summary.items():
        print(f"{w}: {s['runs']} runs, statuses {s['statuses']}, coverage within 2 std "
              f"{s['coverage_2std']:.3f}, std / error spread {s['std_over_spread']:.2f}",
              file=sys.stderr)
    result = {"summary": summary, "runs": rows, "seconds": time.perf_counter() - t0,
              "first_seed": a.first_seed}
    if a.json == STDOUT:
        print(json.dumps(result, indent=1))
    elif a.json is not None:
        write_document(a.json, __file__, result)


if __name__ == "__main__":
    main()
