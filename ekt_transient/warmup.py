"""The Numba cache of the compiled kernels: is it warm, where is it, and compiling ahead.

The first run on a machine compiles the kernels (about 20-30 s on 2 cores) and Numba
caches the machine code, next to the source in ``ekt_transient/__pycache__`` or under
``NUMBA_CACHE_DIR`` when that is set; later runs load it in well under a second.  The
command line says so before a run that will compile (:func:`notice_if_cold`), and
``ekt check --compile`` compiles ahead (:func:`compile_kernels`).

A job's cache is cold when the cache index of one of its entry points is missing or stale
(its source changed, another Numba): the index is what Numba itself reads before it
decides to compile.
"""
from __future__ import annotations

import sys
import time

# The entry points (``_numba.jit``) each job calls: what a run of it compiles when the
# cache is cold (each list read off an empty NUMBA_CACHE_DIR after one run of the job).
# The coloured finite-difference Jacobians are the tests' oracle and no job's.
_BANDED = ("banded.band_factor_into", "banded.band_solve")
_STEADY = ("kernels.cell_pressure", "kernels.nu_of_pressure",
           "jacobian.steady_residual_jacobian", "pseudotime.scaled_norms") + _BANDED
_PHYSICAL = ("kernels.cell_pressure", "kernels.nu_of_pressure", "kernels.evaluate",
             "kernels.physical_rhs", "kernels.physical_diagnostics",
             "kernels.physical_admissible", "kernels.physical_error_weights",
             "jacobian.physical_rhs_jacobian", "banded.chord_update",
             "bdf2.bdf2_history_and_predictor", "banded.step_error_norm") + _BANDED
_BVP = ("bvp.rhs_coll", "bvp.rhs_bed", "bvp.in_domain")
JOBS = {"steady": _STEADY, "sweep": _STEADY, "branch": _STEADY + ("jacobian.physical_rhs_jacobian",),
        "run": _PHYSICAL, "bvp": _BVP, "all": _STEADY + _PHYSICAL + _BVP}


def entry_points(*jobs: str) -> list:
    """The Numba dispatchers that ``jobs`` (keys of :data:`JOBS`; default all) call."""
    import importlib

    found = {}
    for name in (n for job in jobs or ("all",) for n in JOBS[job]):
        module, attr = name.split(".")
        found[name] = getattr(importlib.import_module(f"ekt_transient.{module}"), attr)
    return list(found.values())


def _index_is_warm(dispatcher) -> bool:
    # Numba has no public way to ask whether a dispatcher's cache holds a usable entry
    # without compiling or loading it; its cache's own index check is the one private
    # name read here (and nowhere else), with a fallback for a Numba that moved it
    try:   # Numba's own check: the index exists and matches the source and the version
        return bool(dispatcher._cache._cache_file._load_index())
    except AttributeError:   # another Numba: fall back to the index file being there
        import os

        path = getattr(getattr(getattr(dispatcher, "_cache", None), "_cache_file", None),
                       "_index_path", None)
        return path is not None and os.path.exists(path)


def is_cold(*jobs: str) -> bool:
    """Will ``jobs`` compile kernels (some entry point has no usable cache entry)?"""
    return not all(_index_is_warm(d) for d in entry_points(*jobs))


def cache_dir() -> str:
    """Where Numba keeps this package's compiled kernels."""
    return str(entry_points("steady")[0]._cache._cache_path)


def notice_if_cold(*jobs: str, quiet: bool = False, stream=None,
                   compile_all: bool = False) -> bool:
    """Say on stderr that ``jobs`` are about to compile kernels, if they are; with
    ``compile_all``, compile every job's kernels then (:func:`compile_kernels`), so that
    the notice's "once" holds: each job has its own entry points, and compiling only the
    ones a job needs left ``ekt run`` and ``ekt bvp`` to compile (and say so) again after
    ``ekt steady``.  Returns whether it said so."""
    if not is_cold(*jobs):
        return False
    if not quiet:
        print("ekt: compiling the numerical kernels of every command for this machine, once"
              f" (about 20-30 s on 2 cores); they are cached in {cache_dir()} and later runs"
              " start in under a second ('ekt check --compile' compiles them ahead)",
              file=stream or sys.stderr, flush=True)
    if compile_all:
        compile_kernels()
    return not quiet


def compile_kernels() -> float:
    """Compile every kernel the jobs use, by solving small cases (a steady state, a short
    physical-time run, a BVP); returns the seconds it took."""
    from .bvp import solve_bvp_case
    from .case import paper_case
    from .controller import run_history
    from .routes import solve_steady

    start = time.perf_counter()
    case = paper_case(25.0, 30.0, 30.0)
    steady = solve_steady(case, cells=100)
    run_history(case, 1.0, snapshots=2, cells=20)
    solve_bvp_case(case, guess=steady)
    return time.perf_counter() - start
