"""The hand-object state-space model that the SMC core (:mod:`handcli.smc`) drives.

Knows no resampling, tempering or gating policy: it draws the prior, propagates,
weighs, and keeps each particle's memory consistent when the core moves particles.

- State (a :data:`handcli.smc.model.State` bundle, M rows):
    c: (M, 2F) joint angles [th_p1, th_d1, ...], rad (the vector the kernels move);
    log_g: (M,) only when the settings' transmission prior is not a point: each
        particle's log transmission, the tendon's take-up per motor move as a
        fraction of r_m du (the vector is then [c, log_g], (M, 2F + 1));
    G: (M, 4, 4) grasp_in_hand at c (eq. 5);
    anchor_G: (M, 4, 4) grasp_in_hand of each particle's configuration at the anchor,
        the last step whose observation was used.
- Shared state: ``anchor``, the perceived POM pose at that step (an
  :class:`~handcli.estimation.likelihood.Observation`, Algorithm 2 step 6), and
  ``anchor_current``: whether the anchor is the latest step (then anchor_G = G).
- Prior C_0 ~ pi_0 (Sec. 3.3): the tendon prior (eq. 16) or the paper's box
  (:mod:`handcli.estimation.priors`).
- Transition: Gamma (eq. 7), deterministic, of the move scaled by each particle's
  transmission (the tendon taken up, eq. 18); the grasp frames of the result (eq. 5).
  The motion noise of eq. 10 is the core's jitter.
- Observation: the POM predicted from the anchor through each particle's grasp-frame
  motion since (eq. 8-9), weighted by eq. 11 in log space with separate position and
  orientation sigmas (:mod:`handcli.estimation.likelihood`). The first observation
  has no anchor to be predicted from: it becomes the anchor without weighting.
- The gate's model share: the hand model's own error on the POM's motion, relative
  to the observed motion since the anchor (``gate_kappa``, ``gate_kappa_r``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation.likelihood import (
    Observation,
    effective_sigmas,
    heavy_tailed,
    predict_log_likelihood,
    squared_residual,
)
from handcli.estimation.priors import box_prior, tendon_prior
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma
from handcli.model.pom import propagate_pom
from handcli.model.se3 import pose_error, rotvec_from_matrix
from handcli.smc.model import State

if TYPE_CHECKING:  # the filter module imports this one
    from handcli.estimation.filter import FilterSettings

Array = NDArray[np.float64]


KAPPA_PRIOR_MOVE = (0.005**2, 0.05**2)
"""The weight of the model-error prior (``model_error_p``, ``model_error_r``) when it is
learned: as much as steps of these squared moves, m^2 and rad^2 (5 mm, 0.05 rad)."""


class HandObjectModel:
    """The hand holding an object with a tag (the POM), as a state-space model.

    Args:
        hand: the hand description.
        settings: the estimator's settings (sigma_p, sigma_r, gate_kappa, gate_kappa_r,
            prior, tendon_slack and box are read here; replaceable between steps).
    """

    def __init__(self, hand: HandModel, settings: FilterSettings) -> None:
        self.hand = hand
        self.settings = settings
        self.anchor: Observation | None = None
        self.anchor_current = True
        # the transmission is a state (one column) when its prior is not a point
        self.n_gain = int(settings.transmission_min < settings.transmission_max)
        # the model-error term learned from the innovations (model_error_learn): sums of
        # the innovations' excess over spread and noise, and of the squared moves, per
        # position (m^2) and rotation (rad^2); the pending step's, until accepted
        self.innovations = (0.0, 0.0, 0.0, 0.0)
        self._pending: tuple[int, tuple[float, float, float, float]] | None = None

    def draw_transmission(self, n: int, rng: np.random.Generator) -> Array:
        """(n,) log transmissions from the log-uniform prior [transmission_min,
        transmission_max]; the empty (n, 0) column when it is a point."""
        s = self.settings
        if not self.n_gain:
            return np.zeros((n, 0))
        return rng.uniform(np.log(s.transmission_min), np.log(s.transmission_max), (n, 1))

    # ------------------------------------------------------------------ the prior
    def draw_prior(self, n: int, rng: np.random.Generator, motor_u: Array | None) -> Array:
        """C_0 ~ pi_0: (n, 2F) joint angles, rad (Sec. 3.3).

        Args:
            motor_u: (F,) absolute finger-motor positions from the calibrated zero,
                rad; needed by the tendon prior (eq. 16).
        """
        s = self.settings
        if s.prior == "tendon":
            if motor_u is None:
                raise InputError("the tendon prior needs absolute motor positions "
                                 "(a calibrated log); use --prior box")
            return tendon_prior(self.hand, n, rng, motor_u, s.tendon_slack, s.box,
                                stretch_max=s.tendon_stretch_max)
        return box_prior(self.hand, n, rng, s.box)

    def initial_state(self, x: Array, rng: np.random.Generator | None = None) -> State:
        """The state of vectors x (M, 2F) or (M, 2F + 1), anchored where they are; a
        configuration without a transmission draws one from the prior (``rng``), or
        takes the prior's geometric centre without one."""
        x = np.asarray(x, dtype=float)
        if self.n_gain and x.shape[1] == self.hand.d_c:
            s = self.settings
            g = self.draw_transmission(len(x), rng) if rng is not None else \
                np.full((len(x), 1), 0.5 * np.log(s.transmission_min * s.transmission_max))
            x = np.concatenate([x, g], axis=1)
        return self.restart(x)

    def observe_initial(self, state: State, obs: Observation) -> State:
        """The perceived POM before the first move (phi_bar_0) becomes the anchor, at the
        particles' present grasp frames."""
        self.anchor = obs
        self.anchor_current = True
        G = grasp_frames_of(self.hand, state["c"])
        return {**state, "anchor_G": G}

    # ------------------------------------------------------------------ moving particles
    def vector(self, state: State) -> Array:
        """(M, 2F) joint angles, or (M, 2F + 1) with the log transmission."""
        if self.n_gain:
            return np.concatenate([state["c"], state["log_g"][:, None]], axis=1)
        return state["c"]

    def _split(self, x: Array) -> tuple[Array, dict[str, Array]]:
        """A vector (n, 2F [+ 1]) as its configurations and its transmission entry."""
        d = self.hand.d_c
        if self.n_gain:
            return np.ascontiguousarray(x[:, :d]), {"log_g": x[:, d].copy()}
        return x, {}

    def with_vector(self, state: State, idx: NDArray[np.int64] | None, x: Array) -> State:
        """Configurations c (n, 2F) descended from ``state``'s rows ``idx``, each with its
        anchor grasp frame consistent with its configuration: its own grasp frame when
        the anchor is the latest step; otherwise the ancestor's anchor frame carried by
        the move's change of grasp frame, G(c) G(c_ancestor)^-1 anchor_G_ancestor.
        (G of the ancestor is evaluated from its c, not taken from the state's G, which
        after Gamma comes from its carried trigonometry; they agree to about 1e-15.)"""
        c, extra = self._split(x)
        G_moved = grasp_frames_of(self.hand, c)
        if self.anchor_current:
            anchor_G = G_moved
        else:
            old = state["c"] if idx is None else state["c"][idx]
            A = state["anchor_G"] if idx is None else state["anchor_G"][idx]
            anchor_G = G_moved @ np.linalg.inv(grasp_frames_of(self.hand, old)) @ A
        return {"c": c, "G": G_moved, "anchor_G": anchor_G, **extra}

    def restart(self, x: Array) -> State:
        """Vectors x (M, 2F [+ 1]) anchored where they are (re-inflation: the anchor's
        grasp frames are taken to be the present ones)."""
        c, extra = self._split(np.asarray(x, dtype=float))
        G = grasp_frames_of(self.hand, c)
        return {"c": c, "G": G, "anchor_G": G, **extra}

    # ------------------------------------------------------------------ transition
    def propagate(self, state: State, du: Array, rng: np.random.Generator,
                  guide: tuple[State, State, NDArray[np.int64]] | None = None
                  ) -> tuple[State, NDArray[np.bool_]]:
        """Gamma (eq. 7) for finger-motor move du (F,), rad, and the grasp frames of the
        result (eq. 5). Deterministic (rng unused). With ``guide`` (before, after,
        idx), Newton starts at each ancestor's solution shifted by its kernel move (the
        ancestors' proximal motion carried over): fewer Newton iterations."""
        c = state["c"]
        extra = {"log_g": state["log_g"]} if self.n_gain else {}
        if self.n_gain:       # each particle's tendon take-up of the move (eq. 18)
            du = np.exp(state["log_g"])[:, None] * np.asarray(du, dtype=float)[None]
        if guide is None:
            new, failed, cs = gamma(self.hand, c, du, with_cs=True)           # eq. 7
        else:
            before, after, idx = guide
            new, failed, cs = gamma(self.hand, c, du, with_cs=True,
                                    x_init=(after["c"][idx] + (c - before["c"][idx]))[:, 0::2])
        G = grasp_frames_of(self.hand, new, cs=cs)                            # eq. 5
        return {"c": new, "G": G, "anchor_G": state["anchor_G"], **extra}, failed

    # ------------------------------------------------------------------ observation
    def _sigmas(self, obs: Observation) -> tuple[float, float]:
        """The residual's std (position m, rotation rad): the tag noise of the
        observation and the anchor (eq. 11), and the model's own error on the POM's
        motion since the anchor, ``model_error_p`` per m moved and ``model_error_r``
        per rad turned, added in quadrature (0: the paper's noise-only likelihood)."""
        s = self.settings
        sp, sr = effective_sigmas(s.sigma_p, s.sigma_r, obs.frames, self.anchor.frames)
        kp, kr = self.model_error()
        if kp == 0 and kr == 0:
            return sp, sr
        moved_p, moved_r = self._moved(obs)
        return float(np.hypot(sp, kp * moved_p)), float(np.hypot(sr, kr * moved_r))

    def _moved(self, obs: Observation) -> tuple[float, float]:
        """How far the perceived POM moved since the anchor: m and rad."""
        dp, dr = pose_error(obs.pose, self.anchor.pose)
        return float(dp), float(dr)

    @property
    def learns_from_innovations(self) -> bool:
        """Whether the sampler should hand each used observation's innovation over
        (:meth:`innovation`): ``model_error_learn``."""
        return bool(self.settings.model_error_learn)

    def model_error(self) -> tuple[float, float]:
        """The model-error term's kappa (m per m moved, rad per rad turned): the
        settings' ``model_error_p``, ``model_error_r``, or with ``model_error_learn``
        those as a prior worth :data:`KAPPA_PRIOR_MOVE` of squared move, updated by the
        steps so far: kappa^2 = (kappa_0^2 M_0 + sum excess^2) / (M_0 + sum move^2)."""
        s = self.settings
        if not s.model_error_learn:
            return s.model_error_p, s.model_error_r
        ep, er, mp, mr = self.innovations
        m0p, m0r = KAPPA_PRIOR_MOVE
        return (float(np.sqrt((s.model_error_p**2 * m0p + ep) / (m0p + mp))),
                float(np.sqrt((s.model_error_r**2 * m0r + er) / (m0r + mr))))

    def innovation(self, prev: State, new: State, idx: NDArray[np.int64],
                   obs: Observation) -> None:
        """The innovation of ``obs`` before weighting, over the weighted subsample idx
        of the propagated particles: the squared distance of the observation from the
        predictions' mean beyond what their spread and the tag noise explain,
        |nu|^2 - tr Cov(pred) - 3 sigma^2, per position and rotation, clipped at 0 (the
        innovation-based estimate of a noise term: E[nu nu^T] = H P H^T + R). Kept as
        the pending step's, and added to the sums when ``obs`` is accepted."""
        if len(idx) < 2:
            return
        s = self.settings
        sp, sr = effective_sigmas(s.sigma_p, s.sigma_r, obs.frames, self.anchor.frames)
        dp, dr = self._prediction_errors(new, idx, obs)
        excess = []
        for d, sig in ((dp, sp), (dr, sr)):
            nu = d.mean(axis=0)
            spread = float(np.trace(np.cov(d.T)))
            excess.append(max(0.0, float(nu @ nu) - spread - 3.0 * sig**2))
        moved_p, moved_r = self._moved(obs)
        self._pending = (id(obs), (excess[0], excess[1], moved_p**2, moved_r**2))

    def log_likelihood(self, prev: State, new: State, obs: Observation) -> Array | None:
        """Eq. 9 then eq. 11: (M,) log-likelihoods of ``obs`` predicted from the anchor
        through each particle's grasp-frame motion since, with Student-t tails when
        ``likelihood_dof`` is finite (:func:`heavy_tailed`); None without an anchor."""
        if self.anchor is None:
            return None
        sp, sr = self._sigmas(obs)
        ll = predict_log_likelihood(new["anchor_G"], new["G"], self.anchor.pose,  # eq. 9, 11
                                    obs.pose, sp, sr)
        return heavy_tailed(ll, self.settings.likelihood_dof)

    def residual_chi2(self, ll: Array) -> Array:
        """The squared whitened residuals behind log-likelihoods ``ll`` of
        :meth:`log_likelihood` (the gate compares them with its chi^2)."""
        return squared_residual(ll, self.settings.likelihood_dof)

    def gate_share(self, obs: Observation) -> float:
        """The factor that turns the likelihood's squared residuals into the gate's: the
        noise's share of noise plus model error, sigma^2 / (sigma^2 + (kappa |move|)^2),
        the smaller of the translation's and the rotation's (1 for no motion)."""
        s = self.settings
        sp, sr = self._sigmas(obs)
        moved_p, moved_r = self._moved(obs)
        return min(sp**2 / (sp**2 + (s.gate_kappa * moved_p) ** 2),
                   sr**2 / (sr**2 + (s.gate_kappa_r * moved_r) ** 2))

    def gate_residuals(self, prev: State, new: State, idx: NDArray[np.int64],
                       obs: Observation) -> Array:
        """(n, 6) residuals of ``obs`` against rows idx' eq. 9 predictions, position
        (m) over sigma_p and rotation vector (rad) over sigma_r."""
        sp, sr = self._sigmas(obs)
        dp, dr = self._prediction_errors(new, idx, obs)
        return np.concatenate([dp / sp, dr / sr], axis=1)

    def _prediction_errors(self, new: State, idx: NDArray[np.int64], obs: Observation
                           ) -> tuple[Array, Array]:
        """Rows idx' eq. 9 predictions against ``obs``: position (n, 3), m, and rotation
        vector (n, 3), rad."""
        pred = propagate_pom(new["anchor_G"][idx], grasp_frames_of(self.hand, new["c"][idx]),
                             self.anchor.pose)                                  # eq. 9
        return (pred[:, :3, 3] - obs.pose[:3, 3], rotvec_from_matrix(
            np.swapaxes(obs.pose[:3, :3], -1, -2)[None] @ pred[:, :3, :3]))

    def accept(self, state: State, obs: Observation) -> State:
        """``obs`` was used (or is the first): it is the anchor now, at the particles'
        present grasp frames."""
        if self._pending is not None and self._pending[0] == id(obs):
            self.innovations = tuple(a + b for a, b in
                                     zip(self.innovations, self._pending[1], strict=True))
        self._pending = None
        self.anchor = obs
        self.anchor_current = True
        return {**state, "anchor_G": state["G"]}

    def skip(self, state: State) -> State:
        """No observation used: the anchor stays, one more move back."""
        self.anchor_current = False
        return state
