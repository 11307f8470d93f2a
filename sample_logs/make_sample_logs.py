"""Regenerate the shipped sample logs (deterministic: fixed seeds).

    python sample_logs/make_sample_logs.py

model_o_C.mcap: the Model O holding the cylinder C (simulator, default noise and
mismatch), 30 twiddle steps: informative moves until the online estimator converged,
random moves after that (for ``handcli track``). t42_MC.mcap: the T42 holding the
middle cuboid, 20 random twiddles (``handcli twiddle --sim``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def model_o() -> None:
    from handcli.estimation.filter import FilterSettings
    from handcli.estimation.online import estimate_online
    from handcli.logs.writer import LogWriter
    from handcli.model.hand import load_hand
    from handcli.sim.world import SimWorld

    out = HERE / "model_o_C.mcap"
    out.unlink(missing_ok=True)
    hand = load_hand("model_o")
    world = SimWorld(hand, "C", seed=1)
    with LogWriter(out, hand_yaml=Path(hand.source).read_text(encoding="utf-8"),
                   sim_model=world.sim_model(),
                   metadata={"made_by": "sample_logs/make_sample_logs.py", "seed": "1"}) as w:
        res = estimate_online(world, FilterSettings(), np.random.default_rng(1), w,
                              max_steps=30, stop_at_convergence=False)
    print(f"{out.name}: online estimate converged={res.converged}")


def t42() -> None:
    out = HERE / "t42_MC.mcap"
    subprocess.run([sys.executable, "-m", "handcli.cli.app", "twiddle", "--sim", "--hand",
                    "t42", "--object", "MC", "--steps", "20", "--seed", "2", "-o", str(out),
                    "--overwrite"], check=True)


if __name__ == "__main__":
    model_o()
    t42()
