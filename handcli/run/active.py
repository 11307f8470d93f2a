"""Active moves: the candidate that is predicted to teach the estimator most.

Active moves (beyond the paper): for each candidate move, a weighted subsample of
the particles is propagated (Gamma), their predicted POM poses (eq. 9) are whitened
by the observation noise, and the posterior covariance of the joint angles after
seeing that move is predicted by the linear-Gaussian update of the ensemble,
``P = C_cc - C_cy (C_yy + I)^-1 C_yc``. The move with the smallest largest joint
variance wins. Candidates the particles predict to break the grasp are skipped.

Larger moves once the estimate is sharp (beyond the paper). Near convergence a move
of the first amplitude may carry little information (the T42 with the large cuboid:
its largest std fell by a few per cent a step, 12 iterations median over 20 seeds).
So once the particles agree to within ``late_std`` and the best candidate is
predicted to leave more than ``late_need`` of the largest variance, candidates of
``late_amplitude`` (default twice the amplitude) are scored too, within the same
safe range, and the best of those is taken when every sampled particle predicts the
grasp to hold. Measured over 20 T42 seeds, the medians of iterations to convergence
went LC 12 -> 5, MC 6 -> 5, TC 4 -> 4; over 15 held-out Model O seeds they stayed
the same (C 6, SC 6, TTP 4, TP 5, DC 5); mean errors moved by at most 0.002 rad.
docs/estimator.md has the table. Large moves from the start were tried and broke TC
(mode confusion while the particles are still spread).

Lookahead on the refinement (beyond the paper). Convergence is judged on
the refinement's std (:mod:`handcli.estimation.refine`), not the particles'. So when
the larger moves would be considered (the particles agree, the small moves teach
little) and a refinement gives the estimate, the candidates of both sizes are scored
by the largest joint variance the refinement itself will have after them: its
information J^T J plus the predicted observation's, linearised at the fit
(:func:`~handcli.estimation.refine.max_variance_after`). The particles still judge
which moves are safe (half of them for a move of the first amplitude, all for a
larger one). Over seeds 0-19 the medians of iterations to convergence went LC 5 ->
4.5 (mean 5.85 -> 4.80), MC 4.5 -> 4, SC 6 -> 5, DC 5 -> 4, the others unchanged, and
on seeds 20-39 (run after the choice) LC 6 -> 5 and C 5 -> 4, with the mean errors
within 0.003 rad; docs/estimator.md has the table and the variants that were not
adopted (the lookahead on every move once the particles agree, a model-error
discount of large moves, the lookahead on the fit that also estimates the hand).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError
from handcli.estimation import resampling
from handcli.estimation.filter import ParticleFilter
from handcli.estimation.likelihood import effective_sigmas
from handcli.estimation.refine import Refined, max_variance_after
from handcli.model.grasp_frame import grasp_frames_of
from handcli.model.motion import gamma
from handcli.model.se3 import rotvec_from_matrix
from handcli.run.policy import TwiddleSettings, random_twiddle, twiddle_bounds

Array = NDArray[np.float64]

def candidate_moves(rng: np.random.Generator, u0: Array, u_now: Array, amplitude: float,
                    window: float, u_range: Array | None, n: int) -> Array:
    """n candidate moves (n, F): random directions pushed to full amplitude, each kept
    inside the twiddle window and the safe range (never beyond)."""
    lo, hi = twiddle_bounds(u0, window, u_range)
    out = []
    for _ in range(n):
        du = random_twiddle(rng, u0, u_now, amplitude, window, u_range)
        big = np.max(np.abs(du))
        if big > 1e-9:
            du = du * (amplitude / big)
        du = np.clip(u_now + du, lo, hi) - u_now
        out.append(du)
    return np.array(out)


def _predicted_poms(pf: ParticleFilter, moves: Array, n_sub: int
                    ) -> tuple[Array, Array, NDArray[np.bool_]]:
    """A weighted subsample of the particles (n, 2F), its POM poses predicted after each
    candidate move (eq. 9) (K, n, 4, 4), and which steps fail (K, n)."""
    w = pf.weights
    idx = resampling.systematic(w, pf.rng, min(n_sub, len(w)))
    sub = pf.particles[idx]
    K = len(moves)
    n = len(sub)
    rows = np.repeat(sub[None], K, axis=0).reshape(K * n, -1)
    du = np.repeat(moves, n, axis=0)
    if pf.estimates_transmission:      # each particle's tendon take-up (eq. 18)
        du = du * np.tile(np.exp(pf.log_transmission[idx]), K)[:, None]
    new, failed = gamma(pf.hand, rows, du)
    G0 = np.tile(grasp_frames_of(pf.hand, sub), (K, 1, 1))
    G1 = grasp_frames_of(pf.hand, new)
    anchor = pf.anchor.pose if pf.anchor is not None else np.eye(4)
    pred = G1 @ np.linalg.inv(G0) @ anchor
    return sub, pred.reshape(K, n, 4, 4), failed.reshape(K, n)


def failure_fraction(pf: ParticleFilter, moves: Array, n_sub: int = 256) -> Array:
    """The fraction of a weighted particle subsample whose step fails, per move (K,)."""
    return _predicted_poms(pf, moves, n_sub)[2].mean(axis=1)


def expected_max_variance(pf: ParticleFilter, moves: Array, frames: int, n_sub: int = 256
                          ) -> tuple[Array, Array]:
    """Predicted largest joint variance after each candidate move (K,), and the fraction
    of particles whose step fails (K,)."""
    s = pf.settings
    sub, pred, failed = _predicted_poms(pf, moves, n_sub)
    K, n = failed.shape
    sp, sr = effective_sigmas(s.sigma_p, s.sigma_r, frames, frames)
    out = np.full(K, np.inf)
    fail_frac = failed.mean(axis=1)
    for k in range(K):
        ok = ~failed[k]
        if ok.sum() < max(8, n // 4):
            continue
        P = pred[k, ok]
        ref = P[0]
        y = np.concatenate([(P[:, :3, 3] - ref[:3, 3]) / sp,
                            rotvec_from_matrix(np.swapaxes(ref[:3, :3], -1, -2)[None] @
                                               P[:, :3, :3]) / sr], axis=1)
        c = sub[ok]
        yc = y - y.mean(axis=0)
        cc = c - c.mean(axis=0)
        m = len(c) - 1
        Cyy = yc.T @ yc / m + np.eye(6)
        Ccy = cc.T @ yc / m
        Ccc = cc.T @ cc / m
        post = Ccc - Ccy @ np.linalg.solve(Cyy, Ccy.T)
        out[k] = float(np.max(np.diag(post)))
    return out, fail_frac


def choose_move(strategy: str, pf: ParticleFilter, rng: np.random.Generator, u0: Array,
                u_now: Array, amplitude: float, window: float, u_range: Array | None,
                frames: int, late_amplitude: float = 0.0, fit: Refined | None = None,
                policy: TwiddleSettings = TwiddleSettings(), seen: list | None = None
                ) -> Array:
    """Algorithm 2 step 2: a random move, or the most informative of n candidates.

    Args:
        late_amplitude: > amplitude to allow the larger moves of the module doc once
            the particles agree (0: never). They stay inside ``u_range``; the window
            around u0 widens to twice the late amplitude for them.
        fit: the fixed-hand refinement that gives the estimate now, or None. Given,
            the moves that the larger-move rule would consider (the particles agree to
            within ``late_std``, the best small move leaves more than
            ``late_need`` of the variance) are chosen by :func:`lookahead_move`
            instead, among both sizes (the small ones only when late moves are off).
        seen: a list that receives each candidate set scored, ((K, F) moves, (K,)
            scores, inf where unsafe), for a live view; None: nothing kept.
    Returns:
        du: (F,) finger-motor move, rad.
    """
    if strategy == "random":
        return random_twiddle(rng, u0, u_now, amplitude, window, u_range)
    if strategy != "active":
        raise InputError(f"--twiddle: expected 'random' or 'active', found {strategy!r}")
    n_sub = policy.scoring_particles
    moves = candidate_moves(rng, u0, u_now, amplitude, window, u_range, policy.candidates)
    score, fail = expected_max_variance(pf, moves, frames, n_sub)
    score = np.where(fail > 0.5, np.inf, score)
    if seen is not None:
        seen.append((moves, score))
    if not np.any(np.isfinite(score)):
        return random_twiddle(rng, u0, u_now, amplitude, window, u_range)
    best = int(np.argmin(score))
    if late_amplitude <= amplitude and fit is None:   # nothing below needs the std
        return moves[best]
    worst_var = float(np.max(pf.std())) ** 2
    if worst_var < policy.late_std ** 2 and score[best] > policy.late_need * worst_var:
        # the particles agree and the best move of the first amplitude teaches little
        if fit is not None and fit.info is not None:
            if seen is not None:
                seen.clear()                # the lookahead scores them again
            return lookahead_move(pf, rng, u0, u_now, amplitude, window, u_range, frames,
                                  late_amplitude, fit, moves, n_sub, seen)
        if late_amplitude > amplitude:
            big = candidate_moves(rng, u0, u_now, late_amplitude,
                                  max(window, 2.0 * late_amplitude), u_range, policy.candidates)
            s_big, f_big = expected_max_variance(pf, big, frames, n_sub)
            s_big = np.where(f_big > 0.0, np.inf, s_big)   # every particle: the grasp holds
            if seen is not None:
                seen.append((big, s_big))
            if np.any(np.isfinite(s_big)):
                return big[int(np.argmin(s_big))]
    return moves[best]


def lookahead_move(pf: ParticleFilter, rng: np.random.Generator, u0: Array, u_now: Array,
                   amplitude: float, window: float, u_range: Array | None, frames: int,
                   late_amplitude: float, fit: Refined, moves: Array, n_sub: int = 256,
                   seen: list | None = None) -> Array:
    """The candidate after which the refinement's largest joint variance is predicted
    smallest (module doc: lookahead).

    Args:
        moves: (K, F) candidates of ``amplitude``; with ``late_amplitude`` > amplitude,
            as many of that size are drawn and scored with them.
        fit: the fixed-hand refinement giving the estimate now.
    Returns:
        du: (F,) rad. A candidate of ``amplitude`` is eligible when at most half of a
        weighted particle subsample predicts the grasp to break, a larger one when none
        does; a random move when none is eligible.
    """

    sets = [(moves, 0.5)]
    if late_amplitude > amplitude:
        sets.append((candidate_moves(rng, u0, u_now, late_amplitude,
                                     max(window, 2.0 * late_amplitude), u_range,
                                     len(moves)), 0.0))
    s = pf.settings
    best, best_score = None, np.inf
    for cand, max_fail in sets:
        score = max_variance_after(pf.hand, fit, cand, s.sigma_p, s.sigma_r, frames)
        score = np.where(failure_fraction(pf, cand, n_sub) > max_fail, np.inf, score)
        if seen is not None:
            seen.append((cand, score))
        k = int(np.argmin(score))
        if score[k] < best_score:
            best, best_score = cand[k], float(score[k])
    if best is None:
        return random_twiddle(rng, u0, u_now, amplitude, window, u_range)
    return best


