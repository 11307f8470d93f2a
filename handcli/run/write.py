"""The write session: waypoints strung through Algorithm 3 on a backend with the tracker.

One :class:`WriteSession` joins the pieces of Sec. 4 and 6.2 on any twiddle backend
(:class:`~handcli.sim.world.SimWorld`, :class:`~handcli.devices.live.LiveBackend`):

* perceive: the POM in the hand frame, the robust SE(3) mean of the usable (settled)
  frames of the latest step (``camera_in_hand @ tag_in_camera``);
* execute: ``backend.step_frames(du)``; every frame of the step is logged (motor
  command, motor states, tags, truth), and the 100-particle
  :class:`~handcli.estimation.tracking.Tracker` steps with the MEASURED motor delta
  (last motor reading of this step minus that of the previous one) and the
  observation; the joint estimate is logged;
* track: the tracker's weighted mean.

Before each waypoint the model predicts reachability from the tracked configuration
(:func:`~handcli.control.controller.predict_reach`, timed separately); a waypoint it
cannot reach inside the safe motor window is reported with the reason and skipped,
never forced. The window is absolute: every commanded finger-motor position of the
session lies in ``[lo, hi]``.

Errors: ``true_error_m`` is the distance from the waypoint to the TRUE POM at the end
of the waypoint's iterations (when the backend knows the truth: the simulator, the
virtual bus); ``perceived_error_m`` is the loop's own (the last perceived POM).
:attr:`WriteResult.error_source` says which one ``error_m`` is.

Log records written by the session (docs/log-format.md): per waypoint
``/handcli/waypoint`` (the goal position with the POM's orientation at the start of
writing, hand frame), ``pen_up`` before the transit into the first waypoint of each
stroke and ``pen_down`` once it is reached (or skipped), a final ``pen_up``; per move
``step`` event, ``motor_command``, every frame, ``joint_estimate``; an ``unreachable``
or refusal is a ``note`` event. No printing here: callers get
:class:`WaypointOutcome` records (``on_waypoint`` callback).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.control.controller import (
    ControlSettings,
    ReachResult,
    _errors,
    predict_reach,
    reach,
)
from handcli.control.letters import (
    LETTERS,
    Path2D,
    lay_in_plane,
    letter_waypoints,
    text_waypoints,
)
from handcli.control.placement import DEFAULT_MARGIN, Placement, place_in_workspace
from handcli.control.pom_filter import PomFilter
from handcli.errors import InputError, NotConvergedError, SafetyError
from handcli.estimation.session import EstimateResult, IterationRecord, StepData
from handcli.estimation.tracking import Tracker
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.pom import grasp_motion
from handcli.model.se3 import geodesic_angle, make_pose
from handcli.run.backend import Backend
from handcli.run.config import Config, WritingSettings
from handcli.run.online import estimate_online, observation_of
from handcli.run.recorder import Recorder, RunSummary, write_frames

Array = NDArray[np.float64]


@dataclass
class WaypointOutcome:
    """One waypoint's result.

    index: waypoint number.  goal_in_hand: (4, 4) goal (translation goals: the start
    orientation).  pen_up: the move into it was a pen-up transit.  stroke: stroke index.
    result: the loop's :class:`ReachResult`.  perceived_error_m: the loop's final error
    (m).  true_error_m / true_error_rad: against the true POM (None without truth).
    controller_ms: controller compute per move (Jacobian + step + Gamma check), ms.
    track_ms: tracking update per move, ms.  predict_ms: reachability prediction, ms.
    """

    index: int
    goal_in_hand: Array
    pen_up: bool
    stroke: int
    result: ReachResult
    perceived_error_m: float
    true_error_m: float | None
    true_error_rad: float | None
    controller_ms: list[float] = field(default_factory=list)
    track_ms: list[float] = field(default_factory=list)
    predict_ms: float = 0.0

    @property
    def error_m(self) -> float:
        """The reported error: true when known, else perceived."""
        return self.perceived_error_m if self.true_error_m is None else self.true_error_m

    def to_dict(self) -> dict[str, Any]:
        r = self.result
        return {"index": self.index, "waypoint_mm": (self.goal_in_hand[:3, 3] * 1e3).tolist(),
                "pen_up": self.pen_up, "stroke": self.stroke, "reached": r.reached,
                "reachable": r.reachable, "iterations": r.iterations,
                "error_mm": self.error_m * 1e3,
                "perceived_error_mm": self.perceived_error_m * 1e3,
                "true_error_mm": None if self.true_error_m is None else self.true_error_m * 1e3,
                "reason": r.reason}


@dataclass
class WriteResult:
    """A whole writing run.

    waypoints_in_hand: (n, 3) m.  pen_up: (n,).  outcomes: n :class:`WaypointOutcome`.
    true_path: (m, 3) true POM positions after every move (None without truth).
    perceived_path: (m, 3) perceived POM positions.  error_source: "true" | "perceived".
    window: (lo (F,), hi (F,)) the absolute safe window used, rad.
    pom_resets: how often the camera contradicted the model's prediction of a move
        (the POM filter reset; None when the filter is off): a sign of a wrong estimate.
    """

    text: str
    waypoints_in_hand: Array
    pen_up: NDArray[np.bool_]
    outcomes: list[WaypointOutcome]
    true_path: Array | None
    perceived_path: Array
    error_source: str
    window: tuple[Array, Array]
    refused: int = 0
    interrupted: bool = False
    pom_resets: int | None = None

    def summary(self) -> dict[str, Any]:
        """The ``--json`` object (mm, iterations per waypoint)."""
        errs = np.array([o.error_m for o in self.outcomes]) if self.outcomes else np.zeros(0)
        its = np.array([o.result.iterations for o in self.outcomes]) if self.outcomes else \
            np.zeros(0)
        ok = [o.error_m for o in self.outcomes if o.result.reachable]
        ctl = [v for o in self.outcomes for v in o.controller_ms]
        trk = [v for o in self.outcomes for v in o.track_ms]
        per_iter = [a + b for o in self.outcomes
                    for a, b in zip(o.controller_ms, o.track_ms, strict=True)]

        def med(v: list[float]) -> float | None:
            return float(np.median(v)) if v else None

        return {
            "text": self.text,
            "waypoints": len(self.outcomes),
            "reached": int(sum(o.result.reached for o in self.outcomes)),
            "unreachable": int(sum(not o.result.reachable for o in self.outcomes)),
            "mean_error_mm": float(np.mean(errs)) * 1e3 if errs.size else None,
            "max_error_mm": float(np.max(errs)) * 1e3 if errs.size else None,
            "mean_error_mm_reachable": float(np.mean(ok)) * 1e3 if ok else None,
            "mean_iterations": float(np.mean(its)) if its.size else None,
            "error_source": self.error_source,
            "refused_moves": self.refused,
            "pom_filter_resets": self.pom_resets,
            "interrupted": self.interrupted,
            "window_rad": {"lo": self.window[0].tolist(), "hi": self.window[1].tolist()},
            "compute_ms_per_iteration_median": med(per_iter),
            "controller_ms_median": med(ctl),
            "tracking_ms_median": med(trk),
            "per_waypoint": [o.to_dict() for o in self.outcomes],
        }


class _one_thread:
    """numba.set_num_threads(1) inside the block (restored after)."""

    def __enter__(self) -> None:
        try:
            import numba
        except ImportError:  # pragma: no cover - numba is a declared dependency
            self._old = None
            return
        self._old = numba.get_num_threads()
        numba.set_num_threads(1)

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            import numba

            numba.set_num_threads(self._old)


class WriteSession:
    """Algorithm 3 on a backend, with the tracker, logging every move.

    Args:
        backend: twiddle backend (hand, camera_in_hand, u_command, step_frames, ...).
        tracker: a :class:`~handcli.estimation.tracking.Tracker` whose anchor is ``anchor``.
        anchor: the latest observation (Observation, hand frame) the tracker was given.
        u_measured: (F,) last finger-motor reading (rad), the base of the measured deltas.
        window: (lo (F,), hi (F,)) absolute safe window, rad; u_command must be inside.
        obs_settings: FilterSettings whose sigmas the frame averaging uses.
        writer: an open LogWriter, or None (no log).
        settings: :class:`ControlSettings`.
        true_pom: () -> (4, 4) true POM in the hand frame, or None when unknown.
        frames: "all" (SE(3) mean of every usable frame) or "first".
        step_index: index of the next "step" event (continues the estimation's).
        t_ns: time of the last record written (events before the first move use it).
    """

    def __init__(self, backend: Any, tracker: Any, anchor: Any, u_measured: Array,
                 window: tuple[Array, Array], obs_settings: Any, writer: Any = None,
                 settings: ControlSettings | None = None,
                 true_pom: Callable[[], Array | None] | None = None, frames: str = "all",
                 step_index: int = 0, t_ns: int = 0, hand: HandModel | None = None) -> None:
        self.backend = backend
        # the model of the hand the control plans with: the estimate's (with its
        # tendon take-up when it estimated one), else the backend's description
        self.hand = backend.hand if hand is None else hand
        self.tracker = tracker
        self.obs = anchor
        self.u_meas = np.asarray(u_measured, dtype=float).copy()
        self.lo, self.hi = (np.asarray(a, dtype=float).copy() for a in window)
        self.obs_settings = obs_settings
        self.writer = writer
        self.settings = settings if settings is not None else ControlSettings()
        self.true_pom = true_pom
        self.frames = frames
        self.step_index = int(step_index)
        self.t_ns = int(t_ns)
        self.cam = np.asarray(backend.camera_in_hand, dtype=float)
        self.fi = self.hand.finger_columns
        self.refused = 0
        self.perceived_path: list[Array] = [self.obs.pose[:3, 3].copy()]
        t = self._true()
        self.true_path: list[Array] | None = None if t is None else [t[:3, 3].copy()]
        self._exec_s = 0.0
        self._track_ms: list[float] = []
        self.pom_filter = None
        if self.settings.fuse_pom:

            vp, vr = self._obs_variances(anchor)
            self.pom_filter = PomFilter(anchor.pose, vp, vr)

    # ------------------------------------------------------------------ callables

    def _true(self) -> Array | None:
        return None if self.true_pom is None else self.true_pom()

    def _obs_variances(self, obs: Any) -> tuple[float, float]:
        """Per-axis variances (m^2, rad^2) of an averaged observation: sigma^2 / K."""
        k = max(int(obs.frames), 1)
        return self.obs_settings.sigma_p ** 2 / k, self.obs_settings.sigma_r ** 2 / k

    def perceive(self) -> Array | None:
        """The POM (4, 4) in the hand frame the controller acts on: the perception of the
        last step fused with the model's prediction (``fuse_pom``), or the perception
        alone; None when the tag was not seen in the last step's usable frames."""
        if self.obs is None:
            return None
        return (self.obs.pose if self.pom_filter is None else self.pom_filter.pose).copy()

    def _fuse(self, c_before: Array, du: Array, obs: Any) -> None:
        """PomFilter step: predict with Lambda for the model's Gamma of the measured move
        from the tracked configuration (not the tracker's posterior, which has already
        used this observation), then fuse the observation."""

        c_new, failed = gamma(self.hand, c_before[None], np.asarray(du, float)[None])
        if not failed[0]:
            G = grasp_frames_of(self.hand, np.stack([c_before, c_new[0]]))
            self.pom_filter.predict(grasp_motion(G[:1], G[1:])[0])
        if obs is not None:
            if failed[0]:   # no prediction: perception alone
                self.pom_filter.reset(obs.pose, *self._obs_variances(obs))
            else:
                before = self.pom_filter.resets
                self.pom_filter.update(obs.pose, *self._obs_variances(obs))
                if self.pom_filter.resets > before:
                    self._note(self.t_ns, "the camera contradicts the model's prediction "
                               "of the move (POM filter reset)")

    def execute(self, du: Array) -> bool:
        """One move on the backend, logged; the tracker steps with the measured delta."""

        t0 = time.perf_counter()
        du = np.asarray(du, dtype=float)
        cmd = self.backend.u_command + du
        out = np.flatnonzero((cmd < self.lo - 1e-12) | (cmd > self.hi + 1e-12))
        if out.size:  # reach() clips to the window; this guard is the last line

            k = int(out[0])
            raise SafetyError(f"motor {self.hand.finger_motor[k]}: command {cmd[k]:.4f} rad "
                              f"is outside the safe window [{self.lo[k]:.4f}, "
                              f"{self.hi[k]:.4f}] rad; not sent")
        tl = self.backend.step_frames(du)
        if not tl.ok:
            self.refused += 1
            self._note(tl.t_command_ns, f"move refused: {tl.reason}")
            self._exec_s += time.perf_counter() - t0
            return False
        w = self.writer
        if w is not None:

            w.event(tl.t_command_ns, "step", index=self.step_index, phase="write")
            w.motor_command(tl.t_command_ns, self.hand.motor_names, tl.u_command)
            write_frames(w, self.hand, tl, RunSummary(1), tl.t_settled_ns)
        self.step_index += 1
        self.t_ns = int(tl.t_end_ns)
        last = tl.frames[-1] if tl.frames else None
        u_new = (np.asarray(last.motor_position, dtype=float)[self.fi] if last is not None
                 else self.u_meas + du)
        obs = observation_of(tl.usable(), self.cam, self.obs_settings, self.frames)
        t1 = time.perf_counter()
        c_before = self.tracker.mean()
        self.tracker.step(StepData(u_new - self.u_meas, obs,
                                   None if last is None else last.c_true, u_new))
        if self.pom_filter is not None:
            self._fuse(c_before, u_new - self.u_meas, obs)
        self._track_ms.append((time.perf_counter() - t1) * 1e3)
        self.u_meas = u_new
        self.obs = obs
        if obs is not None:
            self.perceived_path.append(obs.pose[:3, 3].copy())
        t = self._true()
        if t is not None and self.true_path is not None:
            self.true_path.append(t[:3, 3].copy())
        if w is not None:
            pf = self.tracker.pf
            w.joint_estimate(self.t_ns, self.hand.joint_names, pf.mean(), pf.std())
            w.flush()
        self._exec_s += time.perf_counter() - t0 - self._track_ms[-1] / 1e3
        return True

    def track(self, du: Array, pom_before: Array, pom_after: Array | None) -> Array:
        """The tracker's mean (it already stepped in :meth:`execute`)."""
        return self.tracker.mean()

    def _note(self, t_ns: int, message: str, **fields: Any) -> None:
        if self.writer is not None:
            self.writer.event(int(t_ns), "note", text=message, **fields)

    def _event(self, kind: str, **fields: Any) -> None:
        if self.writer is not None:
            self.writer.event(self.t_ns, kind, **fields)

    # ------------------------------------------------------------------ one goal

    def reach_goal(self, goal_in_hand: Array, rows: str = "translation",
                   check_reachable: bool = True, index: int = 0, pen_up: bool = False,
                   stroke: int = 0) -> WaypointOutcome:
        """Algorithm 3 for one goal ((4, 4) pose; rows "translation" uses its position).

        The reachability prediction is made here (timed apart from the loop); a goal
        predicted unreachable moves nothing and is returned with the reason. The
        compiled kernels run on one thread meanwhile: for the Jacobian's 2F
        configurations and the tracker's 100 particles numba's thread pool costs more
        than it gains, by far on a busy machine (docs/simulator.md measured 300x for
        one configuration).
        """
        with _one_thread():
            return self._reach_goal(goal_in_hand, rows, check_reachable, index, pen_up,
                                    stroke)

    def _reach_goal(self, goal_in_hand: Array, rows: str, check_reachable: bool,
                    index: int, pen_up: bool, stroke: int) -> WaypointOutcome:
        s = self.settings
        goal = np.asarray(goal_in_hand, dtype=float)
        target = goal[:3, 3] if rows == "translation" else goal
        c = self.tracker.mean()
        u = np.asarray(self.backend.u_command, dtype=float).copy()
        if self.writer is not None:
            self.writer.waypoint(self.t_ns, goal)
        pom = self.perceive()
        predicted = None
        predict_ms = 0.0
        pre_moves = len(self._track_ms)
        t_exec0 = self._exec_s
        t0 = time.perf_counter()
        if pom is not None and check_reachable:
            e_m, e_r = _errors(target, pom, rows)
            if not (e_m < s.tol and (e_r is None or e_r < s.tol_rot)) and np.all(
                    (u >= self.lo) & (u <= self.hi)):
                predicted = predict_reach(self.hand, c, pom, target, u, (self.lo, self.hi),
                                          settings=s, rows=rows)
        predict_ms = (time.perf_counter() - t0) * 1e3
        if predicted is not None and not predicted.reachable:
            e_m, e_r = _errors(target, pom, rows)
            r = ReachResult(False, 0, e_m, e_r, np.zeros((0, len(u))), False,
                            predicted.reason, pom[None], c, u, predicted)
        else:
            t1 = time.perf_counter()
            r = reach(target, self.perceive, self.track, self.execute, self.hand, c, u,
                      (self.lo, self.hi), settings=s, rows=rows, check_reachable=False,
                      pom_in_hand=pom)
            loop_s = time.perf_counter() - t1
            r.predicted = predicted
        moves = len(self._track_ms) - pre_moves
        track_ms = self._track_ms[pre_moves:]
        ctl_ms: list[float] = []
        if predicted is None or predicted.reachable:
            exec_s = self._exec_s - t_exec0
            # everything the loop spent outside the backend and the tracker
            other = (loop_s - exec_s - sum(track_ms) / 1e3) * 1e3
            ctl_ms = [other / max(moves, 1)] * moves
        if not r.reachable:
            self._note(self.t_ns, "waypoint not reached: " + r.reason, waypoint=index)
        t = self._true()
        true_m = true_r = None
        if t is not None:
            true_m = float(np.linalg.norm(goal[:3, 3] - t[:3, 3]))
            if rows == "se3":
                true_r = float(geodesic_angle(goal[:3, :3], t[:3, :3]))
        return WaypointOutcome(index, goal, pen_up, stroke, r, float(r.error_m), true_m,
                               true_r, ctl_ms, track_ms, predict_ms)

    # ------------------------------------------------------------------ placement

    def place(self, points_2d: Array, offsets: Array | None = None) -> Any:
        """Lay a 2-D path (n, 2) in the plane through the current POM (normal to the
        hand's z axis) at the in-plane offset the model predicts best from the tracked
        estimate (:func:`~handcli.control.placement.place_in_workspace`); nothing moves.

        Returns:
            :class:`~handcli.control.placement.Placement`.
        """

        pts = np.asarray(points_2d, dtype=float)
        pose = self.perceive()
        if pose is None:
            raise ValueError("place: the POM was not seen in the last step")
        with _one_thread():
            return place_in_workspace(
                self.hand, self.tracker.mean(), pose,
                np.asarray(self.backend.u_command, dtype=float), (self.lo, self.hi),
                lambda off: lay_in_plane(pts + off, pose), offsets, settings=self.settings)

    # ------------------------------------------------------------------ writing

    def write(self, text: str, waypoints_in_hand: Array, pen_up: NDArray[np.bool_],
              stroke_index: NDArray[np.int64] | None = None,
              on_waypoint: Callable[[WaypointOutcome], None] | None = None) -> WriteResult:
        """Visit the waypoints (n, 3) in order; pen events around each stroke's start.

        The goal orientation logged with each waypoint is the POM's at the start.
        A KeyboardInterrupt stops between moves: the partial result is kept on
        ``self.partial`` and the interrupt is re-raised after a final note.
        """
        W = np.asarray(waypoints_in_hand, dtype=float).reshape(-1, 3)
        pen = np.asarray(pen_up, dtype=bool).reshape(-1)
        strokes = (np.zeros(len(W), np.int64) if stroke_index is None
                   else np.asarray(stroke_index, np.int64))
        R0 = self.obs.pose[:3, :3].copy() if self.obs is not None else np.eye(3)
        outcomes: list[WaypointOutcome] = []
        self._note(self.t_ns, "write: start", written=text, waypoints=len(W),
                   window_lo=self.lo.tolist(), window_hi=self.hi.tolist())
        self.partial = self._result(text, W, pen, outcomes, False)
        try:
            for i, w in enumerate(W):
                if pen[i]:
                    self._event("pen_up", waypoint=i, stroke=int(strokes[i]))
                out = self.reach_goal(make_pose(R0, w), "translation", True, i, bool(pen[i]),
                                      int(strokes[i]))
                outcomes.append(out)
                if pen[i]:
                    self._event("pen_down", waypoint=i, stroke=int(strokes[i]))
                if on_waypoint is not None:
                    on_waypoint(out)
        except KeyboardInterrupt:
            self.partial = self._result(text, W, pen, outcomes, True)
            self._event("pen_up", waypoint=len(outcomes), stroke=-1)
            self._note(self.t_ns, "write: interrupted", waypoints_done=len(outcomes))
            raise
        self._event("pen_up", waypoint=len(W), stroke=-1)
        self._note(self.t_ns, "write: end", waypoints=len(W))
        return self._result(text, W, pen, outcomes, False)

    def _result(self, text: str, W: Array, pen: NDArray[np.bool_],
                outcomes: list[WaypointOutcome], interrupted: bool) -> WriteResult:
        has_true = self.true_path is not None
        return WriteResult(text, W, pen, outcomes,
                           np.array(self.true_path) if has_true else None,
                           np.array(self.perceived_path).reshape(-1, 3),
                           "true" if has_true else "perceived", (self.lo, self.hi),
                           self.refused, interrupted,
                           None if self.pom_filter is None else self.pom_filter.resets)


def start_session(backend: Any, particles: Array, obs_settings: Any, rng: np.random.Generator,
                  window_half: float, writer: Any = None, *, u_range: Array | None = None,
                  settings: ControlSettings | None = None,
                  true_pom: Callable[[], Array | None] | None = None, frames: str = "all",
                  n_track: int = 100, step_index: int = 0, initial_frames: int | None = None,
                  weights: Array | None = None, point: Array | None = None,
                  hand: HandModel | None = None) -> WriteSession:
    """Look at the hand (a few frames, logged), build the 100-particle tracker from an
    estimate's particles and the safe window around the motors' commanded start.

    Args:
        particles: (N, 2F) particles of a converged estimate; ``weights`` (N,) their
            weights (None: equal) and ``point`` (2F,) its reported configuration (None:
            their weighted mean): the tracker is drawn from that posterior.
        window_half: half-width of the window around ``backend.u_command``, rad.
        u_range: (F, 2) calibrated safe range; the window is cut to it.
        hand: the estimate's hand (:attr:`EstimateResult.hand`: with the tendon's
            take-up when it estimated one) for the tracker and the control; None: the
            backend's.
    Raises:
        InputError: the POM tag is not seen, or the start is outside the safe range.
    """

    hand = backend.hand if hand is None else hand
    cam = np.asarray(backend.camera_in_hand, dtype=float)
    tl = backend.initial_frames(initial_frames)
    if writer is not None:
        write_frames(writer, hand, tl, RunSummary(1), None)
        writer.flush()
    anchor = observation_of(tl.frames, cam, obs_settings, frames)
    if anchor is None:
        raise InputError("the camera does not see the POM tag at the start of writing")
    fi = hand.finger_columns
    u_meas = np.asarray(tl.frames[-1].motor_position, dtype=float)[fi]
    u_cmd = np.asarray(backend.u_command, dtype=float)
    lo, hi = u_cmd - window_half, u_cmd + window_half
    if u_range is not None:
        rng_ = np.asarray(u_range, dtype=float)
        lo, hi = np.maximum(lo, rng_[:, 0]), np.minimum(hi, rng_[:, 1])
        bad = np.flatnonzero((u_cmd < lo) | (u_cmd > hi))
        if bad.size:
            k = int(bad[0])
            raise InputError(f"motor {hand.finger_motor[k]}: expected its start "
                             f"{u_cmd[k]:.4f} rad inside the calibrated safe range "
                             f"[{rng_[k, 0]:.4f}, {rng_[k, 1]:.4f}] rad")
    tracker = Tracker(hand, particles, anchor, obs_settings, rng, n_track, weights=weights,
                      point=point)
    t_ns = int(tl.frames[-1].t_ns) if tl.frames else int(tl.t_end_ns)
    return WriteSession(backend, tracker, anchor, u_meas, (lo, hi), obs_settings, writer,
                        settings, true_pom, frames, step_index, t_ns, hand=hand)


# --------------------------------------------------------------------------- the pipeline

REGRASP_SEED = 10_000
"""In the simulator, the k-th regrasp is the world of seed ``seed + k * REGRASP_SEED``."""


MAX_TEXT = 64
"""The longest TEXT ``write`` takes, characters: about 500 waypoints (some minutes of
control); a longer text is refused before any work (10,000 characters ran for hours)."""


def text_path(text: str, writing: WritingSettings) -> Path2D:
    """The waypoints of ``text`` in the letter plane: Fig. 10's letters for a single I, J
    or R, any other text through the Hershey font.

    Raises:
        InputError: empty text, more than MAX_TEXT characters, a spacing over twice the
            height, or text that the font draws no stroke of.
    """
    if not text.strip():
        raise InputError("TEXT: expected something to write, found an empty string")
    if len(text) > MAX_TEXT:
        raise InputError(f"TEXT: expected at most {MAX_TEXT} characters, found {len(text)}")
    if writing.spacing > 2.0 * writing.height:
        raise InputError(f"writing.spacing: expected at most twice the height "
                         f"({writing.height}), found {writing.spacing}")
    if text in LETTERS:
        return letter_waypoints(text, height=writing.height, spacing=writing.spacing)
    path = text_waypoints(text, height=writing.height, spacing=writing.spacing,
                          font=writing.font)
    if not path.strokes:
        raise InputError(f"TEXT: expected characters that font {writing.font!r} draws, "
                         f"found {text!r} (no strokes)")
    return path


def estimate_for_writing(backend: Backend, cfg: Config, rng: np.random.Generator,
                         recorder: Recorder, u_range: Array | None = None,
                         on_iteration: Callable[[IterationRecord], None] | None = None
                         ) -> EstimateResult:
    """Algorithm 2 online, then back to the grasp's motor positions: the text's fit and
    the write window then do not depend on where the twiddles ended (docs/control.md)."""
    return estimate_online(backend, cfg.filter_for(backend.hand), rng, recorder,
                           twiddle=cfg.twiddle, estimation=cfg.estimation, u_range=u_range,
                           on_iteration=on_iteration, return_to_start=True)


@dataclass
class Grasp:
    """A grasp chosen for writing: its backend, its estimate and the placement."""

    backend: Backend
    estimate: EstimateResult
    session: WriteSession
    placement: Placement | None
    regrasps: int
    notes: list[str] = field(default_factory=list)


def fits(placement: Placement) -> bool:
    """The model predicts every waypoint reached with :data:`DEFAULT_MARGIN` from the
    joint limits (near a limit the true hand can move very differently from its
    description: one such grasp took the POM 30-50 mm off its path)."""
    return placement.reachable == len(placement.waypoints) and \
        placement.margin >= DEFAULT_MARGIN


def choose_grasp(backends: Iterator[Backend], cfg: Config, rng: np.random.Generator,
                 recorder: Recorder, path: Path2D, *,
                 true_pom: Callable[[Backend], Callable[[], Array | None] | None]
                 = lambda b: None,
                 u_range: Callable[[Backend], Array | None] = lambda b: None,
                 on_iteration: Callable[[IterationRecord], None] | None = None,
                 on_regrasp: Callable[[int, str], None] | None = None) -> Grasp:
    """Estimate on the first grasp, and regrasp while the estimate is not converged or
    the model predicts the text does not fit (at most ``cfg.writing.max_regrasps``
    times; ``place: centre`` regrasps only for the estimate).

    Raises:
        NotConvergedError: the last grasp's estimate is not converged (its status is
            not_converged or model_mismatch) and ``writing.require_converged`` holds.

    Args:
        backends: the grasps in order: the first, then each regrasp's (a lab's fresh
            grasp; in the simulator a world of another seed).
        true_pom: backend -> a callable giving the true POM (4, 4) in the hand frame, or
            None where there is no truth.
        u_range: backend -> its calibrated (F, 2) safe range, or None.
        on_regrasp: called with (regrasp number, reason) before each regrasp.
    """
    w = cfg.writing
    regrasps = 0
    notes: list[str] = []
    for backend in backends:
        est = estimate_for_writing(backend, cfg, rng, recorder, u_range(backend), on_iteration)
        session = start_session(backend, est.particles, cfg.filter_for(backend.hand), rng,
                                w.window, recorder, u_range=u_range(backend),
                                settings=cfg.control, true_pom=true_pom(backend),
                                step_index=est.steps_used, weights=est.weights,
                                point=est.mean,
                                n_track=cfg.tracking.particles, hand=est.hand)
        trusted = est.converged or not w.require_converged
        if not trusted and regrasps >= w.max_regrasps:
            reason = f" ({est.status_reason})" if est.status_reason else ""
            raise NotConvergedError(
                f"write: the estimate of the grasp is {est.status}{reason}; not writing "
                "on it (--force writes anyway)", status=est.status)
        placement = None if w.place == "centre" or not trusted else \
            session.place(path.points)
        if trusted and (placement is None or fits(placement) or regrasps >= w.max_regrasps):
            return Grasp(backend, est, session, placement, regrasps, notes)
        regrasps += 1
        why = (f"the estimate is {est.status}" if not trusted else
               f"the model predicts {placement.reachable}/{len(placement.waypoints)} "
               f"waypoints reachable (margin {placement.margin:.3f} rad)")
        notes.append(f"regrasp {regrasps}: {why}")
        if on_regrasp is not None:
            on_regrasp(regrasps, why)
    raise InputError("writing: no grasp to write on (the backends ran out)")


def write_path(grasp: Grasp, text: str, path: Path2D,
               on_waypoint: Callable[[WaypointOutcome], None] | None = None) -> WriteResult:
    """Visit the placed waypoints of ``path`` on the chosen grasp (Algorithm 3)."""
    s = grasp.session
    if grasp.placement is not None:
        W = grasp.placement.waypoints
    else:
        W = lay_in_plane(path.points, s.obs.pose)
    return s.write(text, W, path.pen_up, path.stroke_index, on_waypoint)
