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

Only what decides the move is computed (the moves and the generator draws are those
of scoring every candidate on every particle; docs/speed.md has the measurements).
Gamma solves each particle on its own, so a candidate's particles are propagated in
passes only until its safety is decided; the lookahead screens the larger moves on a
few particles, scores what is left of both sets in one refinement pass, and checks
the particles of the best-scored moves only, until one holds. With a live view's list
(``seen``) every candidate is scored.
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
    du = random_twiddle(rng, u0, u_now, amplitude, window, u_range, n=n)   # (n, F)
    big = np.max(np.abs(du), axis=1)
    grow = big > 1e-9
    du = np.where(grow[:, None], du * (amplitude / np.where(grow, big, 1.0))[:, None], du)
    return np.clip(u_now + du, lo, hi) - u_now


def _subsample(pf: ParticleFilter, n_sub: int) -> Array:
    """A weighted subsample of the particles' vectors, n = min(n_sub, M): one
    systematic draw from the filter's generator. (n, 2F) joint angles, rad, and a last
    column of log transmissions when the filter estimates the tendon's take-up."""
    idx = resampling.systematic(pf.weights, pf.rng, min(n_sub, len(pf.weights)))
    return pf.smc.x[idx]


def _rows(pf: ParticleFilter, sub: Array, moves: Array) -> tuple[Array, Array]:
    """Gamma's rows for every move (K, F) of the subsample ``sub`` (n, 2F [+ 1]): the
    joints tiled (K n, 2F) and the moves repeated (K n, F), scaled by each particle's
    tendon take-up when it carries one (eq. 18)."""
    d = pf.hand.d_c
    K = len(moves)
    du = np.repeat(moves, len(sub), axis=0)
    if sub.shape[1] > d:
        du = du * np.tile(np.exp(sub[:, d]), K)[:, None]
    return np.tile(sub[:, :d], (K, 1)), du


def _fails_needed(n: int, max_fail: float) -> int:
    """The fewest failures a of n steps with a / n > max_fail (n + 1 when none)."""
    a = min(max(int(np.floor(max_fail * n)), 0), n)
    while a > 0 and (a - 1) / n > max_fail:
        a -= 1
    while a <= n and not a / n > max_fail:
        a += 1
    return a


SCREEN = 16
"""Particles per candidate in the first Gamma pass when a few failures decide that a
move is unsafe (a larger move: any failure)."""

STAGE_ROWS = 1024
"""Gamma rows per later pass of :func:`_propagate` (at least 32 per candidate): each
pass costs Gamma's per-call overhead, each row its solve."""


def _propagate(pf: ParticleFilter, sub: Array, moves: Array, need: int | None = None,
               verdict: bool = False) -> tuple[Array, NDArray[np.bool_], NDArray[np.bool_]]:
    """Gamma (eq. 7) of the subsample under every candidate move, as far as needed.

    With ``need``, a candidate is unsafe once ``need`` of its steps are known to fail,
    and its other particles are not propagated; with ``verdict`` also once it is known
    safe (fewer failures than ``need`` even if every step left failed). The particles
    go in passes over the candidates still undecided: first as many as can decide
    (at least SCREEN), then :data:`STAGE_ROWS` rows a pass. Gamma solves each row on
    its own, so every row computed is, to the bit, that of one call over all K n rows.

    Args:
        sub: (n, 2F [+ 1]) particle vectors (:func:`_subsample`).
        moves: (K, F) motor moves, rad.
        need: failures that make a move unsafe, or None: every row.
        verdict: stop at a candidate's verdict (the rows of a safe one are then not all
            computed).
    Returns:
        new: (K, n, 2F) configurations after each move (NaN where not computed), rad;
        failed: (K, n) the steps that fail (False where not computed);
        unsafe: (K,) at least ``need`` steps fail (all False without ``need``).
    """
    K, n, d = len(moves), len(sub), pf.hand.d_c
    new = np.full((K, n, d), np.nan)
    failed = np.zeros((K, n), dtype=bool)
    unsafe = np.zeros(K, dtype=bool)
    decided = np.zeros(K, dtype=bool)
    done = 0
    while done < n and not decided.all():
        live = np.flatnonzero(~decided)
        if need is None:
            hi = n
        elif done == 0:          # the fewest rows that can decide a candidate
            hi = min(n, max(SCREEN, min(need, n - need + 1) if verdict else need))
        else:
            hi = min(n, done + max(32, STAGE_ROWS // len(live)))
        m = hi - done
        c, f = gamma(pf.hand, *_rows(pf, sub[done:hi], moves[live]))
        new[live, done:hi] = c.reshape(len(live), m, d)
        failed[live, done:hi] = f.reshape(len(live), m)
        done = hi
        if need is not None:
            count = failed.sum(axis=1)
            unsafe = count >= need
            decided = unsafe | (verdict & (count + (n - done) < need))
    return new, failed, unsafe


def _predicted_poms(pf: ParticleFilter, sub: Array, new: Array, use: NDArray[np.bool_]
                    ) -> Array:
    """The POM poses (eq. 9) G(c_new) G(c)^-1 anchor predicted for the rows ``use``
    (K, n) of ``new`` (K, n, 2F) from the subsample ``sub`` (n, 2F): (K, n, 4, 4), NaN
    elsewhere."""
    K, n = use.shape
    out = np.full((K, n, 4, 4), np.nan)
    if not use.any():
        return out
    anchor = pf.anchor.pose if pf.anchor is not None else np.eye(4)
    G0_inv = np.linalg.inv(grasp_frames_of(pf.hand, sub[:, :pf.hand.d_c]))  # (n, 4, 4)
    k_idx, i_idx = np.nonzero(use)
    G1 = grasp_frames_of(pf.hand, new[k_idx, i_idx])
    out[k_idx, i_idx] = G1 @ G0_inv[i_idx] @ anchor
    return out


def _scores(pf: ParticleFilter, sub: Array, moves: Array, frames: int,
            need: int | None = None) -> tuple[Array, NDArray[np.bool_], NDArray[np.bool_]]:
    """The predicted largest joint variance after each move (K,) (inf: unsafe or too
    few steps that hold), with :func:`_propagate`'s failed (K, n) and unsafe (K,)."""
    s = pf.settings
    new, failed, unsafe = _propagate(pf, sub, moves, need)
    K, n = failed.shape
    ok = ~failed
    scored = ~unsafe & (ok.sum(axis=1) >= max(8, n // 4))
    out = np.full(K, np.inf)
    if not scored.any():
        return out, failed, unsafe
    sp, sr = effective_sigmas(s.sigma_p, s.sigma_r, frames, frames)
    use = ok & scored[:, None]
    pred = _predicted_poms(pf, sub, new, use)
    # the candidates with the same number m of steps that hold, stacked: the same
    # per-candidate products (each slice is one BLAS call, as for one candidate alone)
    counts = ok.sum(axis=1)
    for m1 in np.unique(counts[scored]):
        ks = np.flatnonzero(scored & (counts == m1))
        G = len(ks)
        P = pred[ks][ok[ks]].reshape(G, m1, 4, 4)                     # (G, m, 4, 4)
        ref = P[:, 0]
        y = np.concatenate([(P[:, :, :3, 3] - ref[:, None, :3, 3]) / sp,
                            rotvec_from_matrix(np.swapaxes(ref[:, :3, :3], -1, -2)[:, None] @
                                               P[:, :, :3, :3]) / sr], axis=2)
        joints = sub[:, :pf.hand.d_c]
        c = np.broadcast_to(joints, (G, *joints.shape))[ok[ks]].reshape(G, m1, -1)
        yc = y - y.mean(axis=1)[:, None]
        cc = c - c.mean(axis=1)[:, None]
        m = int(m1) - 1
        Cyy = np.swapaxes(yc, 1, 2) @ yc / m + np.eye(6)
        Ccy = np.swapaxes(cc, 1, 2) @ yc / m
        Ccc = np.swapaxes(cc, 1, 2) @ cc / m
        post = Ccc - Ccy @ np.linalg.solve(Cyy, np.swapaxes(Ccy, 1, 2))
        out[ks] = np.max(np.diagonal(post, axis1=1, axis2=2), axis=1)
    return out, failed, unsafe


def failure_fraction(pf: ParticleFilter, moves: Array, n_sub: int = 256) -> Array:
    """The fraction of a weighted particle subsample whose step fails, per move (K,)."""
    return _propagate(pf, _subsample(pf, n_sub), moves)[1].mean(axis=1)


def expected_max_variance(pf: ParticleFilter, moves: Array, frames: int, n_sub: int = 256
                          ) -> tuple[Array, Array]:
    """Predicted largest joint variance after each candidate move (K,), and the fraction
    of particles whose step fails (K,)."""
    score, failed, _ = _scores(pf, _subsample(pf, n_sub), moves, frames)
    return score, failed.mean(axis=1)


def _safe_scores(pf: ParticleFilter, moves: Array, frames: int, n_sub: int,
                 max_fail: float) -> Array:
    """:func:`expected_max_variance` with inf where more than ``max_fail`` of the
    subsample fails (K,); the steps of a move are propagated only until that is
    decided."""
    sub = _subsample(pf, n_sub)
    return _scores(pf, sub, moves, frames, _fails_needed(len(sub), max_fail))[0]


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
    score = _safe_scores(pf, moves, frames, n_sub, 0.5)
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
            s_big = _safe_scores(pf, big, frames, n_sub, 0.0)  # every particle: it holds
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

    def variance_after(cand: Array) -> Array:
        return max_variance_after(pf.hand, fit, cand, s.sigma_p, s.sigma_r, frames)

    best, best_score = None, np.inf
    if seen is not None:                     # every candidate's score, for the view
        for cand, max_fail in sets:
            sub = _subsample(pf, n_sub)      # the particles that judge this set's safety
            score = np.where(_propagate(pf, sub, cand, _fails_needed(len(sub), max_fail))[2],
                             np.inf, variance_after(cand))
            seen.append((cand, score))
            k = int(np.argmin(score))
            if score[k] < best_score:
                best, best_score = cand[k], float(score[k])
    else:
        # the same choice, lazily: the particles' screens first (one subsample per set,
        # drawn in the sets' order), one refinement pass over the moves they leave, then
        # the particles' verdict on the best-scored moves until one holds
        screens = [_Screen(pf, _subsample(pf, n_sub), cand, max_fail)
                   for cand, max_fail in sets]
        todo = [sc.moves[sc.alive] for sc in screens]
        scores = np.split(variance_after(np.concatenate(todo)) if sum(map(len, todo))
                          else np.zeros(0), np.cumsum([len(t) for t in todo])[:-1])
        for sc, score in zip(screens, scores, strict=True):
            k, k_score = sc.best_safe(score, best_score)
            if k is not None and k_score < best_score:
                best, best_score = sc.moves[k], k_score
    if best is None:
        return random_twiddle(rng, u0, u_now, amplitude, window, u_range)
    return best


class _Screen:
    """One candidate set's safety under a weighted particle subsample, decided lazily.

    A move is unsafe when more than ``max_fail`` of the n subsample particles predict
    its step to fail (``need`` failures, :func:`_fails_needed`). When a few failures
    decide it (``need`` <= SCREEN), every move's first SCREEN steps are propagated at
    construction and the moves they rule out are not ``alive``.

    Args:
        sub: (n, 2F [+ 1]) particle vectors (:func:`_subsample`).  moves: (K, F) rad.
    """

    def __init__(self, pf: ParticleFilter, sub: Array, moves: Array, max_fail: float):
        self.pf, self.sub, self.moves = pf, sub, moves
        K, n = len(moves), len(sub)
        self.need = _fails_needed(n, max_fail)
        self.known = np.zeros(K, dtype=np.int64)     # failures among the first `start`
        self.start = 0
        if self.need <= min(SCREEN, n):
            self.start = min(SCREEN, n)
            self.known = _propagate(pf, sub[:self.start], moves)[1].sum(axis=1)
        self.alive = self.known < self.need

    def holds(self, k: int) -> bool:
        """Whether move k is safe (the rest of the subsample propagated as needed)."""
        if self.need > len(self.sub):
            return True
        rest = int(self.need - self.known[k])
        return not _propagate(self.pf, self.sub[self.start:], self.moves[k][None],
                              rest, verdict=True)[2][0]

    def best_safe(self, score_alive: Array, bound: float) -> tuple[int | None, float]:
        """``argmin`` of the scores (score_alive for the alive moves) with inf where
        unsafe, and its score, when that is below ``bound``; else (None, inf). As
        argmin: the first of equal scores, and a safe move's NaN score wins (and is
        no improvement). Only the moves scored below ``bound`` are checked, best
        first, until one holds."""
        score = np.full(len(self.moves), np.inf)
        score[self.alive] = score_alive
        if any(self.holds(int(k)) for k in np.flatnonzero(np.isnan(score))):
            return None, np.inf
        for k in np.argsort(score, kind="stable"):
            if not score[k] < bound:
                break
            if self.holds(int(k)):
                return int(k), float(score[k])
        return None, np.inf
