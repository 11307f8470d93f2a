"""Whole online runs, timed per move: distributions over every iteration of real runs.

What runs: ``estimate_online`` on the model world of the Model O, as ``handcli estimate
--sim --seed S`` does (the default configuration: 10,000 particles, active twiddles
with the lookahead move choice, tempering, the refinement), for each seed of
``--seeds``, after one untimed run that loads or compiles every kernel. Every call of
the run's stages is timed, wall (``perf_counter``) and CPU (``process_time``: every
thread of this process, so the kernels' worker threads count; on a machine shared with
other jobs the CPU time is the figure a quiet machine would show as wall):

- ``update``: ``Estimation.step`` (the filter step and the refinement, with the
  convergence checks), and inside it ``filter_step`` (``ParticleFilter.step``, every
  tempering stage) and ``refinement`` (``refine``, when it runs);
- ``move_choice``: ``choose_move`` (the active strategy's lookahead over candidate
  moves, or a random move once the particles agree);
- ``world_step``: the simulated hand's and camera's own time (``step_frames``:
  Gamma of the true hand, the frames, the tag noise);
- ``whole``: one ``estimate_online`` call; ``whole_beyond_world`` is it less
  ``world_step`` (the compute the estimate adds to the hand's and camera's time).

Each row gives median, p90 and max over all the calls of all the seeds, and how many.
Then, on one state of a run (iteration ``--at`` of the first seed, a copy of the filter
with a fresh seeded Generator each repeat):

- ``filter_step_compiled`` beside ``filter_step_numpy``: the same step with Gamma, the
  grasp frames and the likelihood on their batched numpy reference paths
  (``gamma(..., compiled=False)``, ``grasp_frames_of_numpy``,
  ``predict_log_likelihood_numpy``): the baseline an engineer would write first;
- ``tracker_step``: the shipped :class:`handcli.estimation.tracking.Tracker` (100
  particles handed over from the converged estimate) stepping through moves of the
  run's world.

Targets on a quiet machine (issue 21): p90 of an online filter iteration <= 15 ms;
move choice <= 20 ms; a whole online estimate on the default seed <= 3 s of compute
beyond the hand's and camera's own time.

    python benchmarks/bench_runs.py [--seeds 0 1 2] [--repeats 9] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import copy
import functools
import os
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from typing import Any

import numpy as np
from _results import add_json_option, emit  # benchmarks/_results.py

import handcli.estimation.session as session_mod
import handcli.run.online as online_mod
from handcli.description import load_hand
from handcli.estimation import hand_model as filter_mod  # where the filter calls the model
from handcli.estimation.filter import ParticleFilter
from handcli.estimation.likelihood import predict_log_likelihood_numpy
from handcli.estimation.session import Estimation, StepData
from handcli.estimation.tracking import Tracker
from handcli.model.grasp_frame import grasp_frames_of_numpy
from handcli.run.config import load_config
from handcli.run.online import estimate_online
from handcli.run.recorder import NullRecorder
from handcli.run.worlds import make_world

Timings = dict[str, list[tuple[float, float]]]


@contextmanager
def patched(obj: Any, name: str, wrapper: Callable[[Callable[..., Any]], Callable[..., Any]]):
    saved = getattr(obj, name)
    setattr(obj, name, wrapper(saved))
    try:
        yield
    finally:
        setattr(obj, name, saved)


def timed(key: str, into: Timings) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """A wrapper recording (wall ms, CPU ms) of every call under ``key``."""
    def wrap(fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def run(*a: Any, **k: Any) -> Any:
            c0, t0 = time.process_time(), time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                into.setdefault(key, []).append(((time.perf_counter() - t0) * 1e3,
                                                 (time.process_time() - c0) * 1e3))
        return run
    return wrap


def one_run(seed: int, into: Timings) -> dict:
    """One ``estimate --sim --seed seed`` (default configuration), every stage timed."""
    cfg = load_config(None, {})
    hand = load_hand("model_o")
    settings = cfg.filter_for(hand)
    world = make_world(hand, cfg.world, seed)
    rng = np.random.default_rng(seed)
    with patched(Estimation, "step", timed("update", into)), \
            patched(ParticleFilter, "step", timed("filter_step", into)), \
            patched(session_mod, "refine", timed("refinement", into)), \
            patched(online_mod, "choose_move", timed("move_choice", into)), \
            patched(world, "step_frames", timed("world_step", into)):
        n_world = len(into.get("world_step", []))
        c0, t0 = time.process_time(), time.perf_counter()
        res = estimate_online(world, settings, rng, NullRecorder(), twiddle=cfg.twiddle,
                              estimation=cfg.estimation)
        whole = ((time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3)
    world_steps = into.get("world_step", [])[n_world:]
    into.setdefault("whole", []).append(whole)
    into.setdefault("whole_beyond_world", []).append(
        (whole[0] - sum(w for w, _ in world_steps), whole[1] - sum(c for _, c in world_steps)))
    return {"seed": seed, "iterations": res.iterations, "converged": bool(res.converged),
            "particles": settings.n_particles, "whole_wall_ms": round(whole[0], 1),
            "whole_cpu_ms": round(whole[1], 1)}


def dist(samples: list[tuple[float, float]]) -> dict:
    w = np.array([s[0] for s in samples])
    c = np.array([s[1] for s in samples])

    def d(a: np.ndarray) -> dict:
        return {"median_ms": round(float(np.median(a)), 2),
                "p90_ms": round(float(np.percentile(a, 90)), 2),
                "max_ms": round(float(a.max()), 2)}
    return {"n": len(w), "wall": d(w), "cpu": d(c)}


@contextmanager
def numpy_paths():
    """Gamma, grasp frames and likelihood of the filter on their batched numpy paths."""
    saved = filter_mod.gamma, filter_mod.grasp_frames_of, filter_mod.predict_log_likelihood
    filter_mod.gamma = functools.partial(saved[0], compiled=False)
    filter_mod.grasp_frames_of = lambda hand, c, cs=None: grasp_frames_of_numpy(hand, c)
    filter_mod.predict_log_likelihood = predict_log_likelihood_numpy
    try:
        yield
    finally:
        filter_mod.gamma, filter_mod.grasp_frames_of, filter_mod.predict_log_likelihood = saved


def step_state(seed: int, at: int) -> tuple[ParticleFilter, Any, Any, Any, Any]:
    """The filter of a seeded online run just before its iteration ``at``, that
    iteration's move and observation, and the run's world and estimate."""
    cfg = load_config(None, {})
    hand = load_hand("model_o")
    settings = cfg.filter_for(hand)
    world = make_world(hand, cfg.world, seed)
    seen: list[tuple[ParticleFilter, Any, Any]] = []

    def keep(fn: Callable[..., Any]) -> Callable[..., Any]:
        def run(self: ParticleFilter, du: Any, obs: Any) -> Any:
            if self.settings.n_particles == settings.n_particles and len(seen) < at:
                seen.append((copy.copy(self), np.array(du, copy=True), obs))
            return fn(self, du, obs)
        return run

    with patched(ParticleFilter, "step", keep):
        res = estimate_online(world, settings, np.random.default_rng(seed), NullRecorder(),
                              twiddle=cfg.twiddle, estimation=cfg.estimation)
    pf, du, obs = seen[min(at, len(seen)) - 1]
    return pf, du, obs, world, res


def bench_step(pf: ParticleFilter, du: Any, obs: Any, repeats: int, seed: int) -> dict:
    samples = []
    for i in range(repeats + 1):
        f = copy.copy(pf)        # step() replaces the state arrays, never writes into them
        f.rng = np.random.default_rng(seed + i)
        c0, t0 = time.process_time(), time.perf_counter()
        f.step(du, obs)
        if i:                                            # the first: warm-up
            samples.append(((time.perf_counter() - t0) * 1e3,
                            (time.process_time() - c0) * 1e3))
    return dist(samples)


def bench_tracker(pf: ParticleFilter, world: Any, steps: int, seed: int) -> dict:
    """The shipped Tracker, handed the particles of a run's last iteration, through ``steps``
    random moves of +-0.1 rad of that run's world (anchored at a step of no move)."""
    rng = np.random.default_rng(seed)
    hand = pf.hand
    still = world.step_frames(np.zeros(hand.n_fingers))
    anchor = online_mod.observation_of(still.frames, np.asarray(world.camera_in_hand),
                                       pf.settings, "all")
    tr = Tracker(hand, pf.particles, anchor, pf.settings, rng, weights=pf.weights)
    samples = []
    cam = np.asarray(world.camera_in_hand)
    for _ in range(steps):
        du = rng.uniform(-0.1, 0.1, hand.n_fingers)
        timeline = world.step_frames(du)
        obs = online_mod.observation_of(timeline.frames, cam, pf.settings, "all")
        st = StepData(np.asarray(du, dtype=float), obs, None, None)
        c0, t0 = time.process_time(), time.perf_counter()
        tr.step(st)
        samples.append(((time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3))
    return dist(samples[1:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--repeats", type=int, default=9, help="repeats of the one-state steps")
    ap.add_argument("--at", type=int, default=2, help="iteration of the one-state steps")
    ap.add_argument("--track-steps", type=int, default=30)
    add_json_option(ap, "the result as JSON")
    a = ap.parse_args()
    load = os.getloadavg()
    one_run(a.seeds[0], {})                               # kernels loaded or compiled
    timings: Timings = {}
    runs = [one_run(s, timings) for s in a.seeds]
    result: dict = {"seeds": a.seeds, "cpus": os.cpu_count(),
                    "load_average_before": [round(x, 2) for x in load], "runs": runs,
                    "per_call": {k: dist(v) for k, v in timings.items()}}
    default = [r for r in runs if r["seed"] == 0]
    pf, du, obs, _, _ = step_state(a.seeds[0], a.at)
    result["one_state"] = {"seed": a.seeds[0], "iteration": a.at,
                           "filter_step_compiled": bench_step(pf, du, obs, a.repeats, 7)}
    with numpy_paths():
        result["one_state"]["filter_step_numpy"] = bench_step(pf, du, obs, a.repeats, 7)
    c, n = result["one_state"]["filter_step_compiled"], result["one_state"]["filter_step_numpy"]
    result["one_state"]["numpy_over_compiled_cpu"] = round(
        n["cpu"]["median_ms"] / c["cpu"]["median_ms"], 2)
    final, _, _, world_f, _ = step_state(a.seeds[0], 10**6)
    result["tracker_step"] = bench_tracker(final, world_f, a.track_steps, 11)
    result["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    pc = result["per_call"]
    result["targets"] = {
        "filter_step_p90_cpu_ms": [pc["filter_step"]["cpu"]["p90_ms"], 15.0],
        "move_choice_p90_cpu_ms": [pc["move_choice"]["cpu"]["p90_ms"], 20.0],
        "whole_beyond_world_seed0_cpu_ms": [
            None if not default else round(timings["whole_beyond_world"][
                a.seeds.index(0)][1], 1), 3000.0]}
    for k, v in pc.items():
        print(f"{k:20s} n={v['n']:4d}  cpu median {v['cpu']['median_ms']:8.1f}  p90 "
              f"{v['cpu']['p90_ms']:8.1f}  max {v['cpu']['max_ms']:8.1f} ms   wall median "
              f"{v['wall']['median_ms']:8.1f}  p90 {v['wall']['p90_ms']:8.1f} ms",
              file=sys.stderr)
    for k in ("filter_step_compiled", "filter_step_numpy"):
        v = result["one_state"][k]
        print(f"{k:20s} cpu median {v['cpu']['median_ms']:.1f} ms, wall median "
              f"{v['wall']['median_ms']:.1f} ms", file=sys.stderr)
    v = result["tracker_step"]
    print(f"tracker_step         cpu median {v['cpu']['median_ms']:.2f} p90 "
          f"{v['cpu']['p90_ms']:.2f} ms", file=sys.stderr)
    print(f"load average {load[0]:.1f} before, {os.getloadavg()[0]:.1f} after", file=sys.stderr)
    emit(a.json, __file__, result)


if __name__ == "__main__":
    main()
