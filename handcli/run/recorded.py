"""Recorded data: validating the paper's model on a log and fitting the hand and the
camera from the motion in logs (docs/recorded-data.md).

- :func:`motion_data_from_log`: a log's observations as the motion fit sees them (one
  pose per motor reading for a continuous recording, the settled frames averaged for
  a twiddle log).
- :func:`predict_log` (``handcli predict``): fit the initial configuration (and the
  camera, unless known) on the first part of a log, predict the object's pose over
  the rest from the motor moves alone, and compare with two baselines fitted on the
  same part: the object stays still, and an affine map from motor change to pose change.
- :func:`calibrate_from_logs` (``handcli calibrate hand --from-log``): fit the hand's
  uncertain parameters (and each log's camera) from the motion, report each value
  with its std and what the data could not identify, and the new description's YAML.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from handcli.description import parse_hand
from handcli.errors import InputError, LogFormatError
from handcli.estimation.motion_fit import (
    MotionData,
    MotionFit,
    apply_parameters,
    fit_motion,
    hand_parameters,
    initial_guess,
    is_planar,
)
from handcli.estimation.refine import FIT_GATE
from handcli.estimation.session import finger_motor_index
from handcli.files import atomic_output, plot_format
from handcli.logs.csv_import import METADATA_RECORDING
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.se3 import (
    average_poses,
    inv,
    make_pose,
    matrix_from_rotvec,
    pose_error,
    rotvec_from_matrix,
)

Array = NDArray[np.float64]


PLANAR_NOTE = ("this hand's fingers flex about parallel axes: motion does not identify "
               "the camera along that axis and hardly its rotation about it (the std "
               "understates this); give the camera from 'calibrate extrinsics' "
               "(--extrinsics) when it matters")


def is_continuous(log: Any) -> bool:
    """Whether the log is an imported continuous recording (no settle events)."""
    return log.metadata.get(METADATA_RECORDING, {}).get("continuous") == "true"


def motion_data_from_log(log: Any, hand: HandModel, frames: str = "auto") -> MotionData:
    """The log's observations for :mod:`handcli.estimation.motion_fit`.

    Args:
        frames: "first" (the pose at the step's start: a continuous recording, where
            it is sampled with the motor reading), "all" (the step's frames after its
            settled event, averaged on SE(3)), or "auto" (first for a continuous log).
    Steps without a pose are merged into the next (the motor positions are absolute).
    """
    if frames == "auto":
        frames = "first" if is_continuous(log) else "all"
    if frames not in ("first", "all"):
        raise InputError(f"frames: expected auto, first or all, found {frames!r}")
    cols = finger_motor_index(hand, list(log.motor_names))
    steps = log.steps()
    if not steps:
        raise LogFormatError(f"{log.path}: the log has no steps (no motor commands)")
    first = log.initial()
    u, z, k, t = [], [], [], []

    def add(step: Any, motors: Any) -> None:
        if motors is None or len(step.frames_t) == 0:
            return
        if frames == "first":
            z.append(step.frames_in_camera[0])
            k.append(1.0)
        else:
            z.append(average_poses(step.frames_in_camera))
            k.append(float(len(step.frames_t)))
        u.append(np.asarray(motors, dtype=float)[cols])
        t.append(int(step.frames_t[0]))

    add(first, first.u if first.u is not None else steps[0].u)
    if not u:
        raise LogFormatError(f"{log.path}: no object pose and motor reading before the "
                             "first step")
    for st in steps:
        add(st, st.motor_position if st.motor_position is not None else st.u)
    if len(u) < 3:
        raise LogFormatError(f"{log.path}: only {len(u)} observations with a pose; "
                             "expected at least 3")
    return MotionData(np.array(u), np.array(z), np.array(k), np.array(t, dtype=np.int64))


# --------------------------------------------------------------------------- errors


def _summary(ep: Array, er: Array) -> dict[str, float]:
    return {"rms_position_mm": float(np.sqrt(np.mean(ep**2)) * 1e3),
            "max_position_mm": float(np.max(ep) * 1e3),
            "rms_rotation_deg": float(np.degrees(np.sqrt(np.mean(er**2)))),
            "max_rotation_deg": float(np.degrees(np.max(er)))}


@dataclass
class LinearMap:
    """Pose change = A [u - u_ref; 1] (an affine map, (F+1, 6)) from the pose z_ref:
    [p - p_ref (m, fixed frame), log(R_ref^T R) (rad)]."""

    A: Array
    u_ref: Array
    z_ref: Array

    @classmethod
    def fit(cls, data: MotionData) -> LinearMap:
        z0 = data.z[0]
        y = np.concatenate([data.z[:, :3, 3] - z0[:3, 3],
                            rotvec_from_matrix(z0[:3, :3].T[None] @ data.z[:, :3, :3])], 1)
        x = np.concatenate([data.u - data.u[0], np.ones((len(data), 1))], axis=1)
        A = np.linalg.lstsq(x, y, rcond=None)[0]
        return cls(A, data.u[0].copy(), z0.copy())

    def predict(self, u: Array) -> Array:
        x = np.concatenate([u - self.u_ref, np.ones((len(u), 1))], axis=1)
        y = x @ self.A
        R = self.z_ref[:3, :3][None] @ matrix_from_rotvec(y[:, 3:])
        return make_pose(R, self.z_ref[:3, 3] + y[:, :3])


@dataclass
class Prediction:
    """What ``handcli predict`` reports."""

    hand: str
    observations: int
    fit_observations: int
    split_index: int
    camera_fitted: bool
    camera_in_hand: Array
    fit_cost_per_residual: float
    model: dict[str, float]
    still: dict[str, float]
    linear: dict[str, float]
    gamma_failures: int
    first_failure: int | None
    verdict: list[str]
    t_s: Array = field(repr=False)
    errors: dict[str, tuple[Array, Array]] = field(repr=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "hand": self.hand, "observations": self.observations,
            "fit_observations": self.fit_observations, "split_index": self.split_index,
            "camera_fitted": self.camera_fitted,
            "camera_in_hand": self.camera_in_hand.tolist(),
            "fit_cost_per_residual": self.fit_cost_per_residual,
            "model": self.model, "still": self.still, "linear": self.linear,
            "gamma_failures": self.gamma_failures, "first_failure": self.first_failure,
            "model_beats_linear_position": self.beats("linear", "position"),
            "model_beats_linear_rotation": self.beats("linear", "rotation"),
            "model_beats_still_position": self.beats("still", "position"),
            "model_beats_still_rotation": self.beats("still", "rotation"),
            "verdict": self.verdict,
        }

    def beats(self, baseline: str, what: str) -> bool:
        """Whether the model's RMS error is below the baseline's ("still" or "linear")
        in ``what`` ("position" or "rotation"), the comparison of :attr:`verdict`."""
        base = {"still": self.still, "linear": self.linear}[baseline]
        return _beats(self.model, base, what)


RMS_KEY = {"position": "rms_position_mm", "rotation": "rms_rotation_deg"}
"""The summary key each verdict compares (RMS error, mm / deg)."""


def _beats(model: dict[str, float], baseline: dict[str, float], what: str) -> bool:
    """The model's RMS error in ``what`` below the baseline's (a tie loses)."""
    return model[RMS_KEY[what]] < baseline[RMS_KEY[what]]


def predict_poses(hand: HandModel, c: Array, u: Array, psi: Array, camera_in_hand: Array
                  ) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Predicted object poses in the fixed frame (K, 4, 4) from c (2F,) at u[0] along the
    motor positions u (K, F) by Gamma; the configurations (K, 2F) and which steps
    failed (K,) (a failed step keeps the previous configuration)."""
    cs = [np.asarray(c, float)]
    failed = [False]
    cur = cs[0][None]
    for d in np.diff(u, axis=0):
        nxt, f = gamma(hand, cur, d)
        failed.append(bool(f[0]))
        cur = nxt
        cs.append(cur[0])
    C = np.array(cs)
    G = grasp_frames_of(hand, C)
    return inv(camera_in_hand)[None] @ G @ psi[None], C, np.array(failed)


GUESS_OBS = 60
"""At most this many observations of a recording go into its start's
:func:`~handcli.estimation.motion_fit.initial_guess`."""


def fit_start(hand: HandModel, data: MotionData, camera_in_hand: Array | None,
              rng: np.random.Generator, max_obs: int, sigma_p: float, sigma_r: float,
              prior_u: bool = True, guess: tuple[Array, Array, Array] | None = None
              ) -> MotionFit:
    """The fixed-hand fit of c0, psi (and the camera when it is None) on ``data``,
    from ``guess`` (c0, psi, camera) or else from the
    :func:`~handcli.estimation.motion_fit.initial_guess` on at most :data:`GUESS_OBS`
    of its observations (what :func:`start_guess` returns)."""
    thin = data.thinned(max_obs)
    c0, psi, X = guess if guess is not None else start_guess(
        hand, data, camera_in_hand, rng, max_obs, sigma_p, sigma_r)
    return fit_motion(hand, thin, c0, psi, X, sigma_p=sigma_p, sigma_r=sigma_r,
                      fit_camera=camera_in_hand is None, prior_u=prior_u)


def start_guess(hand: HandModel, data: MotionData, camera_in_hand: Array | None,
                rng: np.random.Generator, max_obs: int, sigma_p: float, sigma_r: float
                ) -> tuple[Array, Array, Array]:
    """(c0 (2F,), psi (4, 4), camera (4, 4)): :func:`fit_start`'s initial guess."""
    return initial_guess(hand, data.thinned(min(max_obs, GUESS_OBS)),
                         camera_in_hand=camera_in_hand, rng=rng, sigma_p=sigma_p,
                         sigma_r=sigma_r)


def predict_log(log: Any, hand: HandModel, *, split: float = 0.5,
                camera_in_hand: Array | None = None, fit_camera: bool | None = None,
                sigma_p: float = 0.0005, sigma_r: float = 0.01, max_fit_obs: int = 150,
                rng: np.random.Generator | None = None) -> Prediction:
    """Model validation on a log; see the module docstring.

    Args:
        split: the fraction of the observations the fits use (the first part).
        camera_in_hand: a known camera pose in the hand frame (4, 4); None takes the
            log's, or fits it when the log has none (``fit_camera=True`` fits it anyway).
    """
    if not 0.05 <= split <= 0.95:
        raise InputError(f"--split: expected a fraction in [0.05, 0.95], found {split}")
    rng = rng if rng is not None else np.random.default_rng(0)
    data = motion_data_from_log(log, hand)
    if camera_in_hand is None and not fit_camera and log.camera_in_hand is not None:
        camera_in_hand = np.asarray(log.camera_in_hand, float)
    if fit_camera:
        camera_in_hand = None
    n_fit = max(3, round(split * len(data)))
    if len(data) - n_fit < 2:
        raise InputError(f"{log.path}: {len(data)} observations leave none to predict "
                         f"after the first {n_fit}")
    train = data.part(0, n_fit)
    fit = fit_start(hand, train, camera_in_hand, rng, max_fit_obs, sigma_p, sigma_r)
    X = fit.camera_in_hand
    # the model: c at the last training observation, chained over the rest
    _, C, _ = predict_poses(hand, fit.c0, train.u, fit.psi, X)
    test = data.part(n_fit - 1, len(data))
    pred, _, failed = predict_poses(hand, C[-1], test.u, fit.psi, X)
    obs = test.z[1:]
    em = pose_error(pred[1:], obs)       # position m, rotation rad (K,)
    es = pose_error(np.repeat(train.z[-1][None], len(obs), 0), obs)
    lin = LinearMap.fit(train)
    el = pose_error(lin.predict(test.u[1:]), obs)
    model, still, linear = _summary(*em), _summary(*es), _summary(*el)
    verdict = []
    for what, key in RMS_KEY.items():
        unit = "mm" if what == "position" else "deg"
        if not _beats(model, linear, what):
            verdict.append(f"the model LOSES to the linear map in {what}: RMS "
                           f"{model[key]:.3g} {unit} against {linear[key]:.3g} {unit}")
        else:
            verdict.append(f"the model beats the linear map in {what} by "
                           f"{linear[key] / max(model[key], 1e-12):.2g}x "
                           f"({model[key]:.3g} against {linear[key]:.3g} {unit})")
        if not _beats(model, still, what):
            verdict.append(f"the model LOSES to the object staying still in {what}: RMS "
                           f"{model[key]:.3g} {unit} against {still[key]:.3g} {unit}")
    if camera_in_hand is None and is_planar(hand):
        verdict.append(PLANAR_NOTE)
    nf = int(failed[1:].sum())
    first_fail = int(np.argmax(failed[1:])) + 1 if nf else None
    if nf:
        verdict.append(f"Gamma failed on {nf} of {len(failed) - 1} predicted steps (first: "
                       f"step {first_fail} after the split): joint limits or a singular "
                       "grasp, the description does not follow this hand there")
    t = (test.t_ns[1:] - data.t_ns[0]) * 1e-9
    return Prediction(hand.name, len(data), n_fit, n_fit - 1, camera_in_hand is None, X,
                      fit.cost_per_residual, model, still, linear, nf, first_fail, verdict,
                      t, {"model": em, "still": es, "linear": el})


BASELINE_LABELS = {"model": "model (Gamma from the motor moves)",
                   "still": "object stays still", "linear": "linear map (motor to pose)"}
"""The legend entry of each error series of :attr:`Prediction.errors`."""


def _verdict_phrase(p: Prediction, what: str) -> str:
    """'beats both baselines', 'LOSES to the linear map', ... in ``what``."""
    lost = [name for name in ("still", "linear") if not p.beats(name, what)]
    if not lost:
        return "beats both baselines"
    if len(lost) == 2:
        return "LOSES to both baselines"
    return ("LOSES to the object staying still" if lost == ["still"]
            else "LOSES to the linear map")


def prediction_title(p: Prediction) -> str:
    """The verdict of ``predict`` in one line: ``model_o: the model beats both baselines
    in position and rotation`` (or where it loses), as its table and JSON say."""
    pos, rot = _verdict_phrase(p, "position"), _verdict_phrase(p, "rotation")
    said = (f"{pos} in position and rotation" if pos == rot
            else f"{pos} in position, {rot} in rotation")
    return f"{p.hand}: the model {said}"


def prediction_figure(p: Prediction):  # -> matplotlib.figure.Figure
    """Position (mm) and rotation (deg) errors of the model and both baselines over the
    predicted part of the log (s from its start): the verdict as the figure's title,
    each panel's RMS errors as its title, one legend, plain ticks from zero."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for name, (ep, er) in p.errors.items():
        ax[0].plot(p.t_s, ep * 1e3, label=BASELINE_LABELS.get(name, name), lw=0.8)
        ax[1].plot(p.t_s, np.degrees(er), label=BASELINE_LABELS.get(name, name), lw=0.8)
    for a, what, unit in ((ax[0], "position", "mm"), (ax[1], "rotation", "deg")):
        key = RMS_KEY[what]
        a.set_ylabel(f"{what} error, {unit}")
        a.set_title(f"{what}: RMS model {p.model[key]:.3g}, still {p.still[key]:.3g}, "
                    f"linear map {p.linear[key]:.3g} {unit}", fontsize=9)
        a.set_ylim(bottom=0.0)
        a.yaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 5, 10]))
        a.grid(alpha=0.3)
    span = float(p.t_s[-1] - p.t_s[0]) if len(p.t_s) else 0.0
    ax[1].xaxis.set_major_locator(MaxNLocator(nbins=8, steps=[1, 2, 5, 10],
                                              integer=span >= 4.0))
    for a in ax:
        for axis in (a.xaxis, a.yaxis):
            fmt = ScalarFormatter(useOffset=False)
            fmt.set_scientific(False)
            axis.set_major_formatter(fmt)
    ax[1].set_xlabel("time from the log's start, s")
    ax[0].legend(fontsize=8)
    fig.suptitle(prediction_title(p), fontsize=10)
    fig.tight_layout()
    return fig


def plot_prediction(p: Prediction, path: str) -> None:
    """:func:`prediction_figure` written to ``path`` (PNG, or the suffix's format)."""
    import matplotlib.pyplot as plt

    fig = prediction_figure(p)
    try:
        with atomic_output(path) as tmp:  # whole or not at all
            fig.savefig(tmp, dpi=110, format=plot_format(path))
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------- calibrate


@dataclass
class HandFit:
    """What ``calibrate hand --from-log`` reports."""

    fit: MotionFit
    described: HandModel
    hand_yaml: str
    parameters: list[dict[str, Any]]
    cameras: list[dict[str, Any]]
    unidentified: list[str]
    notes: list[str]

    def verdict(self) -> str:
        """Why the fit is not a calibration ("" when it is): its cost per whitened
        residual is above :data:`~handcli.estimation.refine.FIT_GATE` (the model does not
        describe the recordings), or the recordings identify none of the hand's
        parameters (the priors hold every one)."""
        if not self.fit.cost_per_residual <= FIT_GATE:
            return (f"the fit costs {self.fit.cost_per_residual:.3g} per whitened residual, "
                    f"above {FIT_GATE:g}: the paper's model does not describe these "
                    "recordings, so the written values are not a calibration")
        hand_params = [p for p in self.parameters if not p["name"].startswith("camera_")]
        if hand_params and not any(p["identified"] for p in hand_params):
            return ("the recordings identify none of the hand's parameters: the written "
                    "description is the priors'")
        return ""

    def to_json(self) -> dict[str, Any]:
        return {"hand": self.described.name, "parameters": self.parameters,
                "cameras": self.cameras, "unidentified": self.unidentified,
                "fit_cost_per_residual": self.fit.cost_per_residual,
                "iterations": self.fit.iterations, "notes": self.notes,
                "verdict": self.verdict()}


def _value_of(hand: HandModel, name: str, theta: float) -> tuple[float, float, str]:
    """(described value, fitted value, unit) of a parameter at offset theta."""
    fingers = list(hand.finger_names)
    if name.endswith("_lean"):
        i = fingers.index(name[: -len("_lean")])
        lean0 = _lean(hand, i)
        return lean0, lean0 + theta, "rad"
    if name.endswith("_motor_zero"):
        return 0.0, theta, "rad"
    if "_contact_" in name:
        f, _, which = name.rpartition("_contact_")
        i = fingers.index(f)
        v = float(hand.contact_st[i, 0 if which == "along" else 1])
        return v, v + theta, "m"
    base = {"log_link_proximal": hand.link_proximal, "log_r_m": hand.r_m,
            "log_r_p": hand.r_p, "log_k_d": hand.k_d}[name]
    return float(base), float(base * math.exp(theta)), "m" if "link" in name or "log_r" \
        in name else "N m/rad"


def _lean(hand: HandModel, i: int) -> float:
    """Finger i's rest lean outward (rad): the angle from the palm normal (hand z) to
    its straight direction, positive away from the closing side."""
    z = np.array([0.0, 0.0, 1.0])
    return float(math.atan2(hand.inward[i] @ z, hand.up[i] @ z))


def hand_yaml_with(hand: HandModel, names: list[str], theta: Array, header: str) -> str:
    """The description's YAML (its parsed mapping) with the fitted offsets applied:
    pulleys, springs, proximal link, every finger's extension and contact."""
    d = yaml.safe_load(yaml.safe_dump(hand.raw, sort_keys=False))
    v = dict(zip(names, np.asarray(theta, float).tolist(), strict=True))
    d["pulleys"]["motor"] = float(d["pulleys"]["motor"]) * math.exp(v.get("log_r_m", 0.0))
    d["pulleys"]["proximal"] = float(d["pulleys"]["proximal"]) * \
        math.exp(v.get("log_r_p", 0.0))
    d["springs"]["distal"] = float(d["springs"]["distal"]) * math.exp(v.get("log_k_d", 0.0))
    d["links"]["proximal"] = float(d["links"]["proximal"]) * \
        math.exp(v.get("log_link_proximal", 0.0))
    for f in d["fingers"]:
        name = f["name"]
        ext = np.asarray(f.get("extension", [0.0, 0.0, 1.0]), float)
        ext = ext / np.linalg.norm(ext)
        ax = np.asarray(f["flexion_axis"], float)
        ax = ax / np.linalg.norm(ax)
        inward = np.cross(ax, ext)
        dl = v.get(f"{name}_lean", 0.0)
        new = math.cos(dl) * ext - math.sin(dl) * inward
        f["extension"] = [round(float(x), 6) for x in new]
        c = [float(x) for x in f["contact"]]
        f["contact"] = [round(c[0] + v.get(f"{name}_contact_along", 0.0), 6),
                        round(c[1] + v.get(f"{name}_contact_inward", 0.0), 6)]
    for k in ("pulleys", "springs", "links"):
        d[k] = {kk: round(float(vv), 7) for kk, vv in d[k].items()}
    body = yaml.safe_dump(d, sort_keys=False, default_flow_style=None)
    return header + body


def _duration(seconds: float) -> str:
    """A duration for a progress line: "20 s", "3 minutes"."""
    if seconds < 90:
        return f"{max(5, 5 * round(seconds / 5)):.0f} s"
    return f"{round(seconds / 60):.0f} minutes"


LEAN_SEARCH: tuple[float, ...] = tuple(round(0.15 * k, 2) for k in range(-4, 7) if k)
"""Offsets of the rest lean (rad, every finger alike; + outward) from which
``calibrate hand --from-log`` also starts when the description's own start does not
explain the recordings: a lab's description can be off by more than the fit's prior
(0.3 rad) allows it to travel from the description (a T42 whose open aperture implies
a lean of 1.1 rad against the description's 0.4)."""


def _stage_one(hand: HandModel, datas: list[MotionData], known: list[Array | None],
               rng: np.random.Generator, max_obs: int, sigma_p: float, sigma_r: float,
               search_lean: bool, progress: Callable[[str], None] | None = None
               ) -> tuple[list[MotionFit], float, str]:
    """Each recording's fixed-hand start (:func:`fit_start`) with the hand as described;
    when that fails (Gamma cannot follow the recorded moves) or costs more than
    :data:`FIT_GATE` per whitened residual, and ``search_lean``, also with every finger's
    rest lean offset by each of :data:`LEAN_SEARCH`: the starts with the lowest whole
    cost, the lean prior's (0.3 rad) included. Returns (starts, the lean offset they are
    on (0: the description), why the description's start was not kept ("" when it
    was)); ``progress`` is told when the search starts."""
    F = hand.n_fingers
    names = [f"{f}_lean" for f in hand.finger_names]
    lean_std = float(dict(zip(*hand_parameters(hand), strict=True))[names[0]])

    guesses: dict[float, list[tuple[Array, Array, Array]]] = {}

    def starts_of(dl: float, n_obs: int = max_obs) -> tuple[list[MotionFit], float, float]:
        """The starts with every finger's lean offset by dl; the initial guesses (on
        the same :data:`GUESS_OBS` observations whatever ``n_obs``) are made once per
        offset, so the search's serve the chosen offset's full starts."""
        h = apply_parameters(hand, names, np.full(F, dl)) if dl else hand
        if dl not in guesses:
            guesses[dl] = [start_guess(h, dt, X, rng, max_obs, sigma_p, sigma_r)
                           for dt, X in zip(datas, known, strict=True)]
        out = [fit_start(h, dt, X, rng, n_obs, sigma_p, sigma_r, guess=g)
               for dt, X, g in zip(datas, known, guesses[dl], strict=True)]
        cost = float(sum(s.cost for s in out))
        return out, cost, cost / max(sum(s.n_residuals for s in out), 1)

    t0 = time.perf_counter()
    try:
        starts, cost, per = starts_of(0.0)
    except InputError as exc:
        if not search_lean:
            raise
        starts, cost, first = [], math.inf, exc
        why = "the motion model could not follow the recorded moves"
    else:
        if per <= FIT_GATE or not search_lean:
            return starts, 0.0, ""
        why = f"the fixed-hand fit cost {per:.3g} per whitened residual"
    # the search on at most GUESS_OBS observations per recording (its fits' costs
    # scaled to the full count), the chosen offset's starts on all of them; each offset
    # costs about what the described lean's starts did (its guesses and fits)
    if progress is not None:
        expect = (time.perf_counter() - t0) * (len(LEAN_SEARCH) + 1)
        progress(f"with the described rest lean {why}: starting also from "
                 f"{len(LEAN_SEARCH)} other leans ({LEAN_SEARCH[0]:+.2f} to "
                 f"{LEAN_SEARCH[-1]:+.2f} rad), about {_duration(expect)}")
    n_search = min(max_obs, GUESS_OBS)
    scale = sum(len(dt.thinned(max_obs)) for dt in datas) / \
        sum(len(dt.thinned(n_search)) for dt in datas)
    ranked = []
    for dl in LEAN_SEARCH:
        try:
            _, c, _ = starts_of(dl, n_search)
        except InputError:
            continue
        total = c * scale + F * (dl / lean_std) ** 2
        if total < cost:
            ranked.append((total, dl))
    for _, dl in sorted(ranked):      # the cheapest whose starts hold on every observation
        try:
            return starts_of(dl)[0], dl, why
        except InputError:
            continue
    if not starts:
        raise first
    return starts, 0.0, ""


def calibrate_from_logs(logs: list[Any], hand: HandModel, *, parameters: str = "all",
                        prior_scale: float = 1.0, sigma_p: float = 0.0005,
                        sigma_r: float = 0.01, max_obs: int = 120, fit_camera: bool = True,
                        rng: np.random.Generator | None = None, source: str = "",
                        progress: Callable[[str], None] | None = None) -> HandFit:
    """Fit the hand's parameters (shared) and each log's start, object and camera.

    Stage 1 fits each log alone with the hand as described (start: :func:`initial_guess`),
    or, when that does not explain them, with the rest lean of :data:`LEAN_SEARCH` whose
    starts cost least (:func:`_stage_one`; ``progress`` is told when that search starts);
    stage 2 fits all of them together with the parameters of ``parameters``
    ("all" or "model", see :func:`~handcli.estimation.motion_fit.hand_parameters`).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    datas = [motion_data_from_log(lg, hand).thinned(max_obs) for lg in logs]
    known = [None if fit_camera or lg.camera_in_hand is None else
             np.asarray(lg.camera_in_hand, float) for lg in logs]
    starts, lean, why = _stage_one(hand, datas, known, rng, max_obs, sigma_p, sigma_r,
                                   search_lean=parameters == "all", progress=progress)
    fit_cam = fit_camera or any(lg.camera_in_hand is None for lg in logs)
    fit = fit_motion(hand, datas, np.array([s.c0 for s in starts]),
                     np.array([s.psi for s in starts]),
                     np.array([s.camera_in_hand for s in starts]), sigma_p=sigma_p,
                     sigma_r=sigma_r, parameters=parameters, fit_camera=fit_cam,
                     prior_scale=prior_scale,
                     theta0={f"{f}_lean": lean for f in hand.finger_names} if lean else None)
    unid = fit.unidentified()
    params = []
    for nm, th, sd, ps in zip(fit.names, fit.theta, fit.theta_std, fit.prior_std,
                              strict=True):
        v0, v1, unit = _value_of(hand, nm, float(th))
        params.append({"name": nm, "described": v0, "fitted": v1, "offset": float(th),
                       "std": float(sd), "prior_std": float(ps), "unit": unit,
                       "identified": nm not in unid})
    cams = []
    for X, sd in zip(fit.cameras, fit.camera_stds, strict=True):
        cams.append({"camera_in_hand": X.tolist(), "position_std_mm": (sd[:3] * 1e3).tolist(),
                     "rotation_std_deg": np.degrees(sd[3:]).tolist()})
    notes = []
    if lean:
        notes.append(f"with the described rest lean {why}; the fit started from every "
                     f"finger leaned {lean:+.2f} rad further out, the best of the offsets "
                     f"{LEAN_SEARCH[0]:+.2f} to {LEAN_SEARCH[-1]:+.2f} rad tried")
    if fit.cost_per_residual > 3.0:
        notes.append(f"the fit costs {fit.cost_per_residual:.3g} per whitened residual: the "
                     "poses scatter more than the noise model says or the model does not "
                     "describe the motion (std scaled up accordingly)")
    if fit_cam and is_planar(hand):
        notes.append(PLANAR_NOTE)
    zero = fit.motor_zero
    header = (f"# fitted by handcli calibrate hand --from-log from {source or 'logs'}\n"
              f"# cost per residual {fit.cost_per_residual:.3g}; not identified by the data "
              f"(held by the priors): {', '.join(unid) or 'none'}\n"
              f"# motor zeros (not part of a hand description; the recording's zero plus): "
              + ", ".join(f"{f} {z:+.4f} rad" for f, z in zip(hand.finger_names, zero,
                                                               strict=True)) + "\n")
    for i, X in enumerate(fit.cameras):
        p = X[:3, 3]
        header += (f"# run {i}: camera_in_hand position [{p[0]:.5f}, {p[1]:.5f}, {p[2]:.5f}] "
                   f"m, rotation vector {np.round(rotvec_from_matrix(X[:3, :3]), 5).tolist()}\n")
    text = hand_yaml_with(hand, fit.names, fit.theta, header)
    parse_hand(text, source="the fitted description")   # what `hands check` runs
    return HandFit(fit, hand, text, params, cams, unid, notes)


def fitted_hand(hand: HandModel, fit: MotionFit) -> HandModel:
    """The description with the fit's parameters applied."""
    return apply_parameters(hand, fit.names, fit.theta)
