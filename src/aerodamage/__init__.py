"""aerodamage: aeroelastic behaviour of composite plates subject to damage growth.

Implements Strganac & Kim, "Aeroelastic Behavior of Composite Plates Subject to Damage
Growth" (J. Aircraft): Kirchhoff laminated plates with ply-level matrix-cracking damage
(Talreja internal state variable), linear piston-theory aerodynamics, and flutter analysis.

The package works on small dense matrices (tens to hundreds of rows), for which a
multi-threaded BLAS only adds overhead and, on a loaded machine, oversubscribes the cores
(measurements in benchmarks/RESULTS.md). Importing aerodamage before numpy therefore defaults
the BLAS libraries to one thread; set OPENBLAS_NUM_THREADS / OMP_NUM_THREADS yourself to
override.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
