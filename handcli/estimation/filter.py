"""The hand configuration estimator: Algorithm 2, as a step function.

One call of :meth:`ParticleFilter.step` is one iteration of Algorithm 2:

1. propagate every particle with Gamma (eq. 7) for the motor move du;
2. predict the POM from the perceived previous pose (eq. 9, Algorithm 2 step 6);
3. weight by eq. 11 in log space, with separate position and orientation sigmas;
4. resample (systematic by default) and add motion noise (eq. 10).

Layering: the filter is the generic tempered SMC core of :mod:`handcli.smc` (weights,
resampling, tempering, the gate, rejuvenation, recovery; it knows no hand) driving the
hand-object model of :mod:`handcli.estimation.hand_model` (prior, Gamma, grasp frames,
the eq. 9-11 likelihood, the anchor grasp frames; it knows no resampling). This module
joins them and keeps the estimator's settings and public attributes.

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
  otherwise starves a sample-based filter.
- Regularised resampling (Liu and West shrinkage kernel) in place of the plain
  copies of Algorithm 2 steps 10-12, so resampled particles stay distinct.
- A gate rejects an observation that no particle explains (a wrong tag detection).

The filter's state (particles, log-weights, anchor grasp frames) is all in arrays, so
a logger or a test can record every step.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import numbers
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation.hand_model import HandObjectModel
from handcli.estimation.likelihood import Observation
from handcli.estimation.priors import PriorBox
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.hand import HandModel
from handcli.settings import check_value, setting
from handcli.smc.resampling import SCHEMES
from handcli.smc.sampler import SMCSettings, StepReport, TemperedSMC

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
    likelihood_dof: nu of the likelihood's Student-t tails (inf, the default: eq. 11's
        Gaussian); see :func:`~handcli.estimation.likelihood.heavy_tailed`.
    box: the prior box.
    """

    n_particles: int = setting(10_000, lo=2, hi=2_000_000, integer=True,
                               doc="particles M (the paper: 10,000 Model O, 1,000 T42)")
    prior: str = setting("tendon", choices=("tendon", "box"),
                         doc="tendon: near eq. 16's curve of the calibrated motors; box: "
                         "the paper's uniform box")
    sigma_p: float = setting(0.0005, lo=1e-6, hi=1.0,
                             doc="tag position noise per frame assumed by eq. 11, m (at "
                             "least a micrometre: 1/sigma^2 must stay finite)")
    sigma_r: float = setting(0.01, lo=1e-5, hi=3.2,
                             doc="tag orientation noise per frame assumed by eq. 11, rad "
                             "(at least 1e-5)")
    motion_noise: float = setting(0.0, lo=0.0, hi=1.0,
                                  doc="std of eq. 10's motion noise per joint, rad")
    resampling: str = setting("systematic", choices=tuple(SCHEMES),
                              doc="resampling scheme")
    ess_target: float = setting(0.5, lo=0.0, hi=1.0, lo_open=True,
                                doc="fraction of the particles kept effective per "
                                "tempering stage")
    max_stages: int = setting(12, lo=1, hi=1000, integer=True,
                              doc="tempering stages per step at most")
    shrinkage: float = setting(0.98, lo=0.0, hi=1.0, lo_open=True,
                               doc="Liu-West kernel parameter (1: plain copies)")
    converge_std: float = setting(0.01, lo=0.0, hi=10.0, lo_open=True,
                                  doc="converged below this largest joint std, rad "
                                  "(Sec. 6.1)")
    gate_chi2: float = setting(60.0, lo=0.0, lo_open=True, infinite=True,
                               doc="refuse an observation no particle explains beyond "
                               "this squared normalised residual (6 dof)")
    gate_kappa: float = setting(0.025, lo=0.0, hi=10.0,
                                doc="the gate's allowance for the model's error, per m "
                                "of observed POM translation")
    gate_kappa_r: float = setting(0.1, lo=0.0, hi=10.0,
                                  doc="the same per rad of observed POM rotation")
    tendon_slack: float = setting(0.05, lo=1e-4, hi=10.0,
                                  doc="the tendon prior's band, rad")
    tendon_stretch_max: float = setting(0.0, lo=0.0, hi=0.05,
                                        doc="the tendon's stretch at the start, up to "
                                        "this, m: the tendon prior's band widened on the "
                                        "stretched side (0: eq. 16)")
    model_error_p: float = setting(0.0, lo=0.0, hi=10.0,
                                   doc="the model's own error on the POM's motion in the "
                                   "likelihood, m per m moved since the anchor")
    model_error_r: float = setting(0.0, lo=0.0, hi=10.0,
                                   doc="the same for its rotation, rad per rad turned")
    model_error_learn: bool = setting(False, doc="learn the model-error term from the "
                                      "innovations (model_error_p, _r its prior)")
    transmission_min: float = setting(1.0, lo=0.01, hi=1.0,
                                      doc="the tendon's take-up per motor move, as a "
                                      "fraction of r_m du: lower end of its log-uniform "
                                      "prior (equal to transmission_max: not estimated)")
    transmission_max: float = setting(1.0, lo=0.01, hi=2.0,
                                      doc="upper end of that prior")
    likelihood_dof: float = setting(math.inf, lo=0.5, hi=1e6, infinite=True,
                                    doc="degrees of freedom of the likelihood's Student-t "
                                    "tails (inf: eq. 11's Gaussian)")
    box: PriorBox = field(default_factory=PriorBox)

    def validate(self) -> None:
        if not isinstance(self.n_particles, numbers.Integral) or isinstance(
                self.n_particles, bool) or self.n_particles < 2:
            raise InputError(f"--particles: expected an integer >= 2, found "
                             f"{self.n_particles}")
        if self.prior not in ("tendon", "box"):
            raise InputError(f"--prior: expected 'tendon' or 'box', found {self.prior!r}")
        if self.resampling not in SCHEMES:
            raise InputError(f"--resampling: expected one of "
                             f"{', '.join(SCHEMES)}, found {self.resampling!r}")
        for name in ("sigma_p", "sigma_r"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: expected a positive number, found {v}")
        if not 0 < self.shrinkage <= 1:
            raise InputError(f"shrinkage: expected a number in (0, 1], found {self.shrinkage}")
        if self.transmission_min > self.transmission_max:
            raise InputError(f"transmission_min: expected at most transmission_max "
                             f"({self.transmission_max:g}), found {self.transmission_min:g}")
        for f in dataclasses.fields(self):   # every other field, by its declared range
            if f.metadata:
                check_value(f.name, getattr(self, f.name), f.metadata)


def transmission_prior_std(settings: FilterSettings) -> float:
    """The std of the log transmission under its log-uniform prior
    [transmission_min, transmission_max] (0 for a point)."""
    return float(np.log(settings.transmission_max / settings.transmission_min) / np.sqrt(12))


REINFLATE_STD = 0.02
"""Std of the re-inflation kernel of a recovery, rad per joint."""


def smc_settings(settings: FilterSettings) -> SMCSettings:
    """The SMC core's share of the estimator's settings (the motion noise of eq. 10 is
    the core's jitter)."""
    return SMCSettings(resampling=settings.resampling, ess_target=settings.ess_target,
                       max_stages=settings.max_stages, shrinkage=settings.shrinkage,
                       gate_chi2=settings.gate_chi2, reinflate_std=REINFLATE_STD,
                       jitter_std=settings.motion_noise, observation_source="the camera")


class ParticleFilter:
    """Particles over the hand configuration, updated by :meth:`step`.

    The generic core (:attr:`smc`, a :class:`~handcli.smc.sampler.TemperedSMC`) drives
    the hand-object model (:attr:`model`, a
    :class:`~handcli.estimation.hand_model.HandObjectModel`).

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
        self._settings = settings
        self.model = HandObjectModel(hand, settings)
        if particles is not None:
            c = np.array(particles, dtype=float)
        else:
            c = self.model.draw_prior(settings.n_particles, rng, motor_u)
        self.smc = TemperedSMC(self.model, self.model.initial_state(c, rng), rng,
                               smc_settings(settings))

    def __copy__(self) -> ParticleFilter:
        """A filter of its own over the same arrays (step() replaces the state's arrays,
        never writes into them), so the copy can step and leave this one as it was."""
        out = ParticleFilter.__new__(ParticleFilter)
        out._settings = self._settings
        out.model = copy.copy(self.model)
        out.smc = copy.copy(self.smc)
        out.smc.model = out.model
        return out

    # ------------------------------------------------------------------ state
    @property
    def settings(self) -> FilterSettings:
        return self._settings

    @settings.setter
    def settings(self, settings: FilterSettings) -> None:
        self._settings = settings
        self.model.settings = settings
        self.smc.settings = smc_settings(settings)

    @property
    def hand(self) -> HandModel:
        return self.model.hand

    @property
    def rng(self) -> np.random.Generator:
        return self.smc.rng

    @rng.setter
    def rng(self, rng: np.random.Generator) -> None:
        self.smc.rng = rng

    @property
    def iteration(self) -> int:
        return self.smc.iteration

    @property
    def particles(self) -> Array:
        return self.smc.state["c"]

    @particles.setter
    def particles(self, c: Array) -> None:
        """Replace the configurations in place of the filter's (their grasp frames
        follow; the anchor grasp frames are left as they are)."""
        c = np.asarray(c, dtype=float)
        self.smc.state = {**self.smc.state, "c": c, "G": grasp_frames_of(self.hand, c)}

    @property
    def anchor_G(self) -> Array:
        return self.smc.state["anchor_G"]

    @anchor_G.setter
    def anchor_G(self, anchor_G: Array) -> None:
        self.smc.state = {**self.smc.state, "anchor_G": np.asarray(anchor_G, dtype=float)}

    @property
    def log_w(self) -> Array:
        return self.smc.log_w

    @log_w.setter
    def log_w(self, log_w: Array) -> None:
        self.smc.log_w = np.asarray(log_w, dtype=float)

    @property
    def anchor(self) -> Observation | None:
        return self.model.anchor

    @anchor.setter
    def anchor(self, obs: Observation | None) -> None:
        self.model.anchor = obs

    @property
    def weights(self) -> Array:
        return self.smc.weights

    def mean(self) -> Array:
        """Weighted mean configuration (2F,), rad."""
        return self.smc.mean()[: self.hand.d_c]

    def std(self) -> Array:
        """Weighted per-joint standard deviation (2F,), rad."""
        return self.smc.std()[: self.hand.d_c]

    @property
    def estimates_transmission(self) -> bool:
        """Whether the particles carry the tendon's take-up (transmission) as a state."""
        return self.model.n_gain > 0

    @property
    def log_transmission(self) -> Array | None:
        """(M,) each particle's log transmission (None when not estimated)."""
        return self.smc.state.get("log_g")

    def transmission(self) -> tuple[float, float]:
        """The weighted mean and std of the log transmission ((0, 0) when not
        estimated: the description's take-up)."""
        if not self.estimates_transmission:
            return 0.0, 0.0
        return float(self.smc.mean()[-1]), float(self.smc.std()[-1])

    def ess(self) -> float:
        return self.smc.ess()

    @property
    def converged(self) -> bool:
        return bool(np.max(self.std()) < self.settings.converge_std)

    def observe_initial(self, obs: Observation) -> None:
        """The perceived POM before the first move (phi_bar_0)."""
        self.smc.state = self.model.observe_initial(self.smc.state, obs)

    # ------------------------------------------------------------------ the step
    def step(self, du: Array, obs: Observation | None) -> StepReport:
        """One iteration of Algorithm 2 for finger-motor move du (F,) and observation
        obs (None: predict only)."""
        return self.smc.step(du, obs)

    # ------------------------------------------------------------------ tracking
    def downsample(self, n: int = 100) -> ParticleFilter:
        """A filter with n particles drawn by weight (Sec. 4: 100 for tracking)."""
        out = ParticleFilter.__new__(ParticleFilter)
        out._settings = FilterSettings(**{**self.settings.__dict__, "n_particles": n})
        out.model = copy.copy(self.model)
        out.model.settings = out._settings
        out.smc = self.smc.downsample(n, out.model)
        return out
