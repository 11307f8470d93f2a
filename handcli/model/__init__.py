"""The hand-object model: pure, batched numpy (and numba kernels), no I/O."""

import os as _os

# numba's parallel loops: the work-queue layer does not spin-wait between launches, which
# on a loaded 2-core machine made the OpenMP layer several times slower (measured in
# benchmarks/bench_motion.py); an explicit setting by the user wins.
_os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")
