"""Where in the plane to write: the offset that the model predicts the hand can reach.

A three-motor hand moves its object over a small patch around each grasp, bounded by
joint limits (the Model O's distal joints at 0 and 1.27 rad) and the safe motor
window; a 12 mm letter centred on the POM often runs off that patch on one side while
there is room on the other. :func:`place_in_workspace` tries in-plane offsets of the
whole path on a grid, nearest to the POM first, and for each one predicts the path on
the model from the current estimate: :func:`~handcli.control.controller.predict_reach`
waypoint after waypoint, each starting where the previous rollout ended (a waypoint
predicted unreachable is skipped, as the write session skips it). It keeps the first
offset with the most waypoints predicted within the tolerance, preferring paths that keep their
predicted configurations at least 0.1 rad from the joint limits (the real hand is
not the model); an offset with every waypoint reachable and that margin ends the
search.

Pure model computation: nothing moves. The prediction is the same one the session
makes before each waypoint, so it is as good as the estimate and the model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from handcli.control.controller import DEFAULT_CONTROL, ControlSettings, predict_reach
from handcli.model.hand import HandModel

Array = NDArray[np.float64]

DEFAULT_REACH_MM = 6.0      # offsets up to this far from the POM, per in-plane axis
DEFAULT_STEP_MM = 2.0       # grid spacing
DEFAULT_MARGIN = 0.1        # rad from the joint limits that counts as enough


@dataclass
class Placement:
    """The chosen offset.

    offset_2d: (2,) letter-plane offset of the whole path, m ((0, 0) = centred on the POM).
    waypoints: (n, 3) the placed waypoints in the hand frame, m.
    reachable: how many of them the model predicts reached (within tol) there.
    reachable_centred: the same count with no offset (the first candidate).
    candidates: offsets tried.
    margin: the predicted path's smallest joint-limit margin, rad (capped at the
        search's enough_margin).
    reasons: why the waypoints predicted unreachable there are (one per waypoint).
    """

    offset_2d: Array
    waypoints: Array
    reachable: int
    reachable_centred: int
    candidates: int
    margin: float
    reasons: list[str] = field(default_factory=list)


def offset_grid(reach_mm: float = DEFAULT_REACH_MM, step_mm: float = DEFAULT_STEP_MM
                ) -> Array:
    """(K, 2) offsets, m, on a square grid of ``step_mm`` within +-``reach_mm``, sorted
    by distance from (0, 0) (ties by angle, so the order is deterministic)."""
    if not (reach_mm >= 0 and step_mm > 0):
        raise ValueError(f"offset grid: expected reach >= 0 and step > 0 mm, found "
                         f"{reach_mm}, {step_mm}")
    k = int(np.floor(reach_mm / step_mm + 1e-9))
    ax = np.arange(-k, k + 1) * step_mm * 1e-3
    g = np.array(np.meshgrid(ax, ax, indexing="ij")).reshape(2, -1).T
    order = np.lexsort((np.arctan2(g[:, 1], g[:, 0]), np.round(np.hypot(g[:, 0], g[:, 1]),
                                                                 12)))
    return g[order]


def limit_margin(hand: HandModel, c: Array) -> float:
    """Smallest distance, rad, of any joint of c (2F,) to its limits (negative outside)."""
    kind = np.tile([0, 1], hand.n_fingers)
    lo, hi = hand.limits[kind, 0], hand.limits[kind, 1]
    c = np.asarray(c, float)
    return float(np.min(np.minimum(c - lo, hi - c)))


def predict_path(hand: HandModel, c: Array, pom_in_hand: Array, waypoints: Array, u: Array,
                 safe_window: tuple[Array, Array], *,
                 settings: ControlSettings = DEFAULT_CONTROL
                 ) -> tuple[NDArray[np.bool_], NDArray[np.bool_], float]:
    """Predictions for translation waypoints (n, 3) visited in order.

    Each waypoint's rollout (:func:`~handcli.control.controller.predict_reach` with
    ``settings``) starts where the previous attempted one's ended; one the session
    would skip (predicted beyond ``settings.unreachable_factor * settings.tol``) leaves
    the state unchanged, as the session moves nothing for it.

    Returns:
        attempted (n,): the session would try it (the rollout ends within the band);
        within_tol (n,): the rollout ends within tol (the waypoint would be reached);
        margin: the smallest joint-limit margin of the predicted configurations, rad.
    """
    attempted, within, margin, _ = _predict_path(hand, c, pom_in_hand, waypoints, u,
                                                 safe_window, settings)
    return attempted, within, margin


def _predict_path(hand: HandModel, c: Array, pom_in_hand: Array, waypoints: Array, u: Array,
                  safe_window: tuple[Array, Array], settings: ControlSettings
                  ) -> tuple[NDArray[np.bool_], NDArray[np.bool_], float, list[str]]:
    """:func:`predict_path` and the reasons of the waypoints predicted unreachable."""
    n = len(waypoints)
    attempted, within = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    state = (np.asarray(c, float), np.asarray(pom_in_hand, float), np.asarray(u, float))
    margin = limit_margin(hand, state[0])
    reasons: list[str] = []
    for i, w in enumerate(np.asarray(waypoints, float)):
        p = predict_reach(hand, state[0], state[1], w, state[2], safe_window,
                          settings=settings)
        attempted[i], within[i] = p.reachable, p.error_m <= settings.tol
        if not p.reachable:
            reasons.append(p.reason)
        if p.reachable and p.end is not None:
            state = p.end
            margin = min(margin, limit_margin(hand, state[0]))
    return attempted, within, margin, reasons


def place_in_workspace(hand: HandModel, c: Array, pom_in_hand: Array, u: Array,
                       safe_window: tuple[Array, Array], lay: Callable[[Array], Array],
                       offsets: Array | None = None, *,
                       settings: ControlSettings = DEFAULT_CONTROL,
                       enough_margin: float = DEFAULT_MARGIN) -> Placement:
    """Choose the in-plane offset of a path with the most predicted-reachable waypoints.

    Args:
        c: (2F,) configuration estimate, rad.  pom_in_hand: (4, 4) perceived POM.
        u: (F,) absolute finger-motor positions, rad.
        safe_window: (lo (F,), hi (F,)) absolute motor limits, rad.
        lay: offset (2,) m -> (n, 3) waypoints in the hand frame (the path laid in its
            plane with that offset).
        offsets: (K, 2) candidates, m, tried in order (default :func:`offset_grid`).
        settings: the controller's settings, as the session's reachability check
            uses them (tol, unreachable_factor and the step's).
        enough_margin: rad; between candidates reaching as many waypoints, the one
            whose predicted configurations stay farther from the joint limits wins, up
            to this margin (the real hand differs from the model, and a waypoint
            predicted at 0.01 rad from a limit is often refused when it comes).
    Returns:
        :class:`Placement`: the first candidate (nearest the POM) with the most
        predicted-reachable waypoints and, among those, the largest margin up to
        ``enough_margin``; the search ends at the first with all of them and that
        margin.
    """
    cands = offset_grid() if offsets is None else np.asarray(offsets, float)
    if cands.ndim != 2 or cands.shape[1] != 2 or len(cands) == 0:
        raise ValueError(f"offsets: expected shape (K, 2) with K >= 1, found {cands.shape}")
    best: Placement | None = None
    first = -1
    for k, off in enumerate(cands):
        W = lay(off)
        _, ok, margin, reasons = _predict_path(hand, c, pom_in_hand, W, u, safe_window,
                                               settings)
        n_ok, margin = int(ok.sum()), min(margin, enough_margin)
        if k == 0:
            first = n_ok
        if best is None or (n_ok, margin) > (best.reachable, best.margin):
            best = Placement(off.copy(), W, n_ok, first, 0, margin, reasons)
        if (n_ok, margin) == (len(W), enough_margin):
            break
    assert best is not None
    best.candidates = k + 1
    return best
