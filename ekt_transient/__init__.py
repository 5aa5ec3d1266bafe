"""ekt_transient: Extended Kinetic Theory of granular flow over and within an erodible bed,
solved as a transient finite-volume column marched implicitly to steady state."""
from .case import Case, CaseError, load_case, paper_case
from .io import SteadyResult, read_result, write_result

__all__ = ["Case", "CaseError", "load_case", "paper_case", "SteadyResult", "read_result",
           "write_result"]
__version__ = "0.1.0"
