"""The solver settings of Gamma (eq. 7): one home for the rigid motion model of
:mod:`handcli.model.motion` and the elastic one of :mod:`handcli.model.compliance`."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GammaOptions:
    """Solver settings for :func:`gamma`.

    max_iter: Newton iterations at most.
    tol_h: convergence when every rigidity residual is below this, m (before the
        last Newton step).
    tol_x: and the last Newton step below this, rad. Newton converges quadratically
        here, so the error after that step is of the order of its square: 1e-6 leaves
        about 1e-12 rad (measured 1.5e-12 against 1e-11 and 1e-10 m, with one Newton
        iteration fewer: 1.1-1.15x faster on 10,000 Model O or 1,000 T42 particles).
    max_joint_step: one solve moving any joint by more than this (rad) is flagged as a
        jump to another branch of the constraint set. A continuation (below) checks
        each of its parts, not the whole path: a 0.6 rad motor move can turn a joint
        by more than 0.6 rad along a path without a jump.
    min_pivot: a Jacobian whose |det| (normalised) is below this is flagged singular.
    limit_slack: joint limits may be exceeded by this much (rad) before flagging.
    max_newton_step: largest change of any joint in one Newton iteration, rad (a trust
        region that keeps the iteration on the branch it started on).
    continuation_curvature, substeps: a particle whose step failed, or whose solution
        lies more than continuation_curvature (rad) from the first Newton step's
        tangent prediction, is solved again by continuation, the move split into
        ``substeps`` equal parts, so that it follows the branch of solutions the hand
        follows as the motor turns (near singular grasps, a single Newton solve can
        land on another root of eq. 6). ``substeps <= 1`` turns every re-solve off
        (this one and the one below).
    check_minimum, min_reduced_hessian, tol_stationary, minimum_substeps: two fingers
        only (the three-finger system is square: nothing to check). With kdiag =
        k_p + (r_p/r_d)^2 k_d, the springs' curvature: a solution whose reduced Hessian
        of the Lagrangian on the constraint tangent is at most min_reduced_hessian *
        kdiag, or whose energy gradient along that tangent exceeds tol_stationary *
        kdiag (N m; what a 1e-6 rad error leaves), is not a minimum; it is solved
        again from c_prev with the move split into each number of parts of
        minimum_substeps in turn (Newton with the tangent curvature made positive and
        least-squares multipliers, every part checked), and failed if none reaches a
        minimum.
        ``check_minimum=False``: no test (the solver as it was before the test).
    path_part: two fingers only: a move whose largest motor increment exceeds this
        (rad) is followed along its path, in the fewest equal parts of at most this
        size, each solved as above: the hand follows the path as the motor turns, and
        on a two-finger grasp one solve of a large move can land on another minimum of
        the energy (18 of 2,381 seeded T42 grasps of the thin cuboid with moves up to
        0.6 rad, 0.1-0.3 rad from the path's end; none with parts of 0.2 rad or less).
        0: one solve of the whole move.
    """

    max_iter: int = 20
    tol_h: float = 1e-7
    tol_x: float = 1e-6
    max_joint_step: float = 0.6
    min_pivot: float = 1e-9
    limit_slack: float = 1e-9
    max_newton_step: float = 0.15
    continuation_curvature: float = 0.1
    substeps: int = 8
    check_minimum: bool = True
    min_reduced_hessian: float = 1e-9
    tol_stationary: float = 1e-6
    minimum_substeps: tuple[int, ...] = (2, 4, 8)
    path_part: float = 0.15


DEFAULT_OPTIONS = GammaOptions()
