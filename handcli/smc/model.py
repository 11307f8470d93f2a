"""What the SMC core asks of a model: the particle state bundle and the model protocol.

The state is a bundle of arrays (a dict of name -> (M, ...) array, every entry with one
row per particle). The core never looks inside it except through the model: it selects
rows (:func:`take`) and reads and replaces the Euclidean vector the kernels act on
(:meth:`StateSpaceModel.vector`, :meth:`StateSpaceModel.with_vector`). Anything else a
particle must carry (a model's per-particle memory, a cache) is just another entry,
so resampling and moving particles keep it consistent without the core knowing of it.

Shared, non-particle state (a reference observation, say) lives in the model object;
the core tells the model when an observation was assimilated (:meth:`accept`) or when
a step went without one (:meth:`skip`).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from handcli.errors import InputError

Array = NDArray[np.float64]
State = dict[str, np.ndarray]
"""A particle state bundle: name -> (M, ...) array, one row per particle."""


def n_particles(state: State) -> int:
    """M, the number of rows every entry of ``state`` shares."""
    sizes = {len(v) for v in state.values()}
    if len(sizes) != 1:
        raise InputError(f"state: expected entries with one common number of rows, found "
                         f"{ {k: len(v) for k, v in state.items()} }")
    return sizes.pop()


def take(state: State, idx: NDArray[np.int64]) -> State:
    """The bundle of rows ``idx`` (n,) of every entry (copies)."""
    return {k: v[idx] for k, v in state.items()}


class StateSpaceModel(Protocol):
    """A state-space model as :class:`~handcli.smc.sampler.TemperedSMC` drives it.

    The tempered stages move the particles before the propagation and propagate them
    again (resample-move on the previous state), so the core is exact (up to Monte
    Carlo error) when :meth:`propagate` is a deterministic function of the state (and
    of ``guide``'s warm start, which must not change the result beyond round-off).
    Transition noise belongs in the sampler's ``jitter_std`` (added to the vector at the
    end of each step: the next transition's noise) or in the state itself.

    Optional members, looked up with ``getattr``: ``residual_chi2(ll)``, the squared
    normalised residual behind a log-likelihood when the likelihood is not Gaussian
    (the gate's statistic; -2 ll without it), and ``learns_from_innovations`` with
    ``innovation(prev, new, idx, obs)``.
    """

    def vector(self, state: State) -> Array:
        """(M, d) the Euclidean coordinates the kernels move (means, covariances,
        shrinkage, jitter and re-inflation act on these)."""
        ...

    def with_vector(self, state: State, idx: NDArray[np.int64] | None, x: Array) -> State:
        """The state whose vector is x (n, d), row i descended from ``state``'s row
        ``idx[i]`` (idx None: from row i): the other entries follow the move."""
        ...

    def restart(self, x: Array) -> State:
        """A state at vector x (M, d) without memory of its past (re-inflation)."""
        ...

    def propagate(self, state: State, control: Any, rng: np.random.Generator,
                  guide: tuple[State, State, NDArray[np.int64]] | None = None
                  ) -> tuple[State, NDArray[np.bool_]]:
        """The transition for ``control``: (new state, failed (M,)). A failed row gets
        weight zero. ``guide`` = (before, after, idx): the rows descend from
        ``before[idx]``, whose propagation gave ``after[idx]`` (a warm start)."""
        ...

    def log_likelihood(self, prev: State, new: State, obs: Any) -> Array | None:
        """(M,) log p(obs | new) up to a constant, or None when ``obs`` carries no
        likelihood for this model (then it is accepted without weighting)."""
        ...

    def gate_share(self, obs: Any) -> float:
        """Factor in (0, 1] on the best particle's squared normalised residual (-2 max
        log-likelihood) before the gate compares it with its chi^2 (the share of the
        residual the noise alone accounts for)."""
        ...

    def gate_residuals(self, prev: State, new: State, idx: NDArray[np.int64], obs: Any
                       ) -> Array:
        """(n, k) residuals of ``obs`` against rows ``idx``' predictions, whitened by
        the observation noise (the gate's predictive test)."""
        ...

    def accept(self, state: State, obs: Any) -> State:
        """``obs`` was assimilated (or taken as the reference): the state after it."""
        ...

    def skip(self, state: State) -> State:
        """The step went without an observation (none, or the gate refused it)."""
        ...
