"""Online estimation: the twiddle-estimate loop of Algorithm 2 on a live or simulated hand.

Each iteration picks a motor move (Algorithm 2 step 2), executes it, records every
frame of the step to the log, and updates the estimator with the frames seen after
the hand settled.

Moves are random (the paper's ``Actuation.Random()``) or active
(:mod:`handcli.run.active`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation.filter import FilterSettings
from handcli.estimation.likelihood import Observation, average_frames
from handcli.estimation.session import (
    EstimateResult,
    Estimation,
    EstimationSettings,
    IterationRecord,
    StepData,
)
from handcli.model.hand import HandModel
from handcli.run.active import choose_move
from handcli.run.backend import Backend
from handcli.run.policy import TwiddleSettings
from handcli.run.recorder import Recorder, RunSummary, view_hooks, write_frames
from handcli.settings import validate

Array = NDArray[np.float64]

def twiddle_metadata(twiddle: TwiddleSettings) -> dict[str, str]:
    """The run metadata a log keeps of the twiddles' sizes (rad, as strings)."""
    return {"amplitude_rad": str(twiddle.amplitude), "late_amplitude_rad": str(twiddle.late())}


def observation_of(frames: list[Any], camera_in_hand: Array, settings: FilterSettings,
                   mode: str) -> Observation | None:
    """The step's observation of the POM in the hand frame, from a timeline's frames.

    Args:
        frames: Frame-like objects with ``tag_in_camera`` ((4, 4) or None).
        camera_in_hand: (4, 4).
        mode: "all" (robust SE(3) mean of every frame) or "first" (one frame).
    Returns:
        None when no frame saw the tag.
    """
    tags = [f.tag_in_camera for f in frames if f.tag_in_camera is not None]
    if not tags:
        return None
    poses = camera_in_hand[None] @ np.array(tags)
    if mode == "first":
        return Observation(poses[0], 1)
    return average_frames(poses, settings.sigma_p, settings.sigma_r)


def _status_now(est: Estimation) -> str:
    """The estimate's status without running a check the step did not run ("settled"
    when only the whole-history check, run later for the result, would tell)."""
    if not est.settled:
        return "not_converged"
    return est.status if est.last_refinement is not None else "settled"


def estimate_online(world: Backend, settings: FilterSettings, rng: np.random.Generator,
                    writer: Recorder, *, twiddle: TwiddleSettings = TwiddleSettings(),
                    estimation: EstimationSettings = EstimationSettings(),
                    u_range: Array | None = None,
                    on_iteration: Callable[[IterationRecord], None] | None = None,
                    stop_at_convergence: bool = True, return_to_start: bool = False
                    ) -> EstimateResult:
    """Twiddle and estimate until convergence or ``twiddle.max_steps``, recording everything.

    Args:
        world: a backend (:class:`~handcli.run.backend.Backend`).
        settings: the particle filter's settings.
        rng: drives the moves and the filter.
        writer: an open recorder; every step is written and flushed as it happens.
        twiddle: the moves (strategy, amplitudes, window, tries, lookahead, frames).
        estimation: the estimate's point, refinement and convergence rule
            (:class:`~handcli.estimation.session.EstimationSettings`).
        u_range: (F, 2) calibrated safe range of the finger motors, rad, or None.
        stop_at_convergence: False keeps twiddling (random moves once converged) until
            ``max_steps``, e.g. to record a log for tracking.
        return_to_start: once converged, move the finger motors back to ``world.u0``
            (the grasp's positions; at most ``amplitude`` per motor and step), updating
            the estimate at every step, so that what follows (``write``) starts from the
            grasp and not from wherever the twiddles ended. Those steps are logged like
            the others and counted in ``steps_used``; ``iterations`` stays the count to
            convergence.
    """
    tw = twiddle
    validate(tw, "twiddle.")
    amplitude, strategy, frames, max_tries = tw.amplitude, tw.strategy, tw.frames, tw.max_tries
    max_steps, lookahead = tw.max_steps, tw.lookahead
    hand: HandModel = world.hand
    if world.camera_in_hand is None:
        raise InputError("online estimation needs the camera-to-hand transform "
                         "(calibrate extrinsics, or a palm tag)")
    cam = np.asarray(world.camera_in_hand, dtype=float)
    win = tw.half_window()
    late = tw.late()
    summary = RunSummary(max_steps)
    first = world.initial_frames()
    t0 = first.frames[0].t_ns if first.frames else first.t_command_ns
    writer.camera_in_hand(t0, cam)
    write_frames(writer, hand, first, summary, None)
    writer.flush()
    init = observation_of(first.frames, cam, settings, frames)
    if init is None:
        raise InputError("no POM tag seen before the first move")
    fi = hand.finger_columns
    u_meas = np.asarray(first.frames[-1].motor_position, dtype=float)[fi]
    truth0 = first.frames[-1].c_true
    est = Estimation(hand, settings, rng, init, np.asarray(world.u0, dtype=float),
                     truth0=truth0, estimation=estimation, bound=True, camera_in_hand=cam)
    n_frames = max(1, len([f for f in first.frames if f.tag_in_camera is not None]))
    u_start = np.asarray(world.u0, dtype=float)
    converged_at: int | None = None
    view = view_hooks(writer)       # a live view (run.view): candidates and particles
    seen: list | None = None
    for k in range(max_steps):
        timeline = None
        for tries in range(max_tries):
            seen = [] if view is not None else None
            how = "random" if est.settled else strategy
            shrink = tw.refused_shrink ** max(0, tries + 1 - max_tries // 2)
            if est.settled and return_to_start:         # back toward the grasp
                du = np.clip(u_start - world.u_command, -amplitude * shrink,
                             amplitude * shrink)
            else:
                du = choose_move(how, est.pf, rng, world.u0, world.u_command,
                                 amplitude * shrink, win, u_range,
                                 n_frames if frames == "all" else 1,
                                 late_amplitude=late * shrink,
                                 fit=est.fit if lookahead else None, policy=tw, seen=seen)
            timeline = world.step_frames(du)
            if timeline.ok:
                break
            summary.refused += 1
            timeline = None
        if timeline is None:
            est.notes.append(f"step {k + 1}: {max_tries} moves in a row were refused "
                             "(the grasp would break); stopped")
            break
        writer.event(timeline.t_command_ns, "step", index=k)
        if seen:
            view.move_candidates(timeline.t_command_ns, seen, du)
        writer.motor_command(timeline.t_command_ns, hand.motor_names, timeline.u_command)
        write_frames(writer, hand, timeline, summary, timeline.t_settled_ns)
        usable = timeline.usable()
        obs = observation_of(usable, cam, settings, frames)
        last = timeline.frames[-1] if timeline.frames else None
        u_new = np.asarray(last.motor_position, dtype=float)[fi] if last is not None else \
            u_meas + du
        rec = est.step(StepData(u_new - u_meas, obs, None if last is None else last.c_true,
                                u_new))
        u_meas = u_new
        writer.joint_estimate(timeline.t_end_ns, hand.joint_names, est.mean, est.std)
        if view is not None:
            view.filter_state(timeline.t_end_ns, est.pf, est.mean, rec, _status_now(est))
        writer.flush()
        if on_iteration is not None:
            on_iteration(rec)
        if est.settled and converged_at is None:
            converged_at = len(est.records)
        if est.settled and stop_at_convergence:
            if not return_to_start or np.max(np.abs(u_start - world.u_command)) < 1e-9:
                break
    res = est.result()
    if return_to_start and converged_at is not None:
        res.iterations = converged_at
    return res
