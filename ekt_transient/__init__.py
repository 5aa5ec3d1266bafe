"""ekt_transient: Extended Kinetic Theory of granular flow over and within an erodible bed,
solved as a finite-volume column marched implicitly in pseudo-time to steady state and in
physical time.

The equations are stated in ``docs/model.md``; the command line is ``ekt``.
"""
from ._version import __version__
from .case import Case, CaseError, load_case, paper_case
from .io import read_result, write_result
from .results import Profile

__all__ = ["Case", "CaseError", "load_case", "paper_case", "Profile", "read_result",
           "write_result", "solve_steady", "__version__"]


def __getattr__(name: str):
    # solve_steady imports the solvers (and Numba): only when it is asked for, so that
    # ``import ekt_transient`` stays light
    if name == "solve_steady":
        from .routes import solve_steady
        return solve_steady
    raise AttributeError(f"module 'ekt_transient' has no attribute {name!r}")
