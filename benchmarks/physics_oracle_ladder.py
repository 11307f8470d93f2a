"""How much of the physics world's error each piece of truth would remove: an oracle ladder.

Runs the online estimator (``handcli estimate --sim --world physics``: the CLI's
defaults, active twiddles) on seeded physics worlds, handing it more of the world's
truth one rung at a time:

- ``described``: the hand as its YAML describes it (what a lab has);
- ``take-up``: the hand's ``transmission`` set to the world's median tendon take-up
  (measured on a copy of the world over 6 random moves before the run);
- ``take-up+contacts``: and the contact points the fingertips really touch at the
  start (``contact_state``);
- ``take-up+contacts+stretch``: and the tendon prior's band widened by the world's
  largest tendon stretch at the start (``filter.tendon_stretch_max``);
- ``take-up+contacts+motion-noise-N``: the third rung with eq. 10's motion noise of N
  rad per joint and step (``filter.motion_noise``), for each N of ``--motion-noise``.

The world is the same on every rung (same seed): only what the estimator is told
changes. ``--amplitude A`` makes every move at most A rad (the twiddle amplitude and
the larger late moves both A; default: the CLI's 0.3, and up to twice that once the
estimate is sharp).

After each run the run's whole-history refinement is started again from the TRUE final
joints, with the hand it was told and with its uncertain parameters fitted
(``from_truth``: cost per residual, largest joint error, largest std): whether the
data fit the model at the truth at all, and where the model's optimum lies from it.

The estimator's hand reaches ``estimate_online`` through a view of the world whose
``hand`` is replaced; the physics itself keeps the described hand.

    python benchmarks/physics_oracle_ladder.py [--hand t42] [--object MC] [--seeds 4]
        [--friction 1] [--stiffness 5e5] [--amplitude A] [--rungs R1,R2] [--jobs 2]
        [--json [PATH]]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import time
from typing import Any

import numpy as np
from _parallel import Runner, add_parallel_options, single_threaded_kernels
from _results import add_json_option, emit  # benchmarks/_results.py

from handcli.description import load_hand
from handcli.estimation.session import Estimation
from handcli.model.hand import HandModel
from handcli.run import online
from handcli.run.config import load_config
from handcli.run.online import estimate_online
from handcli.run.recorder import NullRecorder
from handcli.run.worlds import make_world
from handcli.sim.physics.departures import contact_state, step_taking_up


class _Told:
    """The world as the estimator sees it: every attribute the world's, but ``hand``."""

    def __init__(self, world: Any, hand: HandModel) -> None:
        self.__dict__["_world"] = world
        self.__dict__["hand"] = hand

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._world, name, value)


class _Kept(Estimation):
    """The online estimator, kept for a look at its history after the run."""

    last: Estimation | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _Kept.last = self


def estimate_kept(world: Any, *args: Any, **kwargs: Any) -> tuple[Any, Estimation]:
    """``estimate_online(world, *args, **kwargs)`` and the Estimation it ran (its
    history, for fits after the run): the result and the estimator."""
    online.Estimation = _Kept
    try:
        res = estimate_online(world, *args, **kwargs)
    finally:
        online.Estimation = Estimation
    assert _Kept.last is not None
    return res, _Kept.last


def median_take_up(world: Any, hand: HandModel, rng: np.random.Generator, moves: int = 6
                   ) -> float:
    """The tendon taken up per motor move, dl / (r_m du), median over ``moves`` random
    moves of up to 0.15 rad made on a copy of ``world``."""
    w = copy.deepcopy(world)
    g = [step_taking_up(w, rng.uniform(-0.15, 0.15, hand.n_fingers))[1]
         for _ in range(moves)]
    return float(np.median(g))


def run_one(spec: dict) -> dict:
    single_threaded_kernels()
    cfg = load_config(None)
    w = dataclasses.replace(cfg.world, kind="physics", object=spec["object"])
    w = dataclasses.replace(w, physics=dataclasses.replace(
        w.physics, friction=spec["friction"], tendon_stiffness=spec["stiffness"]))
    hand = load_hand(spec["hand"])
    world = make_world(hand, w, spec["seed"])
    settings = cfg.filter_for(hand)
    told, rung = world.hand, spec["rung"]
    if rung != "described":
        told = told.replace(transmission=median_take_up(
            world, hand, np.random.default_rng(spec["seed"])))
    if "contacts" in rung:
        told = told.replace(contact_st=contact_state(world).on_finger[:, :2].copy())
    if "stretch" in rung:
        stretch = float(np.max(np.abs(world.tendon_stretch())))
        settings = dataclasses.replace(settings, tendon_stretch_max=min(0.05, 1.2 * stretch))
    if "motion-noise" in rung:
        settings = dataclasses.replace(settings, motion_noise=spec["motion_noise"])
    twiddle = cfg.twiddle
    if spec["amplitude"] is not None:
        twiddle = dataclasses.replace(twiddle, amplitude=spec["amplitude"],
                                      late_amplitude=spec["amplitude"])
    t0 = time.process_time()
    res, est = estimate_kept(_Told(world, told), settings,
                             np.random.default_rng([spec["seed"], 17]), NullRecorder(),
                             twiddle=twiddle, estimation=cfg.estimation)
    cpu = time.process_time() - t0
    err = np.abs(res.mean - res.truth)
    from_truth = {}
    for key, model in (("as told", False), ("hand fitted", True)):
        r = est.refit(res.truth, model=model)
        ok = r.ok and bool(np.all(np.isfinite(r.c)))
        from_truth[key] = {
            "cost_per_residual": float(r.cost_per_residual) if ok else None,
            "max_abs_error_rad": float(np.max(np.abs(r.c - res.truth))) if ok else None,
            "max_std_rad": float(np.max(r.std)) if ok and np.all(np.isfinite(r.std))
            else None}
    return {**spec, "status": res.status, "iterations": res.iterations,
            "max_abs_error_rad": res.max_abs_error_rad, "fit_cost": res.fit_cost,
            "within_2std": float(np.mean(err <= 2.0 * res.std)),
            "from_truth": from_truth, "cpu_s": cpu}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hand", default="t42")
    ap.add_argument("--object", default="MC")
    ap.add_argument("--seeds", type=int, default=4, help="seeds 1000, 1001, ...")
    ap.add_argument("--friction", type=float, default=1.0)
    ap.add_argument("--stiffness", type=float, default=5e5)
    ap.add_argument("--motion-noise", default="0.005,0.01,0.02")
    ap.add_argument("--amplitude", type=float, default=None,
                    help="every move at most this, rad (default: the CLI's twiddles)")
    ap.add_argument("--rungs", default=None, help="only these rungs (their names, "
                    "comma-separated)")
    add_parallel_options(ap)
    add_json_option(ap, "every run and each rung's summary")
    a = ap.parse_args()
    rungs = [("described", None), ("take-up", None), ("take-up+contacts", None),
             ("take-up+contacts+stretch", None)]
    rungs += [(f"take-up+contacts+motion-noise-{n}", float(n))
              for n in a.motion_noise.split(",") if n]
    if a.rungs:
        rungs = [(r, n) for r, n in rungs if r in a.rungs.split(",")]
    specs = [{"hand": a.hand, "object": a.object, "friction": a.friction,
              "stiffness": a.stiffness, "seed": 1000 + s, "rung": r, "motion_noise": n,
              "amplitude": a.amplitude}
             for r, n in rungs for s in range(a.seeds)]
    rows = []
    with Runner(a.jobs, a.scheduler) as pool:
        for r in pool.map(run_one, specs):
            rows.append(r)
    summary = {}
    for rung, _n in rungs:
        rs = [r for r in rows if r["rung"] == rung]
        e = [r["max_abs_error_rad"] for r in rs]
        summary[rung] = {
            "statuses": [r["status"] for r in rs],
            "max_abs_error_rad": {"min": min(e), "median": float(np.median(e)), "max": max(e)},
            "iterations": [r["iterations"] for r in rs],
            "fit_cost": [r["fit_cost"] for r in rs],
            "from_truth": [r["from_truth"] for r in rs]}
        ft = [f"{t['cost_per_residual']:.3g} / {t['max_abs_error_rad']:.3f}"
              if t["cost_per_residual"] is not None else "failed"
              for t in (r["from_truth"]["as told"] for r in rs)]
        print(f"{rung}: {', '.join(summary[rung]['statuses'])}; max joint error "
              f"{min(e):.3f}-{max(e):.3f} rad (median {np.median(e):.3f}); refit from "
              f"the truth, cost per residual / error: {', '.join(ft)}", flush=True)
    emit(a.json, __file__, {"args": vars(a), "summary": summary, "runs": rows})


if __name__ == "__main__":
    main()
