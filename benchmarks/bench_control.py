"""Controller compute per iteration: POM Jacobian (eq. 13) + step, Model O, one configuration.

Timed per iteration (median and mean over --repeats after a warm-up, which also
compiles the numba Gamma kernel): ``pom_jacobian`` (one batched Gamma call of 2F = 6
perturbed moves, Lambda, differences) and the step (``dls_step`` / ``transpose_step``),
for translation rows (handwriting) and SE(3) rows. Also timed, for reference: the
model reachability prediction made once per waypoint before moving (``predict_reach``,
an open-loop rollout of up to 25 steps). The tracking update (100 particles) is the
estimator's and is not included here. Target (issue 6): Jacobian + step + tracking
update <= 2 ms.

    python benchmarks/bench_control.py [--repeats 500] [--threads N] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from handcli.control.controller import dls_step, predict_reach, transpose_step
from handcli.control.jacobian import pom_jacobian
from handcli.model.grasp_frame import grasp_frame
from handcli.model.hand import load_hand
from handcli.model.kinematics import contacts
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
        lambda: predict_reach(hand, C, pom, goal, u, (u - 1, u + 1)), max(20, repeats // 20))
    out["target_ms"] = 2.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=500)
    ap.add_argument("--threads", type=int, default=0,
                    help="numba threads for Gamma (0: numba's default)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.threads:
        import numba

        numba.set_num_threads(a.threads)
    r = run(a.repeats)
    if a.json:
        print(json.dumps(r))
        return
    print(f"Model O, one configuration, {a.repeats} repeats (median / mean, ms):")
    for k, v in r.items():
        if isinstance(v, dict):
            print(f"  {k:30s} {v['median_ms']:7.3f} / {v['mean_ms']:7.3f}")
    print(f"  target (Jacobian + step + tracking update): <= {r['target_ms']} ms")


if __name__ == "__main__":
    main()
