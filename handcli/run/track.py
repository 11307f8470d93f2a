"""The tracking pipeline (Sec. 4): estimate online, hand over, track further twiddles.

:func:`track_online` runs Algorithm 2 on a backend until convergence, hands the
posterior over to a small :class:`~handcli.estimation.tracking.Tracker` (drawn from the
weighted posterior, centred on the estimate's point), then makes random twiddles
inside the safe window, stepping the tracker with each and recording everything to
one log. A move the backend refuses is counted and reported, never dropped silently.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation.session import EstimateResult, IterationRecord, StepData
from handcli.estimation.tracking import REJUVENATION_STD, Tracker, TrackRecord, model_share
from handcli.run.backend import Backend
from handcli.run.config import Config
from handcli.run.online import estimate_online, observation_of
from handcli.run.policy import random_twiddle
from handcli.run.recorder import Recorder, RunSummary, write_frames

Array = NDArray[np.float64]


@dataclass
class TrackRun:
    """What :func:`track_online` did."""

    estimate: EstimateResult
    tracker: Tracker
    refused: int = 0
    refusal_reasons: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        out = self.tracker.summary()
        out["refused_moves"] = self.refused
        if self.refusal_reasons:
            out["refusal_reasons"] = self.refusal_reasons[:5]
        out["estimate"] = {"converged": self.estimate.converged,
                           "iterations": self.estimate.iterations,
                           "max_abs_error_rad": self.estimate.max_abs_error_rad}
        return out


MAX_TRACK_STEPS = 10_000
"""The most twiddles ``track`` makes after the estimate (as twiddle.max_steps)."""


def check_track_steps(steps: int) -> None:
    """Raise InputError unless ``steps`` is in 1..MAX_TRACK_STEPS (``--steps``)."""
    if not 0 < steps <= MAX_TRACK_STEPS:
        raise InputError(f"--steps: expected a number in 1..{MAX_TRACK_STEPS}, found {steps}")


def track_online(backend: Backend, cfg: Config, rng: np.random.Generator,
                 recorder: Recorder, steps: int, *, u_range: Array | None = None,
                 on_iteration: Callable[[IterationRecord], None] | None = None,
                 on_step: Callable[[TrackRecord], None] | None = None,
                 on_refused: Callable[[int, str], None] | None = None) -> TrackRun:
    """Estimate on ``backend``, then track ``steps`` random twiddles.

    Args:
        cfg: the run's configuration (filter, twiddles, tracking particles).
        recorder: every step of both phases is written and flushed as it happens.
        steps: twiddles to track after the estimate (> 0).
        u_range: (F, 2) calibrated safe range, rad, or None.
        on_refused: called with (tracking step, reason) for each refused move.
    Raises:
        InputError: ``steps`` <= 0, or the POM tag not seen after the estimate.
    """
    check_track_steps(steps)
    hand = backend.hand
    settings = cfg.filter_for(hand)
    tw = cfg.twiddle
    est = estimate_online(backend, settings, rng, recorder, twiddle=tw,
                          estimation=cfg.estimation, u_range=u_range,
                          on_iteration=on_iteration)
    cam = np.asarray(backend.camera_in_hand, dtype=float)
    summary = RunSummary(steps)
    now = backend.initial_frames(3)
    write_frames(recorder, hand, now, summary, None)
    anchor = observation_of(now.frames, cam, settings, tw.frames)
    if anchor is None:
        raise InputError("the POM tag was not seen after estimation")
    tracker = Tracker(est.hand, est.particles, anchor, settings, rng, cfg.tracking.particles,
                      weights=est.weights, point=est.mean, rejuvenation_std=REJUVENATION_STD,
                      model_std=model_share(est.std, est.std_filter))
    run = TrackRun(est, tracker)
    fi = hand.finger_columns
    u_prev = np.asarray(now.frames[-1].motor_position, dtype=float)[fi]
    k0 = est.steps_used
    win = tw.half_window()
    for k in range(steps):
        du = random_twiddle(rng, backend.u0, backend.u_command, tw.amplitude, win, u_range)
        tl = backend.step_frames(du)
        if not tl.ok:
            run.refused += 1
            run.refusal_reasons.append(tl.reason)
            recorder.event(int(now.t_end_ns), "note", text=f"tracking step {k + 1}: move "
                           f"refused ({tl.reason})")
            if on_refused is not None:
                on_refused(k + 1, tl.reason)
            continue
        recorder.event(tl.t_command_ns, "step", index=k0 + k, phase="track")
        recorder.motor_command(tl.t_command_ns, hand.motor_names, tl.u_command)
        write_frames(recorder, hand, tl, summary, tl.t_settled_ns)
        obs = observation_of(tl.usable(), cam, settings, tw.frames)
        last = tl.frames[-1]
        u_new = np.asarray(last.motor_position, dtype=float)[fi]
        rec = tracker.step(StepData(u_new - u_prev, obs, last.c_true, u_new))
        recorder.joint_estimate(tl.t_end_ns, hand.joint_names, tracker.mean(),
                                tracker.std())
        recorder.flush()
        if on_step is not None:
            on_step(rec)
        u_prev = u_new
        now = tl
    return run
