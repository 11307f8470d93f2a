"""Running the estimator over a run: from a log (offline) or step by step (online).

Thin glue between the log format, the filter, the refinement and the bound: it turns
a :class:`~handcli.logs.reader.HandLog` into motor moves and hand-frame observations,
runs Algorithm 2 until convergence, and collects what the CLI prints.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError, LogFormatError
from handcli.estimation import resampling
from handcli.estimation.crlb import CrlbAccumulator
from handcli.estimation.filter import (
    FilterSettings,
    ParticleFilter,
    StepReport,
    transmission_prior_std,
)
from handcli.estimation.likelihood import Observation, average_frames
from handcli.estimation.refine import FIT_GATE, History, Refined, fit_limit, refine
from handcli.files import atomic_output, check_regular_file
from handcli.model.hand import HandModel
from handcli.model.se3 import average_poses, inv
from handcli.settings import setting, validate

Array = NDArray[np.float64]

ESTIMATE_FORMAT = "handcli-estimate-1"

STATUSES = ("converged", "not_converged", "model_mismatch")
"""An estimate's status: ``converged`` (the std is below the threshold and the data
agree with the model), ``not_converged`` (the std is not, yet), ``model_mismatch`` (the
std is, but the observations contradict the model: the refinement rejected or
failed, the particle set collapsed because Gamma failed, not because of data, or in
the last steps the filter re-anchored or its gate rejected an observation that the
fit with the hand's parameters cannot explain either)."""


@dataclass(frozen=True)
class EstimationSettings:
    """The estimate's point, refinement and convergence rule (``estimation.*`` in a
    configuration file); the particle filter's own settings are
    :class:`~handcli.estimation.filter.FilterSettings`."""

    refine: bool = setting(True, doc="report the least-squares refinement over all "
                           "observations once the particles agree")
    refine_below: float = setting(0.15, lo=0.0, hi=10.0, lo_open=True,
                                  doc="largest particle std under which the refinement "
                                  "runs, rad")
    point: str = setting("model", choices=("model", "plain"),
                         doc="model: the point from the fit that also estimates the "
                         "hand's uncertain parameters; plain: the fixed-hand fit's")
    model_point_below: float = setting(0.03, lo=0.0, hi=10.0,
                                       doc="fixed-hand std under which the hand-parameter "
                                       "fit runs, rad")
    refine_model: bool = setting(False, doc="judge convergence on the std with the "
                                 "hand's parameters as well")
    tendon_stiffness: float = setting(float("inf"), lo=1e3, hi=1e9, infinite=True,
                                      doc="the tendon stiffness the motion model assumes, "
                                      "N/m: inf is the paper's inextensible tendon "
                                      "(eq. 18); finite: the elastic Gamma "
                                      "(docs/compliance.md)")
    spring_scale: float = setting(1.0, lo=1e-6, hi=1e6,
                                  doc="the description's k_p, k_d times this are the joint "
                                  "springs, N m/rad (used with a finite tendon_stiffness)")
    drift: bool = setting(False, doc="the whole-history fits let the POM drift in the "
                          "grasp frame as a random walk of the filter's model-error "
                          "term (filter.model_error_p, _r, learned with "
                          "model_error_learn) per step, instead of fixing it at one "
                          "pose (eq. 6)")
    fit_gate: float = setting(FIT_GATE, lo=0.0, hi=1e12, lo_open=True,
                              doc="largest cost per residual at which a refinement is "
                              "believed")
    model_fit_level: float = setting(0.999, lo=0.5, hi=1.0,
                                     doc="converged only if the fit with the hand's "
                                     "parameters costs at most this quantile of chi-square "
                                     "for its residuals (1: fit_gate alone)")
    min_observed: int = setting(3, lo=1, hi=1000, integer=True,
                                doc="observed iterations before convergence may be "
                                "declared")
    collapse_failed: float = setting(0.9, lo=0.0, hi=1.0,
                                     doc="a step in which more than this fraction of the "
                                     "particles failed Gamma makes a collapse the model's, "
                                     "not the data's (a large move that takes half the "
                                     "particles past a joint limit is common and honest)")
    recent_steps: int = setting(3, lo=1, hi=1000, integer=True,
                                doc="steps back that a failed-Gamma collapse, a "
                                "re-anchoring or an observation the gate rejected "
                                "counts against convergence")
    rejudge_rejected: bool = setting(True, doc="an observation the gate rejected in the "
                                     "last recent_steps counts against convergence only "
                                     "if the fit with the hand's parameters on every "
                                     "observation, the rejected ones taken back, fails "
                                     "the chi-square test of model_fit_level (off: "
                                     "always)")
    floor_at_bound: bool = setting(True, doc="never report a std below the Cramer-Rao "
                                   "bound of the same moves")
    contact_prior: float = setting(0.003, lo=1e-5, hi=0.05,
                                   doc="prior std of each fingertip contact point in the "
                                   "hand-parameter fit, m (where an object touches a round "
                                   "tip is known to a few mm)")
    pulley_prior: float = setting(0.03, lo=1e-4, hi=1.0,
                                  doc="prior std of the pulley ratios in the hand-parameter "
                                  "fit, relative")
    camera_pos_prior: float = setting(0.001, lo=0.0, hi=0.1,
                                      doc="std of the camera-to-hand calibration's position "
                                      "in the hand-parameter fit, m (0 with "
                                      "camera_rot_prior_deg 0: the calibration is exact)")
    camera_rot_prior_deg: float = setting(0.5, lo=0.0, hi=45.0,
                                          doc="std of the camera-to-hand calibration's "
                                          "rotation in the hand-parameter fit, degrees")
    per_finger_fit: bool = setting(True, doc="fit the pulley ratios (and two fingers' "
                                   "springs) per finger in the hand-parameter fit (false: "
                                   "one ratio for the hand; the elastic tendon's fit is "
                                   "always per hand)")
    model_when_rejected: bool = setting(True, doc="when the fit with the hand as described "
                                        "is rejected, try the fit with its parameters")
    prior_when_unexplained: bool = setting(True, doc="report at least the prior's "
                                           "spread when the estimate has not converged "
                                           "and no whole-history fit explains the data")
    inflate_by_fit: bool = setting(True, doc="scale the reported std by the square root of "
                                   "the fit's cost per residual when it exceeds 1 (the "
                                   "data scatter more than the noise model says)")


@dataclass
class StepData:
    """One twiddle step as the estimator sees it."""

    du: Array                      # (F,) finger-motor move, rad
    obs: Observation | None        # the POM in the hand frame, or None (no tag seen)
    truth: Array | None            # (2F,) ground truth at the end of the step, rad
    u: Array                       # (F,) absolute finger-motor positions after the step


@dataclass
class RunData:
    """A run prepared for the estimator."""

    initial: Observation
    u0: Array                      # (F,) absolute finger-motor positions at the start
    steps: list[StepData]
    truth0: Array | None = None
    camera_in_hand: Array | None = None
    notes: list[str] = field(default_factory=list)   # assumptions the reading made


def finger_motor_index(hand: HandModel, motor_names: list[str]) -> list[int]:
    """Columns of the finger motors (hand.finger_motor order) in a log's motor vector."""
    missing = [m for m in hand.finger_motor if m not in motor_names]
    if missing:
        raise LogFormatError(f"the log's motors {motor_names} lack the finger motors "
                             f"{missing} of hand {hand.name!r}: wrong --hand?")
    return [motor_names.index(m) for m in hand.finger_motor]


def _camera_in_hand(log: Any, hand: HandModel) -> Array:
    if log.camera_in_hand is not None:
        return np.asarray(log.camera_in_hand, dtype=float)
    if hand.palm_tag is not None and len(log.palm_in_camera):
        # palm tag fixed in the hand: camera_in_hand = palm_in_hand inv(palm_in_camera)

        palm = average_poses(log.palm_in_camera[: min(30, len(log.palm_in_camera))])
        return hand.palm_tag.tag_in_hand @ inv(palm)
    raise LogFormatError(f"{log.path}: no /handcli/camera_in_hand and no palm tag "
                         "observations: cannot put the tag poses in the hand frame "
                         "(run calibrate extrinsics, or record the palm tag)")


def run_data_from_log(log: Any, hand: HandModel, sigma_p: float, sigma_r: float,
                      frames: str = "all") -> RunData:
    """Observations and moves of a log, in the hand frame.

    The moves are differences of the finger motors' positions: the start is the last
    ``/handcli/motor_state`` reading before the first command (the format makes that
    topic optional, but without a reading there the start is unknown and the first
    move cannot be computed: a LogFormatError names what is missing, rather than taking
    the first command as the start and the first move as zero); each step ends at its
    last motor_state reading, or at its command when it has none (that assumption,
    the motors reached their commands, is stated in the returned ``notes``).

    Args:
        frames: "all" (every frame after the step's settled event, averaged on SE(3))
            or "first" (only the first such frame: one observation per step, as the
            paper).
    Raises:
        LogFormatError: no twiddle steps, no POM observation before the first move, no
            motor_state reading before the first command, or motor_state records
            without the hand's finger motors.
    """
    if frames not in ("all", "first"):
        raise InputError(f"--frames: expected 'all' or 'first', found {frames!r}")
    cols = finger_motor_index(hand, list(log.motor_names))
    cam = _camera_in_hand(log, hand)

    def observation(tags: Array) -> Observation | None:
        if tags is None or len(tags) == 0:
            return None
        poses = cam[None] @ np.asarray(tags)
        if frames == "first":
            return Observation(poses[0], 1)
        return average_frames(poses, sigma_p, sigma_r)

    first = log.initial()
    steps = log.steps()
    if not steps:
        raise LogFormatError(f"{log.path}: the log has no twiddle steps (no motor commands)")
    init_obs = observation(first.frames_in_camera)
    if init_obs is None:
        raise LogFormatError(f"{log.path}: no POM tag observation before the first move")
    n_states = len(log.motor_state_t)
    if first.u is None:
        found = ("the log has no /handcli/motor_state records" if n_states == 0 else
                 f"its {n_states} /handcli/motor_state readings all come after the first "
                 "motor command")
        raise LogFormatError(
            f"{log.path}: expected a /handcli/motor_state reading before the first motor "
            f"command (the finger motors' positions at the start, from which the first "
            f"move is measured), found none: {found}")
    # the readings' own motor order (a writer may name the motors of motor_state in
    # another order than those of motor_command)
    state_cols = finger_motor_index(hand, list(log.motor_state_names)) if \
        log.motor_state_names else cols

    commanded = 0

    def motors(step: Any) -> Array:
        nonlocal commanded
        if step.motor_position is not None:
            return np.asarray(step.motor_position, dtype=float)[state_cols]
        commanded += 1
        return np.asarray(step.u, dtype=float)[cols]

    u_prev = np.asarray(first.u, dtype=float)[state_cols]
    u0 = u_prev.copy()
    out = []
    for st in steps:
        u = motors(st)
        out.append(StepData(u - u_prev, observation(st.frames_in_camera),
                            None if st.truth is None else np.asarray(st.truth, float), u))
        u_prev = u
    truth0 = None if first.truth is None else np.asarray(first.truth, float)
    notes = []
    if commanded:
        notes.append(f"{commanded} of {len(steps)} steps have no /handcli/motor_state "
                     "reading: their moves are taken from the motor commands (the motors "
                     "are assumed to have reached them)")
    return RunData(init_obs, u0, out, truth0, cam, notes)


@dataclass
class IterationRecord:
    iteration: int
    ess: float
    max_std: float
    max_abs_error_rad: float | None
    particle_max_std: float
    stages: int
    failed: int
    observed: bool
    rejected: bool
    note: str = ""
    mean: Array | None = None      # (2F,) estimate after this iteration, rad
    std: Array | None = None       # (2F,) its std, rad
    truth: Array | None = None     # (2F,) ground truth, rad


@dataclass
class EstimateResult:
    """What ``handcli estimate`` reports (and ``-o`` saves)."""

    hand: HandModel
    converged: bool
    iterations: int
    mean: Array
    std: Array
    max_abs_error_rad: float | None
    elapsed_s: float
    per_iteration: list[IterationRecord]
    particles: Array
    weights: Array
    settings: FilterSettings
    refined: bool
    crlb_std: Array | None = None
    truth: Array | None = None
    notes: list[str] = field(default_factory=list)
    source: str = ""
    steps_used: int = 0
    anchor_pose: Array | None = None
    std_with_model: Array | None = None
    point: str = "plain"           # "model", "plain", or "prior" (Estimation.result)
    status: str = "not_converged"
    status_reason: str = ""
    fit_cost: float | None = None   # the fixed-hand fit's cost per whitened residual
    std_filter: Array | None = None  # (2F,) the std that judges convergence (Sec. 6.1), rad
    u_end: Array | None = None     # (F,) finger-motor positions after the last step, rad
    refinement: str = ""          # the last step's refinement: "ok", "not_run: <reason>",
    # "failed: <reason>" or "rejected: cost ..." (Estimation.refinement)
    model_refinement: str = ""    # the same for the fit with the hand's parameters
    # the last step's whole-history fits, used or not: "hand_as_described" and
    # "hand_fitted", each {"std": (2F,) rad, "cost_per_residual": float}, and
    # "particles": {"std": (2F,) rad} (what the reported std is built from)
    fits: dict[str, dict[str, Any]] = field(default_factory=dict)
    # the tendon's take-up per move when estimated: (value, std of its log), from the
    # fit that gave the point or else the particles; None: the description's (1)
    transmission: tuple[float, float] | None = None
    # the model-error term learned from the innovations (filter.model_error_learn): m per
    # m moved and rad per rad turned; None when not learned
    model_error: tuple[float, float] | None = None

    def to_json(self) -> dict[str, Any]:
        names = self.hand.joint_names
        out = {
            "status": self.status,
            "converged": self.converged,
            "iterations": self.iterations,
            "joints": dict(zip(names, self.mean.tolist(), strict=True)),
            "std": dict(zip(names, self.std.tolist(), strict=True)),
            "std_filter": None if self.std_filter is None else dict(
                zip(names, self.std_filter.tolist(), strict=True)),
            "max_abs_error_rad": self.max_abs_error_rad,
            "particles": int(self.settings.n_particles),
            "elapsed_s": self.elapsed_s,
            "per_iteration": [
                {"iteration": r.iteration, "ess": r.ess, "max_std": r.max_std,
                 "max_abs_error_rad": r.max_abs_error_rad} for r in self.per_iteration],
            "refined": self.refined,
            "prior": self.settings.prior,
        }
        if self.refinement:
            out["refinement"] = self.refinement
        if self.model_refinement:
            out["model_refinement"] = self.model_refinement
        if self.crlb_std is not None:
            out["crlb_std"] = dict(zip(names, self.crlb_std.tolist(), strict=True))
        out["point_estimate"] = self.point
        if self.std_with_model is not None:
            out["std_with_model"] = dict(zip(names, self.std_with_model.tolist(),
                                             strict=True))
        if self.truth is not None:
            out["truth"] = dict(zip(names, self.truth.tolist(), strict=True))
        if self.status_reason:
            out["status_reason"] = self.status_reason
        out["fit_cost_per_residual"] = self.fit_cost
        if self.fits:
            out["fits"] = {
                k: {q: (dict(zip(names, np.asarray(v).tolist(), strict=True))
                        if q == "std" else v) for q, v in f.items()}
                for k, f in self.fits.items()}
        if self.transmission is not None:
            out["transmission"] = {"value": self.transmission[0],
                                   "log_std": self.transmission[1]}
        if self.model_error is not None:
            out["model_error"] = {"position_per_m": self.model_error[0],
                                  "rotation_per_rad": self.model_error[1]}
        if self.notes:
            out["notes"] = self.notes
        return out


# The hand-parameter fit only changes the reported point, not the filter or the
# convergence test, so it runs only near convergence (EstimationSettings.
# model_point_below): it costs 2P more residual passes per Levenberg-Marquardt
# iteration, over a history that grows with every step.


class Estimation:
    """Algorithm 2 driven one step at a time (offline from a log, or online).

    Convergence (Sec. 6.1): the largest per-joint standard deviation below
    ``settings.converge_std``. With ``refine_estimate`` (the default) and once the
    particles agree to within ``refine_below`` rad, the estimate and its standard
    deviation are those of the least-squares refinement over all observations
    (:mod:`handcli.estimation.refine`); otherwise the particles' weighted mean and std.
    A refinement whose cost the noise model cannot explain (more than
    ``estimation.fit_gate`` per residual) is discarded for that step, and the
    run's notes say so once.

    Args:
        bound: True to accumulate the Cramer-Rao bound (:mod:`handcli.estimation.crlb`)
            for the moves made, linearised at the estimates, or a CrlbAccumulator.
        estimation: the refinement and convergence settings. Its ``point``, "model"
            (the default): the reported configuration comes from a second
            refinement that also fits the hand's uncertain parameters (pulley ratios,
            contact points) under their priors, which removes most of the bias a
            mis-described hand leaves (Table 1: mean errors 0.016-0.027 rad against
            0.020-0.053 with "plain"). Its std, wider because it carries the
            parameters' uncertainty, is reported as ``std_with_model``; convergence is
            still judged on the fixed-hand std (Sec. 6.1's criterion), which that
            wider std rarely meets. "plain": the fixed-hand refinement's point. The
            second fit runs once the fixed-hand std is below ``model_point_below``.
            Its ``refine_model``: judge convergence on the std with the parameters as
            well (honest, but it rarely reaches 0.01 rad).
    """

    def __init__(self, hand: HandModel, settings: FilterSettings, rng: np.random.Generator,
                 initial: Observation, u0: Array, *, truth0: Array | None = None,
                 estimation: EstimationSettings = EstimationSettings(),
                 bound: Any = None, camera_in_hand: Array | None = None) -> None:
        validate(estimation, "estimation.")
        self.cfg = estimation
        # (4, 4) the reported camera pose in the hand frame: the frame of the
        # calibration's error in the hand-parameter fit (None: the hand frame)
        self.camera_in_hand = None if camera_in_hand is None else \
            np.asarray(camera_in_hand, dtype=float)
        if np.isfinite(estimation.tendon_stiffness):
            hand = hand.replace(tendon_stiffness=estimation.tendon_stiffness,
                                spring_scale=estimation.spring_scale)
        refine_estimate, refine_below = estimation.refine, estimation.refine_below
        refine_model, point = estimation.refine_model, estimation.point
        self.t0 = time.perf_counter()
        self.refine_model = refine_model
        self.point = point if refine_estimate else "plain"
        self.std_model: Array | None = None
        self.hand, self.settings = hand, settings
        self.pf = ParticleFilter(hand, settings, rng,
                                 motor_u=u0 if settings.prior == "tendon" else None)
        self.pf.observe_initial(initial)
        # (2F,) rad: the prior's spread, what is known before any move
        self.prior_std = self.pf.std()
        self.prior_mean = self.pf.mean()
        self.hist = History(initial, [], [])
        self.prior_u = u0 if settings.prior == "tendon" else None
        self.refine_estimate, self.refine_below = refine_estimate, refine_below
        if bound is True:

            bound = CrlbAccumulator(hand, settings.sigma_p, settings.sigma_r,
                                    frames_per_step=initial.frames, prior=settings.prior,
                                    prior_params={"box": settings.box,
                                                  "slack": settings.tendon_slack})
        self.bound = bound
        self._anchor = initial
        self.records: list[IterationRecord] = []
        self.notes: list[str] = []
        self._unfit_said = False
        self._failed_said = ""
        # what became of the refinement at the last step: "ok", "not_run: <reason>",
        # "failed: <reason>" or "rejected: cost ..." (EstimateResult.refinement);
        # model_refinement likewise for the fit with the hand's parameters ("" when it
        # does not apply: point "plain" or no fixed-hand refinement)
        self.refinement = "not_run: no step yet"
        self.model_refinement = ""
        self.mean, self.std = self.pf.mean(), self.pf.std()
        self.refined = False
        self.fit: Refined | None = None     # the fixed-hand refinement behind the estimate
        self.truth = truth0
        self.error: float | None = None
        self.last_refinement: Refined | None = None   # the fixed-hand fit of this step
        self.point_fit: Refined | None = None         # the fit that gave the point
        self.std_reported = self.std
        self._diagnostic: tuple[int, Refined] | None = None
        # the observations the gate rejected, by their index in hist.obs (where they
        # are None), and the last re-judgement of them: (step, reason or "")
        self.rejected_obs: dict[int, Observation] = {}
        self._rejudged: tuple[int, str] | None = None
        # the last fixed-hand fit's c_0: where the next fit starts when undoing the moves
        # from the particles' mean fails (refine's c0_guess)
        self._c0_warm: Array | None = None
        # this step's fit with the hand's parameters, when one ran and is finite (used
        # or not): its std carries the hand's uncertainty (_reported_std)
        self.model_fit: Refined | None = None
        self.fixed_fit: Refined | None = None      # this step's fit with the hand as described
        self.u_end = np.asarray(u0, dtype=float).copy()

    @property
    def settled(self) -> bool:
        """Largest per-joint std below converge_std (Sec. 6.1), after at least
        ``min_observed`` observed iterations: one or two sharp observations can
        collapse the particles onto a wrong mode whose refined std is small (measured
        with the box prior). A settled estimate is converged or a model mismatch."""
        observed = sum(r.observed and not r.rejected for r in self.records)
        return observed >= self.cfg.min_observed and \
            float(np.max(self.std)) < self.settings.converge_std

    @property
    def converged(self) -> bool:
        """Settled, and the data agree with the model (:attr:`status`)."""
        return self.status == "converged"

    @property
    def status(self) -> str:
        """One of :data:`STATUSES`."""
        if not self.settled:
            return "not_converged"
        return "model_mismatch" if self.mismatch_reason() else "converged"

    def mismatch_reason(self) -> str:
        """Why the observations contradict the model ("" when they do not): the
        whole-history refinement did not run, failed or cost more than ``fit_gate`` per
        residual; the fit with the hand's parameters, which gives the point and the
        std that carries the hand's uncertainty (``point`` "model"), failed or cost more
        than that, or more than the ``model_fit_level`` quantile of chi-square for its
        residuals (:func:`~handcli.estimation.refine.fit_limit`); or, in the last
        ``recent_steps``, more than ``collapse_failed`` of the particles failed Gamma,
        the filter had to re-anchor or re-inflate, or the gate rejected an observation
        (one that no particle's prediction explains, beyond ``gate_chi2`` with the
        model's allowance) that the model cannot explain either: the whole-history fits
        leave it out, so their cost cannot show it, and it is judged by the fit with the
        hand's parameters on every observation with the rejected ones taken back, under
        the same chi-square test (:meth:`_rejections_unexplained`; ``rejudge_rejected``
        off: every such rejection counts). A rejection that fit explains was the
        particles' miss, not the model's."""
        cfg = self.cfg
        recent = self.records[-cfg.recent_steps:]
        n = self.settings.n_particles
        for r in recent:
            if r.failed > cfg.collapse_failed * n:
                return (f"iteration {r.iteration}: {r.failed} of {n} particles failed the "
                        "motion model (Gamma): the particles collapsed on the model's "
                        "failures, not on the data")
            if "re-anchored" in r.note or "re-inflated" in r.note or \
                    "re-sampled around" in r.note:
                return (f"iteration {r.iteration}: the filter lost the observations and "
                        "recovered (re-anchored or re-inflated)")
            if r.rejected:
                why = self._rejections_unexplained()
                if why:
                    return (f"iteration {r.iteration}: an observation that no particle's "
                            f"prediction explains was rejected by the gate, {why}")
        fit = self.last_refinement
        if fit is None:
            fit = self._diagnostic_fit()
        if fit is None or not fit.ok:
            return "the whole-history refinement failed, so the fit to the data is unknown"
        if not np.isfinite(fit.cost) or fit.cost_per_residual > cfg.fit_gate:
            return (f"the whole-history fit costs {fit.cost_per_residual:.3g} per whitened "
                    f"residual; the noise model explains at most {cfg.fit_gate:g}")
        if self.point == "model" and self.model_refinement.startswith(("failed", "rejected")):
            # without it the reported std lacks the hand's uncertainty, and whether the
            # data agree with the model within that uncertainty is unknown
            return f"the fit with the hand's parameters {self._model_refinement_said()}"
        rm = self.model_fit
        if self.model_refinement == "ok" and rm is not None:
            # with the hand's uncertain parameters fitted the model has what a lab's
            # description leaves open; whitened residuals it still cannot explain are
            # the data disagreeing with the model, not noise (fit_limit)
            excess = self._beyond_chi2(rm)
            if excess:
                return (f"the fit with the hand's parameters {excess}: the data disagree "
                        "with the model even with the hand's parameters fitted")
        return ""

    def _beyond_chi2(self, fit: Refined) -> str:
        """"" when the fit (ran, ok) costs at most the ``model_fit_level`` quantile of
        chi-square for its residuals per whitened residual
        (:func:`~handcli.estimation.refine.fit_limit`); else the clause "costs ... above
        ..." that says by how much."""
        level = self.cfg.model_fit_level
        limit = fit_limit(fit.n_residuals, level)
        if fit.cost_per_residual <= limit:
            return ""
        return (f"costs {fit.cost_per_residual:.3g} per whitened residual, above "
                f"{limit:.3g} (the {level:g} quantile of chi-square for its "
                f"{fit.n_residuals} residuals)")

    def _rejections_unexplained(self) -> str:
        """Why the gate's rejections contradict the model ("" when they do not): the
        fit with the hand's parameters (:meth:`refit`) on the whole history with every
        rejected observation taken back failed, or costs more per whitened residual than
        the ``model_fit_level`` quantile of chi-square for its residuals
        (:func:`~handcli.estimation.refine.fit_limit`). Cached per step."""
        cfg = self.cfg
        if not cfg.rejudge_rejected:
            return "and the whole-history fits leave it out"
        k = len(self.records)
        if self._rejudged is not None and self._rejudged[0] == k:
            return self._rejudged[1]
        obs = list(self.hist.obs)
        for i, o in self.rejected_obs.items():
            obs[i] = o
        # from the particles' mean, as this step's fits (from the point they gave, the
        # fit can end in another minimum)
        r = self.refit(self.pf.mean(), model=True,
                       hist=History(self.hist.initial, list(self.hist.du), obs))
        if not r.ok:
            why = ("and the fit with the hand's parameters that takes it back failed "
                   f"({r.reason})")
        else:
            excess = self._beyond_chi2(r)
            why = "" if not excess else \
                f"and the fit with the hand's parameters that takes it back {excess}"
        self._rejudged = (k, why)
        return why

    def _model_refinement_said(self) -> str:
        """The fit with the hand's parameters' outcome as a clause: "failed: why" ->
        "failed (why)"."""
        return f"{self.model_refinement.replace(': ', ' (', 1)})"

    def _reported_std(self, fixed: Refined | None = None) -> Array:
        """The uncertainty reported with the point (2F,), rad: the std of the fit that
        gave it (with the hand's uncertain parameters when that fit ran), scaled by the
        square root of its cost per residual when above 1 (the data scatter more than
        the noise model says: the usual scaling of a least-squares covariance by the
        reduced chi-square; a rejected fit's cost scales the particles' std the same
        way); at least each whole-history fit of the step, used or rejected (with the
        hand as described, ``fixed`` or this step's, and with its parameters fitted),
        scaled the same way: when the model does not explain the data the particles
        collapse, while a fit's std still carries what the moves leave unknown; at
        least the prior's spread when the estimate has not converged and no fit of
        the step explains the data (every one ran and was rejected, or none could
        run): the data then contradict the model, and the model's posterior is not
        knowledge; never above the prior's spread (or the filter's own std, if
        larger): the joints' range bounds what is unknown; and never below the
        Cramer-Rao bound of the same moves.
        Convergence is still judged on the filter's std (:attr:`std`)."""
        std = self.std if self.std_model is None else np.maximum(self.std, self.std_model)
        # the fit that gave the point, or else the one that was rejected: its misfit is
        # how far the data are from the model the particles assume
        fit = self.point_fit if self.point_fit is not None else self.last_refinement
        if self.cfg.inflate_by_fit and fit is not None and fit.ok and \
                np.isfinite(fit.cost_per_residual) and fit.cost_per_residual > 1.0:
            std = std * np.sqrt(fit.cost_per_residual)
        fits = self._step_fits(fixed)
        if self.cfg.inflate_by_fit:
            for f in fits:
                std = np.maximum(std, f.std * np.sqrt(max(1.0, f.cost_per_residual)))
        # the joints' range bounds what is unknown: never more than the prior's spread
        std = np.minimum(std, np.maximum(self.prior_std, self.std))
        if self.cfg.prior_when_unexplained and self.status != "converged" and \
                not any(map(self._fits, fits)):
            std = np.maximum(std, self.prior_std)
        if self.cfg.floor_at_bound and self.bound is not None:
            b = self.bound.std
            if b is not None and np.all(np.isfinite(b)):
                std = np.maximum(std, b)
        return std

    def _step_fits(self, fixed: Refined | None = None) -> list[Refined]:
        """This step's whole-history fits that ran to a finite std and cost: with the
        hand as described (``fixed``, or the step's own) and with its parameters."""
        return [f for f in (self.fixed_fit if fixed is None else fixed, self.model_fit)
                if f is not None and f.ok and np.all(np.isfinite(f.std)) and
                np.isfinite(f.cost_per_residual)]

    def _fit_cost(self) -> float | None:
        """The cost per whitened residual of this step's fixed-hand fit (run for the
        check when the estimate did not need it), or None when no fit ran."""
        fit = self.last_refinement
        if fit is None and self.settled:
            fit = self._diagnostic_fit()
        if fit is None or not fit.ok or not np.isfinite(fit.cost):
            return None
        return float(fit.cost_per_residual)

    def _diagnostic_fit(self) -> Refined | None:
        """The fixed-hand refinement run only to check the fit (refinement off, or the
        particles' std too wide for it to have run), cached per step."""
        k = len(self.records)
        if self._diagnostic is None or self._diagnostic[0] != k:
            r = self.refit(self.pf.mean())
            self._diagnostic = (k, r)
            if r.ok:
                self._c0_warm = r.c0
        return self._diagnostic[1]

    def _model_fit_instead(self, fixed: Refined) -> bool:
        """When the fixed-hand fit is rejected, the fit that also estimates the hand's
        uncertain parameters (contact points, pulley ratios: a lab knows them to a few
        mm and per cent) may explain the data; if it does, its point and std are the
        estimate's (and judge convergence: the hand as described does not fit).
        Returns whether it was used."""
        if not self.cfg.model_when_rejected:
            return False
        rm = self.refit(self.mean, model=True)
        if rm.ok and np.all(np.isfinite(rm.c)) and np.all(np.isfinite(rm.std)):
            self.model_fit = rm
        if not (self._fits(rm) and np.all(np.isfinite(rm.c)) and
                np.all(np.isfinite(rm.std))):
            return False
        self.mean, self.std, self.refined = rm.c, rm.std, True
        self.fit = self.point_fit = self.last_refinement = rm
        self.std_model = rm.std
        self.refinement = (f"ok: with the hand's parameters fitted (the hand as described "
                           f"cost {fixed.cost_per_residual:.3g} per residual)")
        self.model_refinement = "ok"
        return True

    def fit_hand(self) -> HandModel:
        """The hand the whole-history fits start from: the description, with the
        particles' mean transmission when the filter estimates it."""
        if not self.pf.estimates_transmission:
            return self.hand
        return self.hand.replace(transmission=float(np.exp(self.pf.transmission()[0])))

    def refit(self, guess: Array, model: bool = False, hist: History | None = None
              ) -> Refined:
        """The whole-history refinement from ``guess`` (2F,), rad, with the hand as
        described (its transmission estimated too when the filter estimates it, under
        the filter's prior std of it: the particles' posterior would count the data
        twice) or, ``model``, with its uncertain parameters (:meth:`model_fit_args`);
        over ``hist`` (default the estimate's history)."""
        s = self.settings
        extra: dict[str, Any] = self.model_fit_args() if model else {}
        if self.pf.estimates_transmission:
            extra["transmission_prior"] = transmission_prior_std(s)
        if s.tendon_stretch_max > 0:
            extra["stretch_max"] = s.tendon_stretch_max
        if self.cfg.drift:
            extra["drift"] = self.pf.model.model_error()
        return refine(self.fit_hand(), self.hist if hist is None else hist, guess, s.sigma_p,
                      s.sigma_r, self.prior_u, s.tendon_slack, c0_guess=self._c0_warm,
                      **extra)

    def model_fit_args(self) -> dict[str, Any]:
        """refine's arguments for the fit with the hand's uncertain parameters: their
        priors, and the camera-to-hand calibration's (None when both of its stds are 0)."""
        c = self.cfg
        cam = None if c.camera_pos_prior == 0 and c.camera_rot_prior_deg == 0 else \
            (max(c.camera_pos_prior, 1e-9), max(np.radians(c.camera_rot_prior_deg), 1e-9))
        return {"with_model": True, "contact_prior": c.contact_prior,
                "pulley_prior": c.pulley_prior, "camera_prior": cam,
                "camera": self.camera_in_hand,
                # the elastic Gamma takes one set of pulleys and springs for the hand
                "per_finger": c.per_finger_fit and not np.isfinite(self.hand.tendon_stiffness)}

    def _fits(self, r: Refined) -> bool:
        """The refinement ran and its cost is one the noise model can explain."""
        return r.ok and bool(np.isfinite(r.cost)) and \
            r.cost_per_residual <= self.cfg.fit_gate

    def step(self, st: StepData) -> IterationRecord:
        """One iteration: filter step, refinement, bound, record."""
        c_before = self.mean
        rep: StepReport = self.pf.step(st.du, st.obs)
        self.u_end = np.asarray(st.u, dtype=float).copy()
        if self.bound is not None and st.obs is not None and not rep.rejected:
            # the bound for the moves made, linearised at the estimate (crlb.py); a step
            # without an observation is left out of it (an approximation); the tendon's
            # take-up, when estimated, at the particles' mean (the bound takes it as known)
            du_taken = st.du if not self.pf.estimates_transmission else \
                np.asarray(st.du, dtype=float) * float(np.exp(self.pf.transmission()[0]))
            self.bound.update(c_before, du_taken, self._anchor.pose, frames=st.obs.frames,
                              frames_prev=self._anchor.frames)
        if st.obs is not None and not rep.rejected:
            self._anchor = st.obs
        self.hist.du.append(st.du)
        # an observation the gate rejected (a wrong detection) stays out of the refinement
        if rep.rejected and st.obs is not None:
            self.rejected_obs[len(self.hist.obs)] = st.obs
        self.hist.obs.append(None if rep.rejected else st.obs)
        self.mean, self.std = self.pf.mean(), self.pf.std()
        self.refined = False
        self.fit = None
        self.std_model = None
        unfit, failed = "", ""
        self.model_refinement = ""
        self.last_refinement = self.point_fit = self.model_fit = self.fixed_fit = None
        pstd = float(np.max(self.std))
        if not self.refine_estimate:
            self.refinement = "not_run: estimation.refine is off"
        elif not pstd < self.refine_below:
            self.refinement = (f"not_run: the particles' largest std {pstd:.3g} rad is not "
                               f"below estimation.refine_below {self.refine_below:g} rad")
        else:
            r = self.refit(self.mean, model=self.refine_model)
            self.last_refinement = self.fixed_fit = r
            if r.ok:
                self._c0_warm = r.c0
            if not r.ok or not np.all(np.isfinite(r.std)):
                # e.g. a hypothesised trajectory that leaves the joint limits (a joint near
                # its limit): the particles' own estimate stands, and the run says so
                why = r.reason or "its covariance is not finite"
                self.refinement = f"failed: {why}"
                failed = (f"the refinement failed ({why}); the particles' estimate and "
                          "std are reported")
            elif not self._fits(r) and self._model_fit_instead(r):
                pass       # the fit with the hand's parameters explains the data: used
            elif not self._fits(r):
                # the whole-history fit (POM fixed in the grasp frame, eq. 6) explains
                # the observations far worse than its noise model allows, with the hand
                # as described and with its parameters fitted: the particles' own
                # estimate stands
                self.refinement = (f"rejected: cost {r.cost_per_residual:.3g} per residual "
                                   f"above estimation.fit_gate {self.cfg.fit_gate:g}")
                unfit = (f"the refinement did not fit the observations "
                         f"({r.cost_per_residual:.3g} per residual); the particles' "
                         "estimate is reported")
            else:
                self.refinement = "ok"
                guess = self.mean
                self.mean, self.std, self.refined = r.c, r.std, True
                self.fit = self.point_fit = r
                if self.refine_model:
                    self.std_model = r.std
                elif self.point == "model" and float(np.max(r.std)) < self.cfg.model_point_below:
                    # the point from the refinement that also fits the hand's pulley
                    # ratios and contact points (less bias from a mis-described hand);
                    # the std that judges convergence stays the fixed-hand one
                    rm = self.refit(guess, model=True)
                    if rm.ok and np.all(np.isfinite(rm.std)):
                        self.model_fit = rm
                    if not rm.ok or not (np.all(np.isfinite(rm.c)) and
                                         np.all(np.isfinite(rm.std))):
                        self.model_refinement = \
                            f"failed: {rm.reason or 'its covariance is not finite'}"
                    elif not self._fits(rm):
                        self.model_refinement = (
                            f"rejected: cost {rm.cost_per_residual:.3g} per residual above "
                            f"estimation.fit_gate {self.cfg.fit_gate:g}")
                    else:
                        self.model_refinement = "ok"
                        self.mean, self.std_model = rm.c, rm.std
                        self.point_fit = rm
                elif self.point == "model":
                    self.model_refinement = (
                        f"not_run: the fixed-hand std {float(np.max(r.std)):.3g} rad is not "
                        f"below estimation.model_point_below {self.cfg.model_point_below:g} "
                        "rad")
        if self.model_refinement and self.model_refinement != "ok" and \
                not self.model_refinement.startswith("not_run"):
            failed = "; ".join(x for x in (failed, (
                f"the refinement with the hand's parameters "
                f"{self._model_refinement_said()}; the fixed-hand point is reported")) if x)
        self.std_reported = self._reported_std()
        if st.truth is not None:
            self.truth = st.truth
        self.error = None if st.truth is None else float(np.max(np.abs(self.mean - st.truth)))
        k = len(self.records) + 1
        note = rep.recovered or ("observation rejected by the gate" if rep.rejected else "")
        # a failed refinement is said when it starts failing (again), with its reason
        kind = (self.refinement.partition(":")[0] + "|" +
                self.model_refinement.partition(":")[0]) if failed else ""
        said = "; ".join(x for x in (note, "" if self._unfit_said else unfit,
                                     failed if kind != self._failed_said else "") if x)
        note = "; ".join(x for x in (note, unfit, failed) if x)
        self._unfit_said |= bool(unfit)
        self._failed_said = kind
        if said:                      # an unfit history is said once, when it starts
            self.notes.append(f"iteration {k}: {said}")
        # the particles' largest joint std (the sampler's covers the transmission too)
        particle_std = float(np.max(self.pf.std())) if self.pf.estimates_transmission \
            else rep.max_std
        rec = IterationRecord(k, rep.ess, float(np.max(self.std)), self.error, particle_std,
                              rep.stages, rep.failed, rep.observed, rep.rejected, note,
                              self.mean.copy(), self.std_reported.copy(),
                              None if st.truth is None else np.asarray(st.truth).copy())
        self.records.append(rec)
        return rec

    def transmission(self) -> tuple[float, float] | None:
        """The estimated transmission and the std of its log: the point fit's when it
        estimated it, else the particles' (None when not estimated)."""
        if not self.pf.estimates_transmission:
            return None
        t = self.point_fit.transmission() if self.point_fit is not None else None
        if t is not None and np.isfinite(t[1]):
            return t
        mu, sd = self.pf.transmission()
        return float(np.exp(mu)), sd

    def _final_fixed_fit(self) -> Refined:
        """The last step's fit with the hand as described: the estimate's own, or the
        one run for the check when the particles were too wide for it."""
        return self.fixed_fit if self.fixed_fit is not None else self._diagnostic_fit()

    def _fits_record(self) -> dict[str, dict[str, Any]]:
        """EstimateResult.fits: the particles' std and the last step's fits."""
        out: dict[str, dict[str, Any]] = {"particles": {"std": self.pf.std()}}
        fixed = self._final_fixed_fit()
        for key, f in (("hand_as_described", fixed), ("hand_fitted", self.model_fit)):
            if f is not None and f.ok and np.all(np.isfinite(f.std)):
                out[key] = {"std": f.std, "cost_per_residual": float(f.cost_per_residual)}
        return out

    def result(self) -> EstimateResult:
        """The estimate after the last step. An estimate that has not converged and that
        no whole-history fit explains (``estimation.prior_when_unexplained``) reports
        the prior's mean and spread (point "prior"): the data contradict the model, so
        its posterior is not knowledge, and a note says so."""
        pf = self.pf
        fixed = self._final_fixed_fit()
        mean, error = self.mean, self.error
        point = "model" if (self.refined and self.std_model is not None) else "plain"
        notes = list(self.notes)
        if self.cfg.prior_when_unexplained and self.status == "not_converged" and \
                not any(map(self._fits, self._step_fits(fixed))):
            mean, point = self.prior_mean.copy(), "prior"
            if self.truth is not None:
                error = float(np.max(np.abs(mean - self.truth)))
            notes.append("not converged, and no whole-history fit explains the "
                         "observations: the prior's mean and spread are reported")
        g = self.transmission()
        return EstimateResult(
            hand=self.hand if g is None else self.hand.replace(transmission=g[0]),
            transmission=g, converged=self.converged,
            model_error=pf.model.model_error() if self.settings.model_error_learn else None,
            iterations=len(self.records),
            status=self.status, status_reason=self.mismatch_reason() if self.settled else "",
            fit_cost=self._fit_cost(),
            mean=mean, std=self._reported_std(fixed),
            std_filter=self.std.copy(),
            max_abs_error_rad=error,
            elapsed_s=time.perf_counter() - self.t0, per_iteration=self.records,
            particles=pf.particles, weights=pf.weights, settings=self.settings,
            refined=self.refined, crlb_std=None if self.bound is None else self.bound.std,
            truth=self.truth, notes=notes, steps_used=len(self.records),
            anchor_pose=None if pf.anchor is None else pf.anchor.pose,
            std_with_model=self.std_model if self.refined else None,
            point=point,
            u_end=self.u_end,
            refinement=self.refinement, model_refinement=self.model_refinement,
            fits=self._fits_record())


def estimate(hand: HandModel, data: RunData, settings: FilterSettings,
             rng: np.random.Generator, *,
             estimation: EstimationSettings = EstimationSettings(),
             stop_at_convergence: bool = True,
             on_iteration: Callable[[IterationRecord], None] | None = None,
             bound: Any = True) -> EstimateResult:
    """Algorithm 2 over the steps of ``data`` until convergence (or the data runs out);
    see :class:`Estimation`."""
    est = Estimation(hand, settings, rng, data.initial, data.u0, truth0=data.truth0,
                     estimation=estimation, bound=bound, camera_in_hand=data.camera_in_hand)
    est.notes.extend(data.notes)          # what reading the log assumed
    for st in data.steps:
        rec = est.step(st)
        if on_iteration is not None:
            on_iteration(rec)
        if est.settled and stop_at_convergence:
            break
    return est.result()


# --------------------------------------------------------------------------- files


def save_estimate(path: str | Path, result: EstimateResult, n_keep: int = 1000) -> None:
    """Write the estimate (joint angles, std, particles by weight, settings) as .npz."""

    n = min(n_keep, len(result.particles))
    idx = resampling.systematic(result.weights, np.random.default_rng(0), n)
    meta = {
        "format": ESTIMATE_FORMAT, "hand": result.hand.name,
        "joint_names": result.hand.joint_names, "converged": result.converged,
        "iterations": result.iterations, "refined": result.refined,
        "settings": {k: (asdict(v) if hasattr(v, "__dataclass_fields__") else v)
                     for k, v in result.settings.__dict__.items()},
        "source": result.source, "steps_used": result.steps_used,
        "converge_std": result.settings.converge_std, "max_std": float(np.max(result.std)),
        "finger_motors": list(result.hand.finger_motor),
        "u_end_rad": None if result.u_end is None else [float(v) for v in result.u_end],
        "transmission": None if result.transmission is None else
        [float(v) for v in result.transmission],
    }
    path = Path(path)
    with atomic_output(path) as tmp, tmp.open("wb") as fh:  # whole or not at all
        np.savez(fh, mean=result.mean, std=result.std, particles=result.particles[idx],
                 anchor_pose=result.anchor_pose if result.anchor_pose is not None
                 else np.eye(4), meta=np.array(json.dumps(meta)))


@dataclass
class SavedEstimate:
    hand_name: str
    joint_names: list[str]
    mean: Array
    std: Array
    particles: Array
    meta: dict[str, Any]

    def hand_for(self, hand: HandModel) -> HandModel:
        """``hand`` with the tendon take-up the estimate found (unchanged when it did
        not estimate one, or the file predates it)."""
        t = self.meta.get("transmission")
        return hand if t is None else hand.replace(transmission=float(t[0]))

    @property
    def u_end(self) -> Array | None:
        """(F,) finger-motor positions at the end of the estimate, rad (None: a file
        written before they were stored)."""
        u = self.meta.get("u_end_rad")
        return None if u is None else np.asarray(u, dtype=float)


def load_estimate(path: str | Path, hand: HandModel | None = None) -> SavedEstimate:
    """Read a file written by :func:`save_estimate`; checks it matches ``hand``."""
    p = Path(path)
    check_regular_file(p, InputError)
    if not p.is_file():
        raise InputError(f"{p}: no such estimate file" if not p.exists() else
                         f"{p}: expected an estimate file, found a directory")
    try:
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            out = SavedEstimate(meta["hand"], list(meta["joint_names"]), z["mean"].copy(),
                                z["std"].copy(), z["particles"].copy(), meta)
    except Exception as exc:  # not npz, missing keys, bad JSON
        raise InputError(f"{p}: not a handcli estimate file (written by estimate -o): "
                         f"{type(exc).__name__}") from None
    if meta.get("format") != ESTIMATE_FORMAT:
        raise InputError(f"{p}: expected format {ESTIMATE_FORMAT}, found "
                         f"{meta.get('format')!r}")
    if hand is not None and (out.joint_names != hand.joint_names):
        raise InputError(f"{p}: the estimate is for hand {out.hand_name!r} "
                         f"(joints {out.joint_names}), not {hand.name!r}")
    if not np.all(np.isfinite(out.particles)) or out.particles.ndim != 2:
        raise InputError(f"{p}: the particles are not a finite (M, d_c) array")
    return out
