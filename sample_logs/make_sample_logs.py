"""Regenerate the shipped sample logs (deterministic: fixed seeds).

    python sample_logs/make_sample_logs.py [model_o] [t42]

Both logs come from the model world without a lab's calibration errors
(``Mismatch.idealised()``: one mismatch factor per hand, contacts 0.5 mm off, exact
motor zeros and camera, a grasp screened to survive the twiddles), running the online
estimator (Algorithm 2) with the paper's random twiddles for 30 steps, on past its
convergence (the steps after it are for ``handcli track``). They show the estimator
working as the paper describes it; the README's tables measure it in the worlds with
a lab's errors and in the physics world.

- model_o_C.mcap: the Model O holding the cylinder C (10,000 particles, seed 1).
- t42_MC.mcap: the T42 holding the middle cuboid MC (1,000 particles, seed 2).

The twiddles and the filter draw from one generator, so a change of the filter that
changes its random draws changes the recorded moves too. After regenerating the logs,
rerun ``python benchmarks/sample_logs.py --json benchmarks/results/sample_logs.json``
and ``python benchmarks/render_readme.py`` (the README quotes what ``handcli estimate``
reports on them); ``tests/test_estimation_session.py`` checks that this script still
makes the shipped logs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def online_log(hand_name: str, obj: str, particles: int, seed: int) -> Path:
    """Record one online estimation run to ``<hand>_<object>.mcap`` beside this script."""
    from handcli.description import load_hand
    from handcli.estimation.filter import FilterSettings
    from handcli.estimation.session import EstimationSettings
    from handcli.logs.writer import LogWriter
    from handcli.run.online import estimate_online
    from handcli.run.policy import TwiddleSettings
    from handcli.sim.world import Mismatch, SimWorld

    # the hand-parameter fit told this world's errors: one pulley factor per hand and an
    # exact camera-to-hand calibration
    idealised_fit = EstimationSettings(per_finger_fit=False, camera_pos_prior=0.0,
                                       camera_rot_prior_deg=0.0)
    out = HERE / f"{hand_name}_{obj}.mcap"
    out.unlink(missing_ok=True)
    hand = load_hand(hand_name)
    world = SimWorld(hand, obj, seed=seed, mismatch=Mismatch.idealised())
    with LogWriter(out, hand_yaml=Path(hand.source).read_text(encoding="utf-8"),
                   sim_model=world.sim_model(),
                   metadata={"made_by": "sample_logs/make_sample_logs.py",
                             "seed": str(seed)}) as w:
        res = estimate_online(world, FilterSettings(n_particles=particles),
                              np.random.default_rng(seed), w,
                              twiddle=TwiddleSettings(strategy="random", max_steps=30),
                              stop_at_convergence=False, estimation=idealised_fit)
    print(f"{out.name}: online estimate converged={res.converged} after "
          f"{res.iterations} iterations, {out.stat().st_size / 1e3:.0f} kB")
    return out


if __name__ == "__main__":
    import sys

    which = sys.argv[1:] or ["model_o", "t42"]
    if "model_o" in which:
        online_log("model_o", "C", 10_000, 1)
    if "t42" in which:
        online_log("t42", "MC", 1_000, 2)
