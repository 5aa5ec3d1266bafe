"""The solvers' failures, in one module on the bottom floor: what ``pseudo_time``, BDF2,
the BVP and the steady routes raise when they give up.  Each is re-exported where it was
first defined (``from ekt_transient.pseudotime import ConvergenceError`` still works).

The errors of the input (``case.CaseError``, ``files.ResultFileError``), of the command
line and of a run's checkpoints stay with what they check."""
from __future__ import annotations


class ConvergenceError(RuntimeError):
    """The solver gave up; the message says when, where and why."""

    def __init__(self, message: str, report: dict | None = None):
        super().__init__(message)
        self.report = report or {}


class StallError(ConvergenceError):
    """The residual stopped falling (``PseudoTimeOptions.stall_steps``): reported early,
    with the state, so that the caller can try another route."""


class BVPError(RuntimeError):
    """solve_bvp did not converge; the message says why."""


class RoutesExhausted(ConvergenceError):
    """Every route of :class:`~ekt_transient.routes.SteadySolve` was tried (the message
    says how each failed)."""


class BranchEnd(ConvergenceError):
    """Stepping in theta from a steeper slope could not follow the flowing branch down
    to the target: the branch ends above it (``theta_stop``, the last angle reached)."""

    def __init__(self, message, theta_stop, state, report=None):
        super().__init__(message, report)
        self.theta_stop = theta_stop
        self.state = state
