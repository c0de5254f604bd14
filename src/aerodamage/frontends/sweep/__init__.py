"""Parameter studies at scale: Dask-distributed sweeps of flutter and damage evolution.

A sweep is a list of points -- operating λ̄ x layups x material samples (:mod:`.points`) --
each computed by a backend into one row of results (:mod:`.backends`: the library, or the
FMU under FMPy), run serially or on a Dask cluster (:mod:`.cluster`), every row written to a
CSV or parquet file the moment it arrives so that an interrupted sweep resumes where it
stopped (:mod:`.store`), and drawn at the end (:mod:`.figures`). :func:`run_sweep`
(:mod:`.run`) ties them together::

    pts = points(case, [19.8, 20.0, 20.2], layup_angles=[0, 15], samples=4,
                 scatter={"E2": 0.05, "k": 0.2})
    summary = run_sweep(pts, "out/sweep.csv", n_workers=2)
    plot_results(read_results("out/sweep.csv"), "out/sweep.csv")

Design allowables under material scatter (one allowable search per material sample, their
B-basis value) run through the same machinery (:mod:`.allowables`). The command lines are
``aerodamage sweep`` and ``aerodamage allowable`` (``frontends.cli``). Heavy imports (dask, fmpy,
pyarrow, matplotlib) happen inside the functions that need them.
"""

from .allowables import (
    ALLOWABLE_COLUMNS,
    AllowablePoint,
    AllowableStatistics,
    allowable_plot_path,
    allowable_points,
    allowable_statistics,
    plot_allowables,
    run_allowable,
)
from .backends import fmu_start_values, run_point, run_point_fmu
from .cluster import local_cluster
from .figures import plot_paths, plot_results
from .points import (
    BACKENDS,
    COLUMN_NAMES,
    COLUMNS,
    DEFAULT_FMU,
    DEFAULT_MAX_CYCLES,
    MODE_COLUMNS,
    RUN_COLUMNS,
    SCATTER_KEYS,
    FmuOptions,
    SweepPoint,
    fmu_options,
    points,
    scatter_factors,
)
from .run import SweepSummary, run_sweep
from .store import SUFFIXES, read_results

__all__ = [
    "ALLOWABLE_COLUMNS",
    "BACKENDS",
    "COLUMNS",
    "COLUMN_NAMES",
    "AllowablePoint",
    "AllowableStatistics",
    "DEFAULT_FMU",
    "DEFAULT_MAX_CYCLES",
    "MODE_COLUMNS",
    "RUN_COLUMNS",
    "SCATTER_KEYS",
    "SUFFIXES",
    "FmuOptions",
    "SweepPoint",
    "SweepSummary",
    "allowable_plot_path",
    "allowable_points",
    "allowable_statistics",
    "fmu_options",
    "fmu_start_values",
    "local_cluster",
    "plot_paths",
    "plot_results",
    "plot_allowables",
    "points",
    "read_results",
    "run_allowable",
    "run_point",
    "run_point_fmu",
    "run_sweep",
    "scatter_factors",
]
