"""How far the MuJoCo physics world departs from the paper's model, per preset object.

For every preset object (Model O: C, SC, TTP, TP, DC; T42: TC, MC, LC), for each
fingertip friction and tendon stiffness asked for, one :class:`PhysicsWorld` (seed
``--seed``, no sensor noise, so only the physics departs) runs ``--steps`` accepted
twiddle steps drawn by :func:`handcli.run.policy.random_twiddle` (amplitude
``--amplitude``, window 2 x amplitude, moves from ``default_rng([seed, 1])``), and
:func:`handcli.sim.physics.departures.measure_step` measures each step:
contact roll and slide on the fingertip (mm), the real contact's distance from the
YAML contact point (mm), tendon stretch as a fraction of the move, Gamma's miss of
the true joints (rad; also with the real tendon take-up), Lambda's miss of the tag
motion from the true joints (mm, rad), the whole model's prediction miss (mm), the
settle time (s) and CPU per step (s). Medians over steps (and fingers) are reported.

    python benchmarks/physics_departures.py [--objects C,MC] [--friction 0.5,1.0]
        [--stiffness 5e4,5e5] [--steps 20] [--amplitude 0.15] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from _results import print_world_row  # benchmarks/_results.py

from handcli.description import load_hand
from handcli.errors import GraspError
from handcli.run.policy import random_twiddle
from handcli.sim.objects import OBJECTS
from handcli.sim.physics.departures import measure_step
from handcli.sim.physics.params import PhysicsParams
from handcli.sim.physics.world import PhysicsWorld
from handcli.sim.world import NoiseModel

PER_FINGER = ("roll_mm", "slide_mm", "contact_offset_mm")
PER_STEP = ("stretch_fraction", "gamma_miss_rad", "gamma_stretch_miss_rad", "lambda_miss_mm",
            "lambda_miss_rad", "prediction_miss_mm", "tag_move_mm", "joint_move_rad",
            "settle_s")


def run_one(obj: str, friction: float, stiffness: float, steps: int, amplitude: float,
            seed: int, max_tries: int = 200) -> dict:
    """One world, ``steps`` accepted steps: medians of every departure (module doc)."""
    preset = OBJECTS[obj]
    hand = load_hand(preset.hand)
    params = PhysicsParams(friction=friction, tendon_stiffness=stiffness)
    out: dict = {"object": obj, "hand": preset.hand, "friction": friction,
                 "tendon_stiffness": stiffness}
    c0 = time.process_time()
    try:
        world = PhysicsWorld(hand, obj, seed=seed, params=params,
                             noise=NoiseModel(0.0, 0.0, 0.0))
    except GraspError as exc:
        return out | {"error": str(exc)}
    out["grasp_cpu_s"] = time.process_time() - c0
    out["grasp_tip_force_n"] = world.tip_forces().round(2).tolist()
    rng = np.random.default_rng([seed, 1])
    deps, cpu, refused, tries = [], [], 0, 0
    while len(deps) < steps and tries < max_tries:
        tries += 1
        du = random_twiddle(rng, world.u0, world.u_command, amplitude)
        c1 = time.process_time()
        _, dep = measure_step(world, du)
        cpu.append(time.process_time() - c1)
        if dep is None:
            refused += 1
            continue
        deps.append(dep)
    out |= {"steps": len(deps), "refused": refused,
            "cpu_per_step_s": float(np.median(cpu)) if cpu else float("nan"),
            "gamma_failed": int(sum(d.gamma_failed for d in deps))}
    for k in PER_FINGER:
        v = np.concatenate([getattr(d, k) for d in deps]) if deps else np.array([np.nan])
        out[k] = float(np.nanmedian(v))
    for k in PER_STEP:
        v = np.array([getattr(d, k) for d in deps]) if deps else np.array([np.nan])
        out[k] = float(np.nanmedian(v))
    out["settle_max_s"] = float(max(d.settle_s for d in deps)) if deps else float("nan")
    return out


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--friction", default="0.5,1.0")
    ap.add_argument("--stiffness", default="5e4,5e5", help="tendon stiffness, N/m")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--amplitude", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = []
    for obj in [o.strip().upper() for o in a.objects.split(",") if o.strip()]:
        for mu in _floats(a.friction):
            for k in _floats(a.stiffness):
                row = run_one(obj, mu, k, a.steps, a.amplitude, a.seed)
                rows.append(row)
                if not a.json:
                    _print_row(row)
                    sys.stdout.flush()
    if a.json:
        print(json.dumps({"amplitude_rad": a.amplitude, "seed": a.seed, "steps": a.steps,
                          "rows": rows}, indent=1))
    return 0


def _print_row(r: dict) -> None:
    print_world_row(r, None if "error" in r else (
        f"steps {r['steps']:2d} refused {r['refused']:2d} | roll "
        f"{r['roll_mm']:.2f} slide {r['slide_mm']:.2f} offset {r['contact_offset_mm']:.2f} mm"
        f" | stretch {r['stretch_fraction']:.2f} | gamma {r['gamma_miss_rad']:.4f} "
        f"({r['gamma_stretch_miss_rad']:.4f} with take-up) rad | lambda "
        f"{r['lambda_miss_mm']:.2f} mm {r['lambda_miss_rad']:.4f} rad | pred "
        f"{r['prediction_miss_mm']:.2f} of {r['tag_move_mm']:.2f} mm | settle "
        f"{r['settle_s']:.3f} (max {r['settle_max_s']:.3f}) s | cpu "
        f"{r['cpu_per_step_s']:.3f} s"))


if __name__ == "__main__":
    raise SystemExit(main())
