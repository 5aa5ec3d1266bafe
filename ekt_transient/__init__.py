"""ekt_transient: Extended Kinetic Theory of granular flow over and within an erodible bed,
solved as a finite-volume column marched implicitly in pseudo-time to steady state and in
physical time.

The equations are stated in ``docs/model.md``; the command line is ``ekt``.
"""
from ._version import __version__
from .case import Case, CaseError, load_case, paper_case
from .io import Profile, SteadyResult, read_result, write_result

__all__ = ["Case", "CaseError", "load_case", "paper_case", "Profile", "SteadyResult",
           "read_result", "write_result", "__version__"]
