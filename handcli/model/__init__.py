"""The hand-object model: pure, batched numpy (and numba kernels), no I/O."""

import os as _os

# numba's parallel loops run on the OpenMP layer (numba's default choice when no TBB is
# installed): the only one that split the work over both cores here (the work-queue
# layer measured no faster than one thread). OpenMP's threads sleep when idle instead
# of spin-waiting, which on a loaded 2-core machine made every parallel call several
# times slower. Settings made by the user win.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
