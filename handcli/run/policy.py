"""The twiddle policy: the safe window and the moves (Sec. 3.3, 6.1).

:func:`twiddle_bounds` and :func:`random_twiddle` are pure: a random finger-motor
increment of up to ``amplitude`` rad per motor that keeps the commanded motor
positions inside a safe window around the grasp's starting positions (and inside the
calibrated safe range when one is given). The active moves (scored by the
information they add) are in :mod:`handcli.run.active`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handcli.errors import InputError
from handcli.settings import setting

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TwiddleSettings:
    """How the twiddles are chosen and sized (``twiddle.*`` in a configuration file).

    The defaults are the ones every published figure uses; docs/estimator.md measures
    the alternatives.
    """

    strategy: str = setting("active", choices=("random", "active"),
                            doc="random moves (the paper) or the most informative one")
    amplitude: float = setting(0.3, lo=0.0, hi=0.5, lo_open=True,
                               doc="largest move per motor and step, rad")
    late_amplitude: float | None = setting(None, lo=0.0, hi=3.0, optional=True,
                                           doc="larger moves once the estimate is sharp, "
                                           "rad (none: twice amplitude; 0: off)")
    window: float | None = setting(None, lo=0.0, hi=3.0, lo_open=True, optional=True,
                                   doc="half-width of the safe window around the grasp's "
                                   "motor positions, rad (none: twice amplitude)")
    max_steps: int = setting(30, lo=1, hi=10_000, integer=True,
                             doc="twiddles at most before the run gives up")
    max_tries: int = setting(20, lo=1, hi=1000, integer=True,
                             doc="moves drawn per step before the step is given up, when "
                             "the hand refuses them")
    refused_shrink: float = setting(0.7, lo=0.0, hi=1.0, lo_open=True,
                                    doc="once half the tries were refused, each further "
                                    "try's amplitude is this fraction of the last's")
    candidates: int = setting(16, lo=1, hi=1000, integer=True,
                              doc="candidate moves scored per step (active)")
    scoring_particles: int = setting(256, lo=8, hi=100_000, integer=True,
                                     doc="particles propagated to score a candidate")
    late_std: float = setting(0.04, lo=0.0, hi=10.0,
                              doc="largest particle std under which larger moves and the "
                              "lookahead may be used, rad")
    late_need: float = setting(0.6, lo=0.0, hi=1e9,
                               doc="larger moves are scored when the best small move is "
                               "predicted to leave more than this fraction of the variance")
    lookahead: bool = setting(True, doc="score moves by the refinement's predicted "
                              "variance once the particles agree")
    frames: str = setting("all", choices=("all", "first"),
                          doc="every settled frame of a step (SE(3) mean) or only the first")

    def late(self) -> float:
        """The larger moves' amplitude, rad (0: off)."""
        return 2.0 * self.amplitude if self.late_amplitude is None else self.late_amplitude

    def half_window(self) -> float:
        """The safe window's half-width, rad."""
        return 2.0 * self.amplitude if self.window is None else self.window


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
                   u_range: ArrayLike | None = None, n: int | None = None) -> Array:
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
        n: draw n moves at once, (n, F): the same numbers as n calls in a row.
    Returns:
        du: (F,) increments, rad; ``|du| <= amplitude`` and ``u_now + du`` in bounds.
    """
    if not (np.isfinite(amplitude) and amplitude > 0):
        raise InputError(f"twiddle amplitude: expected a value > 0 rad, found {amplitude}")
    u_now = np.asarray(u_now, dtype=float)
    lo, hi = twiddle_bounds(u0, 2.0 * amplitude if window is None else window, u_range)
    d_lo = np.maximum(-amplitude, lo - u_now)
    d_hi = np.minimum(amplitude, hi - u_now)
    x = rng.uniform(0.0, 1.0, u_now.shape if n is None else (n, *u_now.shape))
    du = d_lo + x * (d_hi - d_lo)
    # outside the bounds (d_lo > d_hi): step back toward them, at most amplitude
    below, above = u_now < lo, u_now > hi
    du = np.where(below, np.minimum(lo - u_now, amplitude), du)
    du = np.where(above, np.maximum(hi - u_now, -amplitude), du)
    # float rounding must not carry u_now + du a hair outside
    inside = ~(below | above)
    du = np.where(inside, np.clip(u_now + du, lo, hi) - u_now, du)
    return np.clip(du, -amplitude, amplitude)
