"""Tracking (Sec. 4): keep the configuration current with ~100 particles as the hand moves.

After convergence the particle set is downsampled by weight to 100 particles and the
same filter step (Gamma, eq. 9 prediction, eq. 11 weights) runs at camera rate; the
estimate is the particles' weighted mean (no refinement: latency matters here).

Left alone, 100 particles under a sharp likelihood collapse: measured in the model
world, their std fell to about 3e-4 rad within two steps while the error stayed at
0.02-0.035 rad. ``handcli track`` therefore runs the tracker with

- rejuvenation: after every step each particle moves by eq. 10's motion noise
  (Sigma_motion = ``rejuvenation_std``^2 I), so the set stays diverse and can follow
  a configuration its prediction missed;
- the hand's share of the uncertainty: the estimate's reported std carries the
  uncertainty of the hand's parameters (pulley ratios, contacts) beside the
  fixed-hand filter's; the tracker keeps that share (``model_std``) and reports
  ``sqrt(particle variance + model_std^2)`` per joint, as the estimate did.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation import resampling
from handcli.estimation.filter import FilterSettings, ParticleFilter
from handcli.estimation.likelihood import Observation, predict_log_likelihood
from handcli.estimation.session import StepData
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma

Array = NDArray[np.float64]


REJUVENATION_STD = 0.003
"""Eq. 10's motion noise per joint and tracking step that ``handcli track`` uses, rad."""


@dataclass
class TrackRecord:
    """One tracking step: ``std`` (2F,) the reported std and ``abs_error`` (2F,) the
    absolute error (None without truth), rad; ``max_std``, ``max_abs_error_rad`` their
    largest values."""

    step: int
    latency_ms: float
    max_std: float
    max_abs_error_rad: float | None
    observed: bool
    std: list[float] = field(default_factory=list)
    abs_error: list[float] | None = None


def warm_up(hand: HandModel) -> None:
    """Run the compiled kernels once on tiny inputs so that no measured step pays for
    numba's compilation (or loading its cache)."""

    c = np.tile([0.5, 0.4], hand.n_fingers)[None]
    c2, _ = gamma(hand, c, np.zeros(hand.n_fingers))
    G = grasp_frames_of(hand, c2)
    predict_log_likelihood(G, G, np.eye(4), np.eye(4), 1e-3, 1e-2)


def handover_particles(particles: Array, weights: Array | None, point: Array | None, n: int,
                       rng: np.random.Generator) -> Array:
    """n particles (n, 2F) drawn from the weighted posterior, centred on ``point``.

    Args:
        particles: (N, 2F) posterior particles, rad. weights: (N,) or None (equal).
        point: (2F,) the reported configuration or None (the weighted mean).
    """
    c = np.asarray(particles, dtype=float)
    w = np.full(len(c), 1.0 / len(c)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    idx = resampling.systematic(w, rng, n)
    out = c[idx].copy()
    if point is not None:
        out += np.asarray(point, dtype=float) - w @ c
    return out


def model_share(std: Array, std_filter: Array | None) -> Array:
    """(2F,) the hand's share of an estimate's reported std, rad: ``sqrt(max(std^2 -
    std_filter^2, 0))`` (zero when the estimate reports the filter's std alone)."""
    s = np.asarray(std, dtype=float)
    if std_filter is None:
        return np.zeros_like(s)
    return np.sqrt(np.maximum(s ** 2 - np.asarray(std_filter, dtype=float) ** 2, 0.0))


def _tracking_settings(settings: FilterSettings, n: int,
                       rejuvenation_std: float = 0.0) -> FilterSettings:
    """One stage per step (plain SIR, as the paper's tracker): measured 0.2 ms median
    against 0.6 ms with tempering, for the same error; eq. 10's motion noise
    ``rejuvenation_std`` (rad) when given, else the estimate's."""
    noise = rejuvenation_std if rejuvenation_std > 0 else settings.motion_noise
    # the tendon's take-up, when the estimate estimated it, is the hand's (Tracker's
    # ``hand``): the tracker does not carry it as a state
    return FilterSettings(**{**settings.__dict__, "n_particles": n, "max_stages": 1,
                             "motion_noise": noise, "transmission_min": 1.0,
                             "transmission_max": 1.0})


class Tracker:
    """A small particle filter started from an estimate's posterior.

    The hand-over (Sec. 4) draws the tracking particles from the weighted posterior
    (systematic resampling by ``weights``) and shifts them so that their mean is the
    estimate's reported point (the refinement's, when it gave the estimate): the
    tracker starts where the estimate is and with the posterior's spread.

    Args:
        particles: (N, 2F) posterior particles of the estimate, rad.
        anchor: the perceived POM at the start of tracking (hand frame).
        n: number of tracking particles (Sec. 4: 100).
        weights: (N,) their normalised weights; None: equal weights.
        point: (2F,) the estimate's reported configuration, rad; None: the particles'
            weighted mean.
        rejuvenation_std: eq. 10's motion noise per joint added after every step, rad
            (0: none, the plain hand-over the write loop uses).
        model_std: (2F,) the hand's share of the estimate's std, rad (None: none):
            kept in the reported :meth:`std`.
    """

    def __init__(self, hand: HandModel, particles: Array, anchor: Observation,
                 settings: FilterSettings, rng: np.random.Generator, n: int = 100, *,
                 weights: Array | None = None, point: Array | None = None,
                 rejuvenation_std: float = 0.0, model_std: Array | None = None) -> None:
        warm_up(hand)
        if not (np.isfinite(rejuvenation_std) and rejuvenation_std >= 0):
            raise InputError(f"rejuvenation_std: expected a std >= 0 rad, found "
                             f"{rejuvenation_std}")
        self.pf = ParticleFilter(hand, _tracking_settings(settings, n, rejuvenation_std),
                                 rng, particles=handover_particles(particles, weights,
                                                                   point, n, rng))
        self.pf.observe_initial(anchor)
        self.model_var = np.zeros(2 * hand.n_fingers) if model_std is None else \
            np.asarray(model_std, dtype=float) ** 2
        self.records: list[TrackRecord] = []

    def mean(self) -> Array:
        return self.pf.mean()

    def std(self) -> Array:
        """(2F,) the reported std, rad: the particles' and the hand's share."""
        return np.sqrt(self.pf.std() ** 2 + self.model_var)

    def step(self, st: StepData) -> TrackRecord:
        t = time.perf_counter()
        self.pf.step(st.du, st.obs)
        mean = self.pf.mean()
        dt = (time.perf_counter() - t) * 1e3
        std = self.std()
        err = None if st.truth is None else np.abs(mean - st.truth)
        rec = TrackRecord(len(self.records) + 1, dt, float(np.max(std)),
                          None if err is None else float(np.max(err)), st.obs is not None,
                          std.tolist(), None if err is None else err.tolist())
        self.records.append(rec)
        return rec

    def summary(self) -> dict:
        lat = np.array([r.latency_ms for r in self.records]) if self.records else np.zeros(1)
        errs = [r.max_abs_error_rad for r in self.records if r.max_abs_error_rad is not None]
        judged = [r for r in self.records if r.max_abs_error_rad is not None]
        return {
            "max_std_rad_median": float(np.median([r.max_std for r in self.records]))
            if self.records else None,
            "within_2std": None if not judged else
            float(np.mean([r.max_abs_error_rad <= 2 * r.max_std for r in judged])),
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
