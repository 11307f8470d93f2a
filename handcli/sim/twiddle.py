"""Twiddle moves (Sec. 3.3, 6.1) and the loop that records a twiddle run to a log.

:func:`random_twiddle` is pure: a random finger-motor increment of up to ``amplitude``
rad per motor that keeps the commanded motor positions inside a safe window around
the grasp's starting positions (and inside the calibrated safe range when one is
given).

:func:`record_twiddle` drives any :class:`TwiddleBackend` (the simulator's
:class:`~handcli.sim.world.SimWorld`, or a live hand + camera that produces the same
:class:`~handcli.sim.world.StepTimeline`) and writes every command, motor reading
and camera frame to a :class:`~handcli.logs.writer.LogWriter`, flushing after every
step so that a crash loses at most the step in progress.

What one step writes, in order (docs/simulator.md, docs/log-format.md):
event ``{"kind":"step","index":k}``, ``/handcli/motor_command`` (every motor,
absolute), then per camera frame ``motor_state``, ``joint_truth`` (when the backend
knows it), ``pom_tag`` and ``palm_tag`` (when seen), with the event
``{"kind":"settled"}`` written at its own time between the last settling frame and
the first dwell frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handcli.errors import InputError

Array = NDArray[np.float64]


def twiddle_bounds(u0: ArrayLike, window: float | ArrayLike,
                   u_range: ArrayLike | None = None) -> tuple[Array, Array]:
    """The allowed commanded positions: [u0 - window, u0 + window] within u_range.

    Args:
        u0: (F,) starting motor positions, rad.
        window: half-width, rad (scalar or (F,)), >= 0.
        u_range: optional (F, 2) [[lo, hi], ...] calibrated safe range, rad.
    Returns:
        lo, hi: (F,) bounds, rad.
    Raises:
        InputError: a negative window, or a window that does not meet the safe range.
    """
    u0 = np.asarray(u0, dtype=float)
    w = np.broadcast_to(np.asarray(window, dtype=float), u0.shape)
    if np.any(~np.isfinite(w)) or np.any(w < 0):
        raise InputError(f"twiddle window: expected a half-width >= 0 rad, found {window}")
    lo, hi = u0 - w, u0 + w
    if u_range is not None:
        r = np.asarray(u_range, dtype=float).reshape(u0.shape[0], 2)
        lo, hi = np.maximum(lo, r[:, 0]), np.minimum(hi, r[:, 1])
        if np.any(lo > hi):
            k = int(np.flatnonzero(lo > hi)[0])
            raise InputError(f"twiddle window: motor {k}: the window [{u0[k] - w[k]:.4f}, "
                             f"{u0[k] + w[k]:.4f}] rad does not meet the safe range "
                             f"[{r[k, 0]:.4f}, {r[k, 1]:.4f}] rad")
    return lo, hi


def random_twiddle(rng: np.random.Generator, u0: ArrayLike, u_now: ArrayLike,
                   amplitude: float, window: float | ArrayLike | None = None,
                   u_range: ArrayLike | None = None) -> Array:
    """A random finger-motor move (F,) rad, uniform in [-a, a] per motor, kept in bounds.

    Each motor's increment is uniform on the part of [-amplitude, amplitude] that keeps
    ``u_now + du`` inside :func:`twiddle_bounds` (``window`` defaults to 2 x amplitude).
    A motor already outside the bounds (e.g. after a clamp) is moved back toward them by
    at most ``amplitude``.

    Args:
        rng: random generator.
        u0: (F,) starting (grasp) motor positions, rad.
        u_now: (F,) current commanded positions, rad.
        amplitude: largest |du| per motor, rad, > 0.
        window: half-width of the window around u0, rad.
        u_range: optional (F, 2) calibrated safe range of u, rad.
    Returns:
        du: (F,) increments, rad; ``|du| <= amplitude`` and ``u_now + du`` in bounds.
    """
    if not (np.isfinite(amplitude) and amplitude > 0):
        raise InputError(f"twiddle amplitude: expected a value > 0 rad, found {amplitude}")
    u_now = np.asarray(u_now, dtype=float)
    lo, hi = twiddle_bounds(u0, 2.0 * amplitude if window is None else window, u_range)
    d_lo = np.maximum(-amplitude, lo - u_now)
    d_hi = np.minimum(amplitude, hi - u_now)
    x = rng.uniform(0.0, 1.0, u_now.shape)
    du = d_lo + x * (d_hi - d_lo)
    # outside the bounds (d_lo > d_hi): step back toward them, at most amplitude
    below, above = u_now < lo, u_now > hi
    du = np.where(below, np.minimum(lo - u_now, amplitude), du)
    du = np.where(above, np.maximum(hi - u_now, -amplitude), du)
    # float rounding must not carry u_now + du a hair outside
    inside = ~(below | above)
    du = np.where(inside, np.clip(u_now + du, lo, hi) - u_now, du)
    return np.clip(du, -amplitude, amplitude)


# --------------------------------------------------------------------------- backends


@runtime_checkable
class TwiddleBackend(Protocol):
    """What :func:`record_twiddle` needs: a hand that moves and a camera that sees the POM.

    The simulator (:class:`~handcli.sim.world.SimWorld`) is one; a live backend (servo
    bus + camera) implements the same members.

    Attributes:
        hand: the nominal HandModel (motor names, joint names, finger count).
        u0: (F,) finger motor positions at the start, rad from the calibrated zero.
        u_command: (F,) last commanded finger motor positions, rad.
        camera_in_hand: (4, 4) camera pose in the hand frame, or None when unknown.
        has_truth: whether frames carry ``c_true``.
    """

    hand: Any
    u0: Array
    u_command: Array
    camera_in_hand: Array | None

    @property
    def has_truth(self) -> bool: ...

    def initial_frames(self, n: int | None = None) -> Any:
        """A StepTimeline of frames before any command (phase "initial")."""

    def step_frames(self, du: ArrayLike) -> Any:
        """Command ``u_command + du`` and return the StepTimeline of the step (ok=False:
        refused, nothing moved)."""


@dataclass
class TwiddleSummary:
    """What a twiddle run did (printed by ``handcli twiddle``)."""

    steps_requested: int
    steps_done: int = 0
    refused: int = 0
    pom_frames: int = 0
    palm_frames: int = 0
    dropped_frames: int = 0
    dwell_frames: int = 0
    messages: int = 0
    sim_duration_s: float = 0.0
    wall_s: float = 0.0
    max_excursion_rad: float = 0.0
    stopped_early: str = ""
    refusal_reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "refusal_reasons"} | {
            "refusal_reasons": self.refusal_reasons[:5]}


def write_frames(writer: Any, hand: Any, timeline: Any, summary: TwiddleSummary,
                  settled_at: int | None) -> None:
    """Write a timeline's frames; the settled event goes before the first frame after
    ``settled_at`` (or at the end when no frame comes after it)."""
    names = hand.motor_names
    joints = hand.joint_names
    settled_written = settled_at is None
    for f in timeline.frames:
        if not settled_written and f.t_ns > settled_at:
            writer.event(settled_at, "settled")
            settled_written = True
        writer.motor_state(f.t_ns, names, f.motor_position, f.motor_velocity, f.motor_current)
        if f.c_true is not None:
            writer.joint_truth(f.t_ns, joints, f.c_true)
        if f.tag_in_camera is not None:
            writer.pom_tag(f.t_ns, f.tag_in_camera)
            summary.pom_frames += 1
            summary.dwell_frames += f.phase == "dwell"
        else:
            summary.dropped_frames += 1
        if f.palm_in_camera is not None:
            writer.palm_tag(f.t_ns, f.palm_in_camera)
            summary.palm_frames += 1
    if not settled_written:
        writer.event(settled_at, "settled")


def record_twiddle(world: TwiddleBackend, writer: Any, steps: int, amplitude: float,
                   rng: np.random.Generator, *, window: float | None = None,
                   u_range: ArrayLike | None = None, initial_frames: int | None = None,
                   max_tries: int = 50,
                   progress: Callable[[int, int, TwiddleSummary], None] | None = None
                   ) -> TwiddleSummary:
    """Run ``steps`` random twiddles on ``world`` and record everything to ``writer``.

    Before the first step: ``camera_in_hand`` (when known), then the initial frames
    (motor_state, joint_truth, tags). Each step: a :func:`random_twiddle` move within
    the window around ``world.u0``; a move the backend refuses (the grasp would break)
    is drawn again, up to ``max_tries`` times, and counted in ``refused``. The writer
    is flushed after every step.

    Args:
        world: the backend. writer: an open LogWriter.
        steps: number of steps (> 0). amplitude: largest |du| per motor, rad.
        rng: the generator of the moves (separate from the world's noise).
        window: half-width of the window around u0 (default 2 x amplitude), rad.
        u_range: optional (F, 2) calibrated safe range, rad.
        initial_frames: frames before the first step (default: one dwell's worth).
        progress: called after each step with (steps_done, steps, summary).
    Returns:
        The :class:`TwiddleSummary`.
    """
    if steps <= 0:
        raise InputError(f"steps: expected a number of steps > 0, found {steps}")
    t_wall = time.perf_counter()
    hand = world.hand
    summary = TwiddleSummary(steps)
    win = 2.0 * amplitude if window is None else window
    twiddle_bounds(world.u0, win, u_range)  # fail early on a bad window
    first = world.initial_frames(initial_frames)
    t0 = first.frames[0].t_ns if first.frames else first.t_command_ns
    if world.camera_in_hand is not None:
        writer.camera_in_hand(t0, world.camera_in_hand)
    write_frames(writer, hand, first, summary, None)
    writer.flush()
    last_t = first.t_end_ns
    for k in range(steps):
        timeline = None
        for _ in range(max_tries):
            du = random_twiddle(rng, world.u0, world.u_command, amplitude, win, u_range)
            timeline = world.step_frames(du)
            if timeline.ok:
                break
            summary.refused += 1
            summary.refusal_reasons.append(timeline.reason)
            timeline = None
        if timeline is None:
            summary.stopped_early = (f"step {k}: {max_tries} moves in a row were refused "
                                     "(the grasp would break)")
            break
        writer.event(timeline.t_command_ns, "step", index=k)
        writer.motor_command(timeline.t_command_ns, hand.motor_names, timeline.u_command)
        write_frames(writer, hand, timeline, summary, timeline.t_settled_ns)
        writer.flush()
        last_t = max(timeline.t_end_ns, timeline.t_settled_ns)
        summary.steps_done = k + 1
        summary.max_excursion_rad = max(summary.max_excursion_rad, float(
            np.max(np.abs(np.asarray(world.u_command) - np.asarray(world.u0)))))
        if progress is not None:
            progress(k + 1, steps, summary)
    summary.sim_duration_s = (last_t - t0) * 1e-9
    summary.messages = int(getattr(writer, "message_count", 0))
    summary.wall_s = time.perf_counter() - t_wall
    return summary
