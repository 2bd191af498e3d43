"""planning_core package.

Threads are set here, once, for every user of the library (CLI, service workers, scripts): one
BLAS/OpenMP thread unless the caller chose otherwise. The planner's matrices are small, and
OpenBLAS's default spinning threads only compete with it (and with other workers) for the cores
(STO was 5-10x slower on a 2-core machine). The variables take effect only if numpy is not
loaded yet, which is the case whenever planning_core is imported first.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
