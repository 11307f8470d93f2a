"""What the compiled (numba) kernels share: one compiled loop per kernel, run over
row ranges on a few threads, and a start-up of numba that does not import scipy.

Why one compiled loop per kernel (not a serial and a ``parallel=True`` pair): numba
compiles each variant and each argument signature on first use, and a ``prange``
variant of the Gamma kernel took about 4x the compile time of the plain loop (measured
with an empty cache on the 2-core machine: 51-59 s against 14-15 s of CPU time per
signature), so the first run after install spent most of its time compiling a second
copy of the same maths. Each kernel is instead one plain loop over a row range
``[lo, hi)``, compiled with ``nogil=True``; :func:`run_rows` splits a large batch into
one range per core and runs them on Python threads (the loop releases the GIL), and
runs a small batch (tracking, the controller, the refinement, the simulated world) on
the calling thread, with no thread hand-off at all. Every particle is computed by the
same machine code whichever thread runs it, so the results do not depend on the split.

Why the arrays are made writable (:func:`writable`): numba compiles a separate
signature for a read-only array (``np.broadcast_to`` returns one), which doubled the
compile time of the Gamma kernel.

Why scipy is kept out of numba's start-up (:func:`_start_without_scipy`): the first
compile or cache load in a process initialises numba's CPU target, whose numpy support
checks for a BLAS by importing ``scipy.linalg`` (about 0.3 s of CPU on this machine,
most of numba's start-up, for a check none of handcli's kernels needs: they call no
BLAS routine). The check runs once with that import blocked, then the flag it sets is
put back as it would have been, so code compiled later in the process is unaffected.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import types
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from concurrent.futures import ThreadPoolExecutor

PARALLEL_MIN = 2000
"""Batches of at least this many rows are split over the cores (fewer: one thread).
The rows' work is 0.1-0.4 us each; below a few thousand the hand-off to another thread
(tens of us, milliseconds on a loaded machine) costs more than it saves."""

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _forget_pool_in_child() -> None:
    """A forked child has none of its parent's threads: the parent's executor would take
    its work and never run it. The child starts its own on its first large batch."""
    global _pool, _pool_lock
    _pool = None
    _pool_lock = threading.Lock()


os.register_at_fork(after_in_child=_forget_pool_in_child)


def n_threads() -> int:
    """Threads a large batch is split over: numba's thread count (``NUMBA_NUM_THREADS``,
    default the number of cores)."""
    from numba import config

    return max(1, int(config.NUMBA_NUM_THREADS))


def _executor(n: int) -> ThreadPoolExecutor:
    from concurrent.futures import ThreadPoolExecutor

    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=max(1, n - 1),
                                       thread_name_prefix="handcli-kernel")
        return _pool


def run_rows(kernel: Callable[..., Any], M: int, *args: Any, start: int = 0) -> None:
    """``kernel(lo, hi, *args)`` over the rows ``[start, start + M)``: on the calling
    thread for M < :data:`PARALLEL_MIN`, otherwise split into one contiguous range per
    thread (the first range on the calling thread). The kernel writes its outputs into
    arrays among ``args``; each row's output depends only on that row's inputs."""
    n = n_threads() if M >= PARALLEL_MIN else 1
    if n <= 1:
        kernel(start, start + M, *args)
        return
    bounds = [start + M * i // n for i in range(n + 1)]
    pool = _executor(n)
    futures = [pool.submit(kernel, bounds[i], bounds[i + 1], *args) for i in range(1, n)]
    try:
        kernel(bounds[0], bounds[1], *args)
    finally:
        for f in futures:
            f.result()


_SCALARS = frozenset({float, int, bool})


def writable(a: Any) -> Any:
    """a itself, or a writable copy of a read-only array (one compiled signature)."""
    if a.__class__ in _SCALARS:      # the kernels' many scalar settings: nothing to check
        return a
    flags = getattr(a, "flags", None)
    if flags is not None and not flags.writeable:
        return a.copy()
    return a


def named_copy(fn: types.FunctionType, suffix: str) -> types.FunctionType:
    """The same Python function under another name. numba's on-disk cache is keyed by
    the function's qualified name and not by the compile options, so two dispatchers
    of one function would share cache entries: each needs a name of its own."""
    g = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix,
                           fn.__defaults__, fn.__closure__)
    g.__qualname__ = fn.__qualname__ + suffix
    g.__doc__ = fn.__doc__
    return g


def _start_without_scipy() -> None:
    """Initialise numba's CPU target now, with ``scipy.linalg`` kept out of its BLAS
    check when nothing has imported it yet (see the module docstring)."""
    from numba.core.registry import cpu_target

    blocked = "scipy.linalg" not in sys.modules and "scipy.linalg.cython_blas" \
        not in sys.modules
    if blocked:
        sys.modules["scipy.linalg.cython_blas"] = None  # type: ignore[assignment]
    try:
        cpu_target.target_context.refresh()
    finally:
        if blocked:
            del sys.modules["scipy.linalg.cython_blas"]
    if blocked:
        arraymath = sys.modules.get("numba.np.arraymath")
        if arraymath is not None and not getattr(arraymath, "_HAVE_BLAS", True):
            # as numba would have found it: np.dot and friends import scipy when
            # they are first compiled, as before
            import importlib.util

            arraymath._HAVE_BLAS = importlib.util.find_spec("scipy") is not None


def _cache_saves_best_effort() -> None:
    """Make a failure to save a compiled kernel to numba's on-disk cache (a full disk,
    a file size limit, a read-only cache folder) cost only the cache: the kernel was
    compiled and runs from memory, and the next run compiles it again. numba lets the
    ``OSError`` of the cache write escape from the call that compiled the kernel, so a
    full disk on the first run after install was an "internal error" (exit 1) in the
    middle of the work instead of exit 7 naming the output that could not be written.
    numba removes its own temporary cache file when the write fails."""
    from numba.core import caching

    save = caching.Cache.save_overload
    if getattr(save, "_handcli_best_effort", False):
        return

    def save_overload(self: Any, sig: Any, data: Any) -> None:
        try:
            save(self, sig, data)
        except OSError:
            _cache_failed.append(True)

    save_overload._handcli_best_effort = True  # type: ignore[attr-defined]
    caching.Cache.save_overload = save_overload  # type: ignore[method-assign]


_started = False
_cache_failed: list[bool] = []
"""Not empty once a compiled kernel could not be saved to numba's cache."""


def start() -> None:
    """Initialise numba once per process before the first kernel is compiled or
    loaded from the cache (cheap after the first call); a cache that cannot be
    written is no error (:func:`_cache_saves_best_effort`)."""
    global _started
    if not _started:
        _started = True
        _cache_saves_best_effort()
        _start_without_scipy()


_note: dict[str, Any] = {"on": False, "said": False, "about": "", "depth": 0,
                         "t0": 0.0, "total_s": 0.0}


def _compile_started(event: Any) -> None:
    """On the first compile (a kernel missing from the cache), say on stderr what is
    happening and about how long it takes; at exit, how long compiling took (the sum of
    the outermost compiles, not the run). Loading a cached kernel is no compile and says
    nothing."""
    if not _note["on"]:
        return
    if _note["depth"] == 0:
        _note["t0"] = time.perf_counter()
    _note["depth"] += 1
    if _note["said"]:
        return
    import atexit

    _note["said"] = True
    print(f"handcli: compiling the numerical kernels once ({_note['about']}); later "
          "runs load them from numba's cache...", file=sys.stderr, flush=True)
    atexit.register(_said_done)


def _compile_ended(event: Any) -> None:
    if not _note["on"] or _note["depth"] == 0:
        return
    _note["depth"] -= 1
    if _note["depth"] == 0:
        _note["total_s"] += time.perf_counter() - _note["t0"]


def _said_done() -> None:
    if _cache_failed:
        print(f"handcli: the kernels were compiled in {_note['total_s']:.0f} s; numba's "
              "cache could not be written, so the next run compiles them again",
              file=sys.stderr, flush=True)
        return
    print(f"handcli: the kernels were compiled in {_note['total_s']:.0f} s, once",
          file=sys.stderr, flush=True)


def announce_compiles(about: str) -> None:
    """From now on in this process, the first kernel that numba has to compile (not
    load from its cache) prints a note on stderr: ``about`` says how long to expect
    (e.g. "about 15 s on a quiet 2-core machine")."""
    from numba.core import event

    class _Note(event.Listener):
        def on_start(self, e: Any) -> None:
            _compile_started(e)

        def on_end(self, e: Any) -> None:
            _compile_ended(e)

    _note["about"] = about
    if not _note["on"]:
        _note["on"] = True
        event.register("numba:compile", _Note())
