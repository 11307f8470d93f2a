"""The hand configuration estimator: Algorithm 2, as a step function.

One call of :meth:`ParticleFilter.step` is one iteration of Algorithm 2:

1. propagate every particle with Gamma (eq. 7) for the motor move du;
2. predict the POM from the perceived previous pose (eq. 9, Algorithm 2 step 6);
3. weight by eq. 11 in log space, with separate position and orientation sigmas;
4. resample (systematic by default) and add motion noise (eq. 10).

Differs from the paper, each for a measured reason (see docs/estimator.md):

- Particles whose Gamma step failed (singular, beyond the joint limits, grasp
  breaking) get zero weight. If every particle failed or every weight is zero, the
  filter recovers by re-inflating around the survivors and reports it.
- A frame with no observation is a predict-only step; the next observation is
  predicted from the last perceived pose (the "anchor") through all the moves since.
- Tempering: when one step's likelihood would leave fewer than ``ess_target`` of the
  particles effective, the step is taken in several stages with likelihood
  exponents summing to 1, resampling with a regularisation kernel between stages
  (annealed importance sampling). A sharp likelihood (many frames, small noise)
  otherwise starves a sample-based filter (DESIGN.md section 8).
- Regularised resampling (Liu and West shrinkage kernel) in place of the plain
  copies of Algorithm 2 steps 10-12, so resampled particles stay distinct.
- A gate rejects an observation that no particle explains (a wrong tag detection).

The filter is a plain object whose state (particles, log-weights, anchor grasp
frames) is all in arrays, so a logger or a test can record every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation import resampling
from handcli.estimation.likelihood import Observation, effective_sigmas, predict_log_likelihood
from handcli.estimation.priors import PriorBox, box_prior, tendon_prior
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.model.motion import gamma

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FilterSettings:
    """Estimator settings; defaults are the ones every published number uses.

    n_particles: M (the paper: 10,000 on the Model O, 1,000 on the T42).
    prior: "tendon" (needs absolute motor positions) or "box" (the paper's).
    sigma_p, sigma_r: per-frame tag noise, m and rad (eq. 11's sigma_p, split).
    motion_noise: std of Sigma_motion (eq. 10) per joint, rad, added after each step
        (default 0: the regularisation kernel at resampling keeps the particles
        distinct instead; measured better, see docs/estimator.md).
    resampling: "systematic", "stratified", "multinomial" or "residual".
    ess_target: fraction of M kept effective per tempering stage.
    max_stages: at most this many tempering stages per step.
    shrinkage: Liu-West kernel parameter a in (0, 1]; 1 = plain copies.
    converge_std: converged when the largest per-joint std is below this, rad (Sec. 6.1).
    gate_chi2: reject an observation when even the best particle's squared normalised
        residual exceeds this (6 dof; 60 is far beyond any honest residual).
    gate_kappa, gate_kappa_r: the hand model's own error on the POM's motion, relative
        to the observed translation and rotation since the anchor; the gate's residual
        is normalised by the noise plus this error (the weights are not), so that a
        large move of a mis-described hand is not taken for a wrong detection. The
        values are the write loop's measured ones (``PomFilterSettings``,
        benchmarks/pom_filter_model.py: 2.5 % of the translation; the rotation's 10 %).
    tendon_slack: the tendon prior's band, rad.
    box: the prior box.
    """

    n_particles: int = 10_000
    prior: str = "tendon"
    sigma_p: float = 0.0005
    sigma_r: float = 0.01
    motion_noise: float = 0.0
    resampling: str = "systematic"
    ess_target: float = 0.5
    max_stages: int = 12
    shrinkage: float = 0.98
    converge_std: float = 0.01
    gate_chi2: float = 60.0
    gate_kappa: float = 0.025
    gate_kappa_r: float = 0.1
    tendon_slack: float = 0.05
    box: PriorBox = field(default_factory=PriorBox)

    def validate(self) -> None:
        import numbers

        if not isinstance(self.n_particles, numbers.Integral) or isinstance(
                self.n_particles, bool) or self.n_particles < 2:
            raise InputError(f"--particles: expected an integer >= 2, found "
                             f"{self.n_particles}")
        if self.prior not in ("tendon", "box"):
            raise InputError(f"--prior: expected 'tendon' or 'box', found {self.prior!r}")
        if self.resampling not in resampling.SCHEMES:
            raise InputError(f"--resampling: expected one of "
                             f"{', '.join(resampling.SCHEMES)}, found {self.resampling!r}")
        for name in ("sigma_p", "sigma_r"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: expected a positive number, found {v}")
        if not 0 < self.shrinkage <= 1:
            raise InputError(f"shrinkage: expected a number in (0, 1], found {self.shrinkage}")


@dataclass
class StepReport:
    """What one iteration did (for the per-iteration table and the JSON)."""

    iteration: int
    ess: float
    max_std: float
    stages: int
    failed: int
    observed: bool
    rejected: bool = False
    recovered: str = ""


class ParticleFilter:
    """Particles over the hand configuration, updated by :meth:`step`.

    Attributes:
        particles: (M, 2F) joint angles, rad.
        log_w: (M,) unnormalised log-weights.
        anchor_G: (M, 4, 4) each particle's grasp frame at the last observed step.
        anchor: the last perceived POM pose (Observation) or None before the first.
    """

    def __init__(self, hand: HandModel, settings: FilterSettings, rng: np.random.Generator,
                 motor_u: Array | None = None, particles: Array | None = None) -> None:
        """Draw C_0 from the prior (or take ``particles`` (M, 2F) as given).

        Args:
            motor_u: (F,) absolute finger-motor positions from the calibrated zero,
                rad; needed by the tendon prior.
        """
        settings.validate()
        self.hand = hand
        self.settings = settings
        self.rng = rng
        if particles is not None:
            c = np.array(particles, dtype=float)
        elif settings.prior == "tendon":
            if motor_u is None:
                raise InputError("the tendon prior needs absolute motor positions "
                                 "(a calibrated log); use --prior box")
            c = tendon_prior(hand, settings.n_particles, rng, motor_u,
                             settings.tendon_slack, settings.box)
        else:
            c = box_prior(hand, settings.n_particles, rng, settings.box)
        self.particles = c
        self.log_w = np.zeros(len(c))
        self.anchor_G = grasp_frames_of(hand, c)
        self.anchor: Observation | None = None
        self._anchor_current = True
        self._rejected_in_row = 0
        self.iteration = 0

    # ------------------------------------------------------------------ state
    @property
    def weights(self) -> Array:
        w, _ = resampling.normalise_log_weights(self.log_w)
        return w

    def mean(self) -> Array:
        """Weighted mean configuration (2F,), rad."""
        return self.weights @ self.particles

    def std(self) -> Array:
        """Weighted per-joint standard deviation (2F,), rad."""
        w = self.weights
        mu = w @ self.particles
        return np.sqrt(np.maximum(w @ (self.particles - mu) ** 2, 0.0))

    def ess(self) -> float:
        return resampling.ess(self.weights)

    @property
    def converged(self) -> bool:
        return bool(np.max(self.std()) < self.settings.converge_std)

    def observe_initial(self, obs: Observation) -> None:
        """The perceived POM before the first move (phi_bar_0)."""
        self.anchor = obs
        self.anchor_G = grasp_frames_of(self.hand, self.particles)
        self._anchor_current = True

    # ------------------------------------------------------------------ the step
    def step(self, du: Array, obs: Observation | None) -> StepReport:
        """One iteration of Algorithm 2 for finger-motor move du (F,) and observation
        obs (None: predict only)."""
        s = self.settings
        self.iteration += 1
        prev = self.particles
        new, failed, cs = gamma(self.hand, prev, du, with_cs=True)     # eq. 7
        G_new = grasp_frames_of(self.hand, new, cs=cs)                  # eq. 5
        report = StepReport(self.iteration, 0.0, 0.0, 0, int(failed.sum()), obs is not None)
        log_w = np.where(failed, -np.inf, self.log_w)
        if failed.all():
            report.recovered = "every particle's motion step failed; re-inflated the set"
            self._reinflate(prev)
            report.ess, report.max_std = self.ess(), float(np.max(self.std()))
            return report

        if obs is not None and self.anchor is not None:
            sp, sr = effective_sigmas(s.sigma_p, s.sigma_r, obs.frames, self.anchor.frames)
            ll = predict_log_likelihood(self.anchor_G, G_new, self.anchor.pose,  # eq. 9, 11
                                        obs.pose, sp, sr)
            ll = np.where(failed, -np.inf, ll)
            if -2.0 * np.max(ll) * self._model_share(obs, sp, sr) > s.gate_chi2 and \
                    self._outside_prediction(new, failed, obs, sp, sr):
                if self._rejected_in_row >= 1:
                    # twice in a row: the filter has lost the hand, not the camera
                    self._reanchor(new, log_w, obs, report)
                    return report
                report.rejected = True       # nothing explains it: a wrong detection
                self._rejected_in_row += 1
                ll = None
            else:
                self._rejected_in_row = 0
        else:
            ll = None

        if ll is None:
            self.particles, self.log_w = new, log_w
            if obs is not None and self.anchor is None:
                self.anchor, self.anchor_G = obs, G_new
                self._anchor_current = True
            else:
                self._anchor_current = False
            self._finish(report)
            return report

        # tempered update: stages with exponents summing to 1 (annealed IS)
        self._anchor_prev_step = self._anchor_current
        beta_left = 1.0
        parts = (prev, new, G_new, ll)
        while beta_left > 1e-12:
            report.stages += 1
            beta = self._next_beta(log_w, parts[3], beta_left,
                                   last=report.stages >= s.max_stages)
            log_w = log_w + beta * parts[3]
            beta_left -= beta
            if not np.isfinite(np.max(log_w)):
                report.recovered = "every weight was zero; re-sampled around the survivors"
                self._reinflate(parts[1])
                log_w = self.log_w
                parts = (self.particles, self.particles,
                         grasp_frames_of(self.hand, self.particles),
                         np.zeros(len(self.particles)))
                break
            if beta_left > 1e-12:
                parts, log_w = self._rejuvenate(parts, log_w, du, obs)
        self.particles, self.log_w = parts[1], log_w
        self.anchor, self.anchor_G = obs, parts[2]
        self._anchor_current = True
        self._finish(report)
        return report

    def _finish(self, report: StepReport) -> None:
        self._resample_if_needed()
        self._jitter_motion()
        w = self.weights
        mu = w @ self.particles
        report.ess = resampling.ess(w)
        report.max_std = float(np.sqrt(np.max(w @ (self.particles - mu) ** 2)))

    # ------------------------------------------------------------------ helpers
    def _model_share(self, obs: Observation, sp: float, sr: float) -> float:
        """The factor that turns the likelihood's squared residuals into the gate's: the
        noise's share of noise plus model error, sigma^2 / (sigma^2 + (kappa |move|)^2),
        the smaller of the translation's and the rotation's (1 for no motion)."""
        from handcli.model.se3 import rotvec_from_matrix

        s = self.settings
        a = self.anchor.pose
        moved_p = float(np.linalg.norm(obs.pose[:3, 3] - a[:3, 3]))
        moved_r = float(np.linalg.norm(rotvec_from_matrix(a[:3, :3].T @ obs.pose[:3, :3])))
        return min(sp**2 / (sp**2 + (s.gate_kappa * moved_p) ** 2),
                   sr**2 / (sr**2 + (s.gate_kappa_r * moved_r) ** 2))

    def _outside_prediction(self, new: Array, failed: NDArray[np.bool_], obs: Observation,
                            sp: float, sr: float, n_sub: int = 256) -> bool:
        """The gate's second test: is the observation outside the cloud of predictions?

        When the best particle does not explain the observation, that may be a wrong
        detection, or just particles sparser than a sharp likelihood (early, from the
        prior). Reject only when the observation is also far (squared Mahalanobis
        distance > gate_chi2, 6 dof) from the particles' predictive distribution: the
        spread of their predicted poses plus the observation noise.
        """
        from handcli.model.pom import propagate_pom
        from handcli.model.se3 import rotvec_from_matrix

        ok = np.flatnonzero(~failed)
        if len(ok) < 8:
            return False
        w = self.weights[ok]
        w = w / w.sum() if w.sum() > 0 else np.full(len(ok), 1.0 / len(ok))
        pick = ok[resampling.systematic(w, self.rng, min(n_sub, len(ok)))]
        pred = propagate_pom(self.anchor_G[pick], grasp_frames_of(self.hand, new[pick]),
                             self.anchor.pose)
        r = np.concatenate([(pred[:, :3, 3] - obs.pose[:3, 3]) / sp, rotvec_from_matrix(
            np.swapaxes(obs.pose[:3, :3], -1, -2)[None] @ pred[:, :3, :3]) / sr], axis=1)
        m = r.mean(axis=0)
        C = np.cov(r.T) + np.eye(6)
        return bool(m @ np.linalg.solve(C, m) > self.settings.gate_chi2)

    def _next_beta(self, log_w: Array, ll: Array, beta_left: float, last: bool) -> float:
        """Largest exponent <= beta_left keeping ESS >= ess_target * M (compiled,
        safeguarded Newton steps on log ESS, to 0.1 % of the target ESS)."""
        return resampling.next_tempering_exponent(
            log_w, ll, beta_left, self.settings.ess_target * len(log_w), iterations=20,
            last=last, method="newton")

    def _rejuvenate(self, parts: tuple, log_w: Array, du: Array, obs: Observation
                    ) -> tuple[tuple, Array]:
        """Resample the pre-move particles by their tempered weights, move them with the
        shrinkage kernel, and redo the step's Gamma and likelihood for the moved ones."""
        s = self.settings
        prev, _, _, _ = parts
        w, _ = resampling.normalise_log_weights(log_w)
        idx = resampling.SCHEMES[s.resampling](w, self.rng, len(w))
        moved = self._shrink(prev, w, idx)
        # the moved particles' anchor frames: exact when the anchor is the previous step
        # (then it is the grasp frame of the pre-move particle itself); otherwise the
        # ancestor's, carried by the kernel move's change of grasp frame
        G_moved = grasp_frames_of(self.hand, moved)
        if self._anchor_prev_step:
            anchor_G = G_moved
        else:
            anchor_G = G_moved @ np.linalg.inv(grasp_frames_of(self.hand, prev[idx])) \
                @ self.anchor_G[idx]
        self.anchor_G = anchor_G
        # Gamma warm-started at each ancestor's solution, shifted by its kernel move
        # (the ancestors' proximal motion carried over): fewer Newton iterations
        post = parts[1][idx]
        new, failed, cs = gamma(self.hand, moved, du, with_cs=True,
                                x_init=(post + (moved - prev[idx]))[:, 0::2])
        G_new = grasp_frames_of(self.hand, new, cs=cs)
        sp, sr = effective_sigmas(s.sigma_p, s.sigma_r, obs.frames, self.anchor.frames)
        ll = predict_log_likelihood(anchor_G, G_new, self.anchor.pose, obs.pose, sp, sr)
        ll = np.where(failed, -np.inf, ll)
        return (moved, new, G_new, ll), np.where(failed, -np.inf, 0.0)

    def _shrink(self, c: Array, w: Array, idx: NDArray[np.int64]) -> Array:
        """Liu-West kernel: a c_i + (1 - a) mean + N(0, (1 - a^2) Cov), keeps mean and cov."""
        from handcli.estimation import _lik_kernels  # compiled: one pass each

        a = self.settings.shrinkage
        c = np.ascontiguousarray(c, dtype=float)
        mu, cov = _lik_kernels.weighted_mean_cov(c, np.ascontiguousarray(w, dtype=float))
        cov += np.eye(c.shape[1]) * 1e-12
        L = np.linalg.cholesky(cov)
        z = self.rng.standard_normal((len(idx), c.shape[1]))
        return _lik_kernels.shrink_move(c, np.ascontiguousarray(idx, dtype=np.int64), mu, L,
                                        z, a)

    def _resample_if_needed(self) -> None:
        """Algorithm 2 steps 9-13 when the ESS is low, with the regularisation kernel."""
        w = self.weights
        if resampling.ess(w) < self.settings.ess_target * len(w):
            idx = resampling.SCHEMES[self.settings.resampling](w, self.rng, len(w))
            moved = self._shrink(self.particles, w, idx)
            self._set_particles(moved, idx)
            self.log_w = np.zeros(len(idx))

    def _set_particles(self, moved: Array, idx: NDArray[np.int64] | None) -> None:
        """Replace the particles by moved ones (descended from ``idx``), keeping each
        particle's anchor grasp frame consistent with its configuration."""
        G_moved = grasp_frames_of(self.hand, moved)
        if self._anchor_current:
            self.anchor_G = G_moved
        else:  # anchor several moves back: carry the kernel move's change of frame
            old = self.particles if idx is None else self.particles[idx]
            A = self.anchor_G if idx is None else self.anchor_G[idx]
            self.anchor_G = G_moved @ np.linalg.inv(grasp_frames_of(self.hand, old)) @ A
        self.particles = moved

    def _jitter_motion(self) -> None:
        """Eq. 10: c_t ~ N(Gamma(c_{t-1}, u_t), Sigma_motion), Sigma = motion_noise^2 I."""
        if self.settings.motion_noise > 0:
            self._set_particles(self.particles + self.rng.normal(
                0.0, self.settings.motion_noise, self.particles.shape), None)

    def _reanchor(self, new: Array, log_w: Array, obs: Observation,
                  report: StepReport) -> None:
        """Recovery from a lost filter: the gate has refused two observations in a row.

        One refused observation may be a wrong detection; two in a row say the
        particles' prediction is what is wrong (a large move on a mis-described hand,
        or a set collapsed onto the wrong configuration), and a gate that keeps the old
        anchor would refuse every later observation as well. So the moved particles
        are re-drawn by weight, re-inflated (:meth:`_reinflate`), and the observation
        becomes the new anchor without weighting: the next step is judged from it.
        """
        w, _ = resampling.normalise_log_weights(log_w)   # failed steps: -inf, weight 0
        if not w.any():
            w = np.full(len(w), 1.0 / len(w))
        idx = resampling.systematic(w, self.rng, len(w))
        self._reinflate(new[idx])
        self.anchor = obs
        self._anchor_current = True
        self._rejected_in_row = 0
        report.recovered = ("two observations in a row outside every particle's "
                            "prediction; re-anchored on the camera and re-inflated the set")
        self._finish(report)

    def _reinflate(self, around: Array) -> None:
        """Recovery: uniform weights and a wide kernel around the given particles."""
        n = len(around)
        self.particles = around + self.rng.normal(0.0, 0.02, around.shape)
        self.log_w = np.zeros(n)
        self.anchor_G = grasp_frames_of(self.hand, self.particles)

    # ------------------------------------------------------------------ tracking
    def downsample(self, n: int = 100) -> ParticleFilter:
        """A filter with n particles drawn by weight (Sec. 4: 100 for tracking)."""
        w = self.weights
        idx = resampling.systematic(w, self.rng, n)
        out = ParticleFilter.__new__(ParticleFilter)
        out.hand = self.hand
        out.settings = FilterSettings(**{**self.settings.__dict__, "n_particles": n})
        out.rng = self.rng
        out.particles = self.particles[idx].copy()
        out.log_w = np.zeros(n)
        out.anchor_G = self.anchor_G[idx].copy()
        out.anchor = self.anchor
        out._anchor_current = self._anchor_current
        out._rejected_in_row = self._rejected_in_row
        out.iteration = self.iteration
        return out
