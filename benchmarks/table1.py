"""Reproduce Table 1 of the paper in simulation: iterations to convergence and the
maximum joint error at convergence, 5 seeds for each of the 8 objects.

Runs the online estimator (Algorithm 2: twiddle, observe, update) on the built-in
simulator with the declared noise and mismatch model (handcli.sim.world defaults:
tag noise 0.5 mm / 0.01 rad per frame at 30 Hz, 9 frames after each move settles,
motor noise 0.002 rad, pulley radii 2 %, springs 10 %, contact points 0.5 mm off),
10,000 particles on the Model O and 1,000 on the T42, and prints the figures beside
the paper's (real hardware). Configurations compared side by side, same seeds:

- ``active``: informative moves, every frame (the default of ``handcli estimate --sim``),
  with larger moves once the estimate is sharp and, from then on, scored by the
  refinement's predicted variance (lookahead; ``handcli.run.online``);
- ``active-fixed``: the same without the larger moves;
- ``active-ensemble``: ``active`` without the lookahead (every move scored by the
  particle ensemble, the scoring of handcli before the lookahead);
- ``random``: the paper's random moves, every frame;
- ``random-small``: random moves of half the amplitude (0.15 rad), every frame;
- ``random-1frame``: random moves, one frame per step (the paper's data).

Usage: python benchmarks/table1.py [--seeds 5] [--objects C,SC,...] [--configs ...]
[--first-seed 0] [--max-steps 30] [--json [PATH]]

``--json PATH`` writes one document (the per-(object, config) summaries, every run, the
seeds and the simulation model); ``benchmarks/results/table1.json`` is the one the
README's Table 1 is rendered from (``benchmarks/render_readme.py``).
"""

from __future__ import annotations

import argparse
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
from handcli.run.config import load_config
from handcli.run.online import estimate_online
from handcli.run.policy import TwiddleSettings
from handcli.run.recorder import NullRecorder
from handcli.run.worlds import make_world
from handcli.sim.world import Mismatch, NoiseModel

PAPER = {  # Table 1: iterations mean, std; max joint error (rad) mean, std
    "C": (9.2, 1.4, 0.082, 0.021), "SC": (10.3, 1.0, 0.091, 0.014),
    "TTP": (11.6, 1.6, 0.122, 0.023), "TP": (8.7, 1.2, 0.076, 0.011),
    "DC": (9.6, 0.9, 0.095, 0.013), "TC": (8.8, 1.9, 0.054, 0.031),
    "MC": (12.1, 2.4, 0.071, 0.022), "LC": (9.9, 1.2, 0.108, 0.021),
}
HAND = {"C": "model_o", "SC": "model_o", "TTP": "model_o", "TP": "model_o", "DC": "model_o",
        "TC": "t42", "MC": "t42", "LC": "t42"}
CONFIGS = {  # strategy, frames, amplitude (None: --amplitude), late amplitude (None: 2x),
    # lookahead
    "active": ("active", "all", None, None, True),
    "active-fixed": ("active", "all", None, 0.0, True),
    "active-ensemble": ("active", "all", None, None, False),
    "random": ("random", "all", None, None, True),
    "random-small": ("random", "all", 0.15, None, True),
    "random-1frame": ("random", "first", None, None, True),
}


def run_one(spec: tuple) -> dict:
    """One seeded online estimate (picklable, for --jobs): spec = (object, seed, config,
    max_steps, amplitude, world kind)."""
    obj, seed, config, max_steps, amplitude, world_kind = spec
    single_threaded_kernels()
    strategy, frames, amp, late, lookahead = CONFIGS[config]
    amplitude = amplitude if amp is None else amp
    hand = load_hand(HAND[obj])
    cfg = load_config(None, {"world.kind": world_kind, "world.object": obj})
    world = make_world(hand, cfg.world, seed)
    t = time.perf_counter()
    res = estimate_online(world, cfg.filter_for(hand), np.random.default_rng(1000 + seed),
                          NullRecorder(), twiddle=TwiddleSettings(
                              strategy=strategy, amplitude=amplitude, frames=frames,
                              late_amplitude=late, max_steps=max_steps,
                              lookahead=lookahead))
    err = np.abs(res.mean - res.truth)
    out = {"object": obj, "hand": hand.name, "seed": seed, "config": config,
           "world": world_kind, "converged": res.converged, "status": res.status,
           # a run that stopped early without converging (the hand refused every try)
           # counts as one that used every step
           "iterations": res.iterations if res.converged else max(max_steps, res.iterations),
           "max_abs_error_rad": res.max_abs_error_rad, "max_std": float(np.max(res.std)),
           "max_std_filter": float(np.max(res.std_filter)),
           "covered_2std": float(np.mean(err <= 2.0 * res.std)),
           "wall_s": time.perf_counter() - t}
    if res.crlb_std is not None:
        out["crlb_max_std"] = float(np.max(res.crlb_std))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed, ... "
                    "(held-out seeds: e.g. --first-seed 5)")
    ap.add_argument("--objects", default=",".join(PAPER))
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--max-steps", type=int, default=30)
    ap.add_argument("--amplitude", type=float, default=0.3)
    ap.add_argument("--world", default="model", choices=("model", "physics"),
                    help="the simulated world (the physics one needs MuJoCo)")
    add_parallel_options(ap)
    add_json_option(ap, "one JSON object per run, then a summary object per (object, "
                    "config), on stdout")
    args = ap.parse_args()
    to_stdout = args.json == STDOUT
    objs = [o for o in args.objects.split(",") if o]
    configs = [c for c in args.configs.split(",") if c]
    for o in objs:
        if o not in PAPER:
            sys.exit(f"unknown object {o!r}; expected one of {', '.join(PAPER)}")
    for c in configs:
        if c not in CONFIGS:
            sys.exit(f"unknown config {c!r}; expected one of {', '.join(CONFIGS)}")
    rows, all_runs = [], []
    pool = Runner(args.jobs, args.scheduler).__enter__()
    for obj in objs:
        for config in configs:
            runs = []
            todo = [(obj, seed, config, args.max_steps, args.amplitude, args.world)
                    for seed in range(args.first_seed, args.first_seed + args.seeds)]
            for r in pool.map(run_one, todo):
                runs.append(r)
                if to_stdout:
                    print(json.dumps(r), flush=True)
                else:
                    print(f"  {obj:<4} {config:<14} seed {r['seed']}: "
                          f"{r['status']} after "
                          f"{r['iterations']} iterations, max error "
                          f"{r['max_abs_error_rad']:.4f} rad ({r['wall_s']:.1f} s)",
                          file=sys.stderr, flush=True)
            it = np.array([r["iterations"] for r in runs], float)
            er = np.array([r["max_abs_error_rad"] for r in runs], float)
            row = {"object": obj, "hand": HAND[obj], "config": config, "runs": len(runs),
                   "converged": int(sum(r["converged"] for r in runs)),
                   "world": args.world,
                   "statuses": {st: int(sum(r["status"] == st for r in runs))
                                for st in ("converged", "not_converged", "model_mismatch")},
                   "coverage_2std": float(np.mean([r["covered_2std"] for r in runs])),
                   "iterations_mean": float(it.mean()), "iterations_std": float(it.std()),
                   "iterations_median": float(np.median(it)),
                   "error_mean": float(er.mean()), "error_std": float(er.std()),
                   "error_max": float(er.max()),
                   "paper_iterations": PAPER[obj][:2], "paper_error": PAPER[obj][2:]}
            if all("crlb_max_std" in r for r in runs):
                ratio = [r["max_abs_error_rad"] / r["crlb_max_std"] for r in runs]
                row["error_to_bound_median"] = float(np.median(ratio))
            rows.append(row)
            all_runs += runs
            if to_stdout:
                print(json.dumps({"summary": row}), flush=True)
            elif args.json:   # rewritten after each (object, config): a killed run keeps
                write_document(args.json, __file__, {   # what it had finished
                    "seeds": list(range(args.first_seed, args.first_seed + args.seeds)),
                    "max_steps": args.max_steps, "amplitude_rad": args.amplitude,
                    "particles": {"model_o": 10_000, "t42": 1_000},
                    "sim_noise": NoiseModel().to_dict(), "mismatch": Mismatch().to_dict(),
                    "world": args.world, **({"physics": load_config(
                        None, {"world.kind": "physics"}).world.physics.to_dict()}
                        if args.world == "physics" else {}),
                    "summary": rows, "runs": all_runs})
    pool.__exit__(None, None, None)
    if not to_stdout:
        print("Table 1 in simulation (tag noise 0.5 mm / 0.01 rad per frame, 30 Hz, 9 frames "
              "per step, motor noise 0.002 rad, mismatch: pulleys 2 %, springs 10 %, contacts "
              f"0.5 mm; amplitude {args.amplitude} rad; seeds {args.first_seed}-"
              f"{args.first_seed + args.seeds - 1}; at most "
              f"{args.max_steps} iterations)")
        print(f"{'obj':<4} {'hand':<8} {'config':<14} {'conv':>5} {'median':>6} "
              f"{'iterations':>14} {'max error (rad)':>17} {'worst':>7}   "
              "paper: iterations, error")
        for r in rows:
            b = f"  err/bound {r['error_to_bound_median']:.1f}" if "error_to_bound_median" \
                in r else ""
            print(f"{r['object']:<4} {r['hand']:<8} {r['config']:<14} "
                  f"cover {r['coverage_2std']:.2f} {r['statuses']} "
                  f"{r['converged']:>2}/{r['runs']:<2} {r['iterations_median']:>6.1f} "
                  f"{r['iterations_mean']:>6.1f} +- "
                  f"{r['iterations_std']:<4.1f} {r['error_mean']:>8.4f} +- "
                  f"{r['error_std']:<6.4f} {r['error_max']:>7.4f}   "
                  f"{r['paper_iterations'][0]} +- {r['paper_iterations'][1]}, "
                  f"{r['paper_error'][0]} +- {r['paper_error'][1]}{b}")


if __name__ == "__main__":
    main()
