"""Controller compute per iteration: POM Jacobian (eq. 13) + step, Model O, one configuration.

Timed per iteration (median and mean over --repeats after a warm-up, which also
compiles the numba Gamma kernel): ``pom_jacobian`` (one batched Gamma call of 2F = 6
perturbed moves, Lambda, differences) and the step (``dls_step`` / ``transpose_step``),
for translation rows (handwriting) and SE(3) rows. Also timed, for reference: the
model reachability prediction made once per waypoint before moving (``predict_reach``,
an open-loop rollout of up to 25 steps). The commanded move as the write session makes
it (``model_step``: the step line-searched on the model and, for dls, refined by 3
quasi-Newton steps on it) and the session's per-move update (the 100-particle
tracker step plus the POM filter's Gamma, Lambda, predict and update);
``iteration_write_dls`` is their sum. Target (issue 6): Jacobian + step + tracking
update <= 2 ms.

    python benchmarks/bench_control.py [--repeats 500] [--threads N] [--json [PATH]]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from _results import STDOUT, add_json_option, write_document  # benchmarks/_results.py

from handcli.control.controller import (
    ControlSettings,
    dls_step,
    model_step,
    predict_reach,
    transpose_step,
)
from handcli.control.jacobian import pom_jacobian
from handcli.control.pom_filter import PomFilter
from handcli.description import load_hand
from handcli.estimation.filter import FilterSettings
from handcli.estimation.likelihood import Observation
from handcli.estimation.session import StepData
from handcli.estimation.tracking import Tracker
from handcli.model.grasp_frame import grasp_frame, grasp_frames_of
from handcli.model.kinematics import contacts
from handcli.model.motion import gamma
from handcli.model.pom import grasp_motion, lambda_pom
from handcli.model.se3 import make_pose

C = np.array([1.03, 0.56, 0.92, 0.68, 0.61, 0.55])


def _time(fn, repeats: int) -> dict:
    for _ in range(5):
        fn()
    t = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn()
        t[k] = time.perf_counter() - t0
    return {"median_ms": float(np.median(t) * 1e3), "mean_ms": float(np.mean(t) * 1e3)}


def run(repeats: int) -> dict:
    hand = load_hand("model_o")
    G = grasp_frame(contacts(hand, C[None]))[0]
    pom = make_pose(G[:3, :3], G[:3, 3] + [0.0, 0.0, 0.05])
    err3 = np.array([0.0, 0.006, 0.0])
    err6 = np.array([0.0, 0.006, 0.0, 0.0, 0.002, 0.0])
    out: dict = {"hand": "model_o", "configuration_rad": C.tolist(), "repeats": repeats}
    out["jacobian_translation"] = _time(lambda: pom_jacobian(hand, C, pom), repeats)
    out["jacobian_se3"] = _time(lambda: pom_jacobian(hand, C, pom, rows="se3"), repeats)
    J3 = pom_jacobian(hand, C, pom)
    out["dls_step_translation"] = _time(lambda: dls_step(J3, err3), repeats)
    out["transpose_step_translation"] = _time(lambda: transpose_step(J3, err3), repeats)
    out["iteration_translation_dls"] = _time(
        lambda: dls_step(pom_jacobian(hand, C, pom), err3), repeats)
    out["iteration_se3_dls"] = _time(
        lambda: dls_step(pom_jacobian(hand, C, pom, rows="se3") * [[1], [1], [1], [0.02],
                                                                    [0.02], [0.02]], err6),
        repeats)
    u = hand.tendon_motor(C)
    goal = pom[:3, 3] + err3
    out["predict_reach_per_waypoint"] = _time(
        lambda: predict_reach(hand, C, pom, goal, u, (u - 1, u + 1),
                              settings=ControlSettings(tol=2e-4)), max(20, repeats // 20))
    window = (u - 1, u + 1)
    out["model_step_translation_dls"] = _time(
        lambda: model_step(hand, C, pom, goal, u, window, inner=3), repeats)
    out["model_step_translation_transpose"] = _time(
        lambda: model_step(hand, C, pom, goal, u, window,
                           settings=ControlSettings(controller="transpose"), inner=1), repeats)
    # the write session's per-move update: the 100-particle tracker and the POM filter
    rng = np.random.default_rng(0)
    settings = FilterSettings(n_particles=100)
    du = np.array([0.01, -0.01, 0.02])
    c_new, _ = gamma(hand, C[None], du[None])
    moved = lambda_pom(hand, C[None], c_new, pom)[0]
    tracker = Tracker(hand, C + rng.normal(0.0, 0.005, (100, 6)), Observation(pom, 9),
                      settings, rng, 100)
    # there and back, so that the cloud stays at the grasp over the repeats
    steps = [(du, StepData(du, Observation(moved, 9), None, u + du), moved),
             (-du, StepData(-du, Observation(pom, 9), None, u), pom)]
    k = [0]

    def track_and_fuse() -> None:
        d, st, z = steps[k[0] % 2]
        k[0] += 1
        c0 = tracker.mean()
        tracker.step(st)
        c1, _ = gamma(hand, c0[None], d[None])
        G = grasp_frames_of(hand, np.stack([c0, c1[0]]))
        f = PomFilter(z, 2.8e-8, 1.1e-5)
        f.predict(grasp_motion(G[:1], G[1:])[0])
        f.update(z, 2.8e-8, 1.1e-5)

    out["track_and_fuse_100"] = _time(track_and_fuse, repeats)
    out["iteration_write_dls"] = {
        k: out["model_step_translation_dls"][k] + out["track_and_fuse_100"][k]
        for k in ("median_ms", "mean_ms")}
    out["target_ms"] = 2.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=500)
    ap.add_argument("--threads", type=int, default=0,
                    help="numba threads for Gamma (0: numba's default)")
    add_json_option(ap, "one JSON object on stdout")
    a = ap.parse_args()
    if a.threads:
        import numba

        numba.set_num_threads(a.threads)
    r = run(a.repeats)
    if a.json == STDOUT:
        print(json.dumps(r))
        return
    if a.json:
        write_document(a.json, __file__, r)
    print(f"Model O, one configuration, {a.repeats} repeats (median / mean, ms):")
    for k, v in r.items():
        if isinstance(v, dict):
            print(f"  {k:30s} {v['median_ms']:7.3f} / {v['mean_ms']:7.3f}")
    print(f"  target (Jacobian + step + tracking update): <= {r['target_ms']} ms")


if __name__ == "__main__":
    main()
