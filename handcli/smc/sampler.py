"""A tempered sequential Monte Carlo sampler that drives a model through a protocol.

One :meth:`TemperedSMC.step` for a control and an observation:

1. propagate every particle (``model.propagate``); a failed one gets weight zero;
2. weigh by ``model.log_likelihood`` in log space, normalised by max-subtraction;
3. tempering: when the whole likelihood would leave fewer than ``ess_target * M``
   particles effective, take it in stages with exponents summing to 1 (annealed
   importance sampling), each the largest that keeps the target ESS; between stages
   resample the pre-propagation particles, move them with the Liu-West shrinkage
   kernel and propagate them again (resample-move);
4. resample with the shrinkage kernel when the ESS is below ``ess_target * M``, then
   add the jitter (``jitter_std``, the next transition's noise), if any.

The gate: an observation no particle explains (-2 max log-likelihood, times the
model's ``gate_share``, above ``gate_chi2``) that also lies outside the particles'
predictive distribution (squared Mahalanobis distance of the mean whitened residual
above ``gate_chi2``) is refused, and the step is predict-only. A second refusal in a
row says the prediction is what is wrong: the particles are re-drawn by weight,
re-inflated, and the observation is accepted without weighting (a new reference).

Recovery: when every propagation failed, or every weight is zero, the set is
re-inflated (``reinflate_std``) around the particles and the weights made uniform.

Layering: this package knows no hand; it imports only numpy, numba (through its
kernels) and :mod:`handcli.errors`. The hand-object model is supplied by the
estimation layer (:mod:`handcli.estimation.hand_model`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.smc.model import State, StateSpaceModel, n_particles, take
from handcli.smc.moves import liu_west
from handcli.smc.resampling import SCHEMES, systematic
from handcli.smc.weights import ess, next_tempering_exponent, normalise_log_weights

Array = NDArray[np.float64]

_BETA_DONE = 1e-12
"""A stage's remaining exponent below this counts as 0 (the step is complete)."""


@dataclass(frozen=True)
class SMCSettings:
    """The sampler's settings (unitless, or in the units of the model's vector).

    resampling: a name of :data:`handcli.smc.resampling.SCHEMES`.
    ess_target: fraction of M kept effective per tempering stage, and the resampling
        threshold after the step.
    max_stages: at most this many tempering stages per step (the last takes the rest).
    shrinkage: Liu-West parameter a in (0, 1]; 1 = plain copies.
    gate_chi2: the gate's threshold on squared normalised residuals (inf: no gate).
    gate_subsample: particles drawn by weight for the gate's predictive test.
    gate_min_particles: fewer surviving particles than this: no predictive test.
    reinflate_std: std of the Gaussian kernel of a re-inflation, vector units.
    jitter_std: std of the noise added to every vector entry after each step.
    exponent_iterations: at most this many passes of the exponent search.
    observation_source: what the recovery notes call the observations' source.
    """

    resampling: str = "systematic"
    ess_target: float = 0.5
    max_stages: int = 12
    shrinkage: float = 0.98
    gate_chi2: float = 60.0
    gate_subsample: int = 256
    gate_min_particles: int = 8
    reinflate_std: float = 0.02
    jitter_std: float = 0.0
    exponent_iterations: int = 20
    observation_source: str = "the observation"

    def validate(self) -> None:
        if self.resampling not in SCHEMES:
            raise InputError(f"resampling: expected one of {', '.join(SCHEMES)}, found "
                             f"{self.resampling!r}")
        if not 0 <= self.ess_target <= 1:
            raise InputError(f"ess_target: expected a number in [0, 1], found "
                             f"{self.ess_target}")
        if int(self.max_stages) != self.max_stages or self.max_stages < 1:
            raise InputError(f"max_stages: expected an integer >= 1, found "
                             f"{self.max_stages}")
        if not 0 < self.shrinkage <= 1:
            raise InputError(f"shrinkage: expected a number in (0, 1], found "
                             f"{self.shrinkage}")
        for name in ("reinflate_std", "jitter_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{name}: expected a number >= 0, found {v}")


@dataclass
class StepReport:
    """What one step did (for the per-iteration table and the JSON)."""

    iteration: int
    ess: float
    max_std: float
    stages: int
    failed: int
    observed: bool
    rejected: bool = False
    recovered: str = ""


class TemperedSMC:
    """Weighted particles of a model's state, updated by :meth:`step`.

    Attributes:
        model: the :class:`~handcli.smc.model.StateSpaceModel`.
        state: the particle bundle (M rows).
        log_w: (M,) unnormalised log-weights.
        rng: every random draw of the sampler (and the model's, passed on).
        settings: :class:`SMCSettings`.
        iteration: steps taken.
        rejected_in_row: observations the gate refused since the last one it took.
    """

    def __init__(self, model: StateSpaceModel, state: State, rng: np.random.Generator,
                 settings: SMCSettings | None = None, log_w: Array | None = None) -> None:
        self.settings = SMCSettings() if settings is None else settings
        self.settings.validate()
        m = n_particles(state)
        if m < 1:
            raise InputError("state: expected at least one particle, found none")
        self.model = model
        self.state = state
        self.rng = rng
        self.log_w = np.zeros(m) if log_w is None else np.asarray(log_w, dtype=float)
        if self.log_w.shape != (m,):
            raise InputError(f"log_w: expected shape ({m},), found {self.log_w.shape}")
        self.iteration = 0
        self.rejected_in_row = 0

    # ------------------------------------------------------------------ the set
    @property
    def x(self) -> Array:
        """(M, d) the particles' vectors."""
        return self.model.vector(self.state)

    @property
    def weights(self) -> Array:
        """(M,) normalised weights."""
        w, _ = normalise_log_weights(self.log_w)
        return w

    def mean(self) -> Array:
        """Weighted mean vector (d,)."""
        return self.weights @ self.x

    def std(self) -> Array:
        """Weighted per-coordinate standard deviation (d,)."""
        w = self.weights
        x = self.x
        mu = w @ x
        return np.sqrt(np.maximum(w @ (x - mu) ** 2, 0.0))

    def ess(self) -> float:
        return ess(self.weights)

    def downsample(self, n: int, model: StateSpaceModel | None = None) -> TemperedSMC:
        """A sampler with n particles drawn by weight (systematic), equally weighted,
        sharing the generator; ``model`` (default: a shallow copy of this one's) is
        the small set's, so that the two sets go their own ways."""
        idx = systematic(self.weights, self.rng, n)
        out = TemperedSMC(copy.copy(self.model) if model is None else model,
                          take(self.state, idx), self.rng, self.settings)
        out.iteration = self.iteration
        out.rejected_in_row = self.rejected_in_row
        return out

    # ------------------------------------------------------------------ the step
    def step(self, control: Any, obs: Any | None) -> StepReport:
        """One step for ``control`` and observation ``obs`` (None: predict only)."""
        s = self.settings
        model = self.model
        self.iteration += 1
        prev = self.state
        new, failed = model.propagate(prev, control, self.rng)
        report = StepReport(self.iteration, 0.0, 0.0, 0, int(failed.sum()), obs is not None)
        log_w = np.where(failed, -np.inf, self.log_w)
        if failed.all():
            report.recovered = "every particle's motion step failed; re-inflated the set"
            self.reinflate(model.vector(prev))
            report.ess, report.max_std = self.ess(), float(np.max(self.std()))
            return report

        ll = None
        if obs is not None:
            ll = model.log_likelihood(prev, new, obs)
            if ll is not None:
                ll = np.where(failed, -np.inf, ll)
                if self._gate_refuses(prev, new, failed, ll, obs):
                    if self.rejected_in_row >= 1:
                        # twice in a row: the prediction is lost, not the observation
                        self._reanchor(new, log_w, obs, report)
                        return report
                    report.rejected = True      # nothing explains it: a wrong observation
                    self.rejected_in_row += 1
                    ll = None
                else:
                    self.rejected_in_row = 0
                    if getattr(model, "learns_from_innovations", False):
                        self._hand_over_innovation(prev, new, failed, obs)

        if ll is None:
            if obs is not None and not report.rejected:
                new = model.accept(new, obs)    # a reference observation: no weighting
            else:
                new = model.skip(new)
            self.state, self.log_w = new, log_w
            self._finish(report)
            return report

        # tempered update: stages with exponents summing to 1 (annealed IS)
        beta_left = 1.0
        while beta_left > _BETA_DONE:
            report.stages += 1
            beta = self.next_exponent(log_w, ll, beta_left, last=report.stages >= s.max_stages)
            log_w = log_w + beta * ll
            beta_left -= beta
            if not np.isfinite(np.max(log_w)):
                report.recovered = "every weight was zero; re-sampled around the survivors"
                self.reinflate(model.vector(new))
                log_w = self.log_w
                new = self.state
                break
            if beta_left > _BETA_DONE:
                prev, new, ll, log_w = self._rejuvenate(prev, new, log_w, control, obs)
        self.state, self.log_w = model.accept(new, obs), log_w
        self._finish(report)
        return report

    # ------------------------------------------------------------------ pieces
    def next_exponent(self, log_w: Array, ll: Array, beta_left: float, last: bool) -> float:
        """Largest exponent <= beta_left keeping ESS >= ess_target * M (compiled,
        safeguarded Newton steps on log ESS, to 0.1 % of the target ESS)."""
        return next_tempering_exponent(
            log_w, ll, beta_left, self.settings.ess_target * len(log_w),
            iterations=self.settings.exponent_iterations, last=last, method="newton")

    def shrink(self, x: Array, w: Array, idx: NDArray[np.int64]) -> Array:
        """The Liu-West move of x[idx] (n, d) under weights w (:func:`liu_west`)."""
        return liu_west(x, w, idx, self.settings.shrinkage, self.rng)

    def reinflate(self, around: Array) -> None:
        """Recovery: uniform weights and a wide Gaussian kernel (``reinflate_std``)
        around the given vectors (M, d); the model restarts its state there."""
        x = around + self.rng.normal(0.0, self.settings.reinflate_std, around.shape)
        self.state = self.model.restart(x)
        self.log_w = np.zeros(len(x))

    def _rejuvenate(self, prev: State, new: State, log_w: Array, control: Any, obs: Any
                    ) -> tuple[State, State, Array, Array]:
        """Resample the pre-propagation particles by their tempered weights, move them
        with the shrinkage kernel and propagate them again; their weights restart at
        0 (-inf where the propagation failed). Returns (prev, new, ll, log_w)."""
        model = self.model
        w, _ = normalise_log_weights(log_w)
        idx = SCHEMES[self.settings.resampling](w, self.rng, len(w))
        moved = model.with_vector(prev, idx, self.shrink(model.vector(prev), w, idx))
        new_moved, failed = model.propagate(moved, control, self.rng, guide=(prev, new, idx))
        ll = np.where(failed, -np.inf, model.log_likelihood(moved, new_moved, obs))
        return moved, new_moved, ll, np.where(failed, -np.inf, 0.0)

    def _gate_refuses(self, prev: State, new: State, failed: NDArray[np.bool_], ll: Array,
                      obs: Any) -> bool:
        """The gate: the best particle does not explain ``obs`` (its squared normalised
        residual, times the model's share, above gate_chi2), and ``obs`` is outside the
        cloud of predictions (:meth:`_outside_prediction`). The residual is -2 max ll, or
        the model's ``residual_chi2`` of it when the model has one (a likelihood that is
        not Gaussian)."""
        s = self.settings
        best = np.max(ll)
        chi2 = getattr(self.model, "residual_chi2", None)
        q = float(chi2(best)) if chi2 is not None else -2.0 * best
        if not q * self.model.gate_share(obs) > s.gate_chi2:
            return False
        return self._outside_prediction(prev, new, failed, obs)

    def _outside_prediction(self, prev: State, new: State, failed: NDArray[np.bool_],
                            obs: Any) -> bool:
        """The gate's second test: is the observation outside the cloud of predictions?

        When the best particle does not explain the observation, that may be a wrong
        observation, or just particles sparser than a sharp likelihood (early, from
        the prior). Refuse only when it is also far (squared Mahalanobis distance of the
        mean whitened residual > gate_chi2) from the particles' predictive
        distribution: the spread of their predictions plus the (whitened, unit)
        observation noise, over ``gate_subsample`` particles drawn by weight.
        """
        pick = self._subsample(failed)
        if pick is None:
            return False
        r = self.model.gate_residuals(prev, new, pick, obs)
        m = r.mean(axis=0)
        C = np.cov(r.T) + np.eye(r.shape[1])
        return bool(m @ np.linalg.solve(C, m) > self.settings.gate_chi2)

    def _hand_over_innovation(self, prev: State, new: State, failed: NDArray[np.bool_],
                              obs: Any) -> None:
        """The model learns from the observation's innovation: a weighted subsample
        (``gate_subsample``) of the propagated particles that did not fail, before the
        observation weighs them (``model.innovation``)."""
        pick = self._subsample(failed)
        if pick is not None:
            self.model.innovation(prev, new, pick, obs)

    def _subsample(self, failed: NDArray[np.bool_]) -> NDArray[np.int64] | None:
        """``gate_subsample`` rows drawn by weight (systematic) among the propagations
        that did not fail, or None when fewer than ``gate_min_particles`` did not."""
        s = self.settings
        ok = np.flatnonzero(~failed)
        if len(ok) < s.gate_min_particles:
            return None
        w = self.weights[ok]
        w = w / w.sum() if w.sum() > 0 else np.full(len(ok), 1.0 / len(ok))
        return ok[systematic(w, self.rng, min(s.gate_subsample, len(ok)))]

    def _reanchor(self, new: State, log_w: Array, obs: Any, report: StepReport) -> None:
        """Recovery from a lost prediction: the gate has refused two observations in a
        row. One refusal may be a wrong observation; two in a row say the particles'
        prediction is what is wrong, and a gate that kept judging from the old
        reference would refuse every later observation too. So the propagated
        particles are re-drawn by weight, re-inflated, and the observation is
        accepted without weighting: the next step is judged from it."""
        w, _ = normalise_log_weights(log_w)     # failed propagations: -inf, weight 0
        if not w.any():
            w = np.full(len(w), 1.0 / len(w))
        idx = systematic(w, self.rng, len(w))
        self.reinflate(self.model.vector(new)[idx])
        self.state = self.model.accept(self.state, obs)
        self.rejected_in_row = 0
        report.recovered = ("two observations in a row outside every particle's "
                            f"prediction; re-anchored on {self.settings.observation_source}"
                            " and re-inflated the set")
        self._finish(report)

    def _finish(self, report: StepReport) -> None:
        self._resample_if_needed()
        self._jitter()
        w = self.weights
        x = self.x
        mu = w @ x
        report.ess = ess(w)
        report.max_std = float(np.sqrt(np.max(w @ (x - mu) ** 2)))

    def _resample_if_needed(self) -> None:
        """Resample with the shrinkage kernel when the ESS is below ess_target * M."""
        w = self.weights
        if ess(w) < self.settings.ess_target * len(w):
            idx = SCHEMES[self.settings.resampling](w, self.rng, len(w))
            self.state = self.model.with_vector(self.state, idx,
                                                self.shrink(self.x, w, idx))
            self.log_w = np.zeros(len(idx))

    def _jitter(self) -> None:
        """x += N(0, jitter_std^2 I) for every particle (the next transition's noise)."""
        if self.settings.jitter_std > 0:
            x = self.x
            self.state = self.model.with_vector(
                self.state, None, x + self.rng.normal(0.0, self.settings.jitter_std, x.shape))
