"""Compile the numerical kernels once, up front (numba caches them beside the source).

The first call of each compiled kernel costs seconds to minutes of compilation on a
2-core machine; afterwards numba loads it from its cache. :func:`warm_up` runs one
short online estimate on each shipped hand in the model world, which calls every
kernel an estimate, a track or a write uses (Gamma for three and two fingers, the
grasp frames, the likelihood, the SMC core's weights, tempering, resampling and
shrinkage moves, the refinement and the bound), so that no later measured step, and
no test under a per-test time limit, pays for compiling.
"""

from __future__ import annotations

import time

import numpy as np

from handcli.description import load_hand
from handcli.estimation.filter import FilterSettings
from handcli.estimation.tracking import warm_up as warm_up_tracker
from handcli.model.compliance import compliant_gamma, equilibrium_tension
from handcli.model.grasps import sample_grasps
from handcli.run.online import estimate_online
from handcli.run.policy import TwiddleSettings
from handcli.run.recorder import NullRecorder
from handcli.sim.world import SimWorld


def warm_up(hands: tuple[str, ...] = ("model_o", "t42"), elastic: bool = False) -> float:
    """Run every kernel once on small inputs; returns the seconds it took.

    ``elastic`` also compiles the elastic-tendon Gamma (:func:`warm_up_elastic`), which
    an estimate uses only with a finite ``estimation.tendon_stiffness``.
    """
    t0 = time.perf_counter()
    if elastic:
        warm_up_elastic(hands)
    for name in hands:
        hand = load_hand(name)
        warm_up_tracker(hand)
        world = SimWorld(hand, seed=0)
        estimate_online(world, FilterSettings(n_particles=200), np.random.default_rng(0),
                        NullRecorder(), twiddle=TwiddleSettings(max_steps=4))
    return time.perf_counter() - t0


def warm_up_elastic(hands: tuple[str, ...] = ("model_o", "t42")) -> float:
    """Run the elastic-tendon kernels (:mod:`handcli.model.compliance`) once; returns
    the seconds it took. Their kernels are not those of the rest of :func:`warm_up`, so
    a second process can compile them at the same time."""
    t0 = time.perf_counter()
    for name in hands:
        hand = load_hand(name)
        grasps = sample_grasps(hand, np.random.default_rng(0), 4)
        compliant_gamma(hand, grasps, np.full(hand.n_fingers, 0.05), 2.0e5)
        equilibrium_tension(hand, grasps)
    return time.perf_counter() - t0
