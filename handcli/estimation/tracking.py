"""Tracking (Sec. 4): keep the configuration current with ~100 particles as the hand moves.

After convergence the particle set is downsampled by weight to 100 particles and the
same filter step (Gamma, eq. 9 prediction, eq. 11 weights) runs at camera rate; the
estimate is the particles' weighted mean (no refinement: latency matters here).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from handcli.estimation import resampling
from handcli.estimation.filter import FilterSettings, ParticleFilter
from handcli.estimation.likelihood import Observation
from handcli.estimation.session import StepData
from handcli.model.hand import HandModel

Array = NDArray[np.float64]


@dataclass
class TrackRecord:
    step: int
    latency_ms: float
    max_std: float
    max_abs_error_rad: float | None
    observed: bool


def warm_up(hand: HandModel) -> None:
    """Run the compiled kernels once on tiny inputs so that no measured step pays for
    numba's compilation (or loading its cache)."""
    from handcli.estimation.likelihood import predict_log_likelihood
    from handcli.model.grasp_frame import grasp_frames_of
    from handcli.model.motion import gamma

    c = np.tile([0.5, 0.4], hand.n_fingers)[None]
    c2, _ = gamma(hand, c, np.zeros(hand.n_fingers))
    G = grasp_frames_of(hand, c2)
    predict_log_likelihood(G, G, np.eye(4), np.eye(4), 1e-3, 1e-2)


class Tracker:
    """A small particle filter started from an estimate's particles.

    Args:
        particles: (N, 2F) particles of a converged estimate (equally weighted).
        anchor: the perceived POM at the start of tracking (hand frame).
        n: number of tracking particles (Sec. 4: 100).
    """

    def __init__(self, hand: HandModel, particles: Array, anchor: Observation,
                 settings: FilterSettings, rng: np.random.Generator, n: int = 100) -> None:
        warm_up(hand)
        idx = resampling.systematic(np.full(len(particles), 1.0 / len(particles)), rng, n)
        # one stage per step (plain SIR, as the paper's tracker): measured 0.2 ms median
        # against 0.6 ms with tempering, for the same error
        s = FilterSettings(**{**settings.__dict__, "n_particles": n, "max_stages": 1})
        self.pf = ParticleFilter(hand, s, rng, particles=np.asarray(particles)[idx])
        self.pf.observe_initial(anchor)
        self.records: list[TrackRecord] = []

    def mean(self) -> Array:
        return self.pf.mean()

    def step(self, st: StepData) -> TrackRecord:
        t = time.perf_counter()
        self.pf.step(st.du, st.obs)
        mean = self.pf.mean()
        dt = (time.perf_counter() - t) * 1e3
        err = None if st.truth is None else float(np.max(np.abs(mean - st.truth)))
        rec = TrackRecord(len(self.records) + 1, dt, float(np.max(self.pf.std())), err,
                          st.obs is not None)
        self.records.append(rec)
        return rec

    def summary(self) -> dict:
        lat = np.array([r.latency_ms for r in self.records]) if self.records else np.zeros(1)
        errs = [r.max_abs_error_rad for r in self.records if r.max_abs_error_rad is not None]
        return {
            "steps": len(self.records),
            "particles": len(self.pf.particles),
            "latency_ms_median": float(np.median(lat)),
            "latency_ms_p95": float(np.percentile(lat, 95)),
            "latency_ms_max": float(np.max(lat)),
            "max_abs_error_rad_median": float(np.median(errs)) if errs else None,
            "max_abs_error_rad_max": float(np.max(errs)) if errs else None,
            "joints": dict(zip(self.pf.hand.joint_names, self.mean().tolist(), strict=True)),
            "per_step": [r.__dict__ for r in self.records],
        }
