"""The package's floors, lowest first: a module imports names only from its own floor and
the floors below it (``tests/test_layers.py`` parses every import and enforces this; the
README's layer table is this one, and the test checks that too).  ``plotting``, ``fileio``
and ``xsection`` stand for their packages."""
from __future__ import annotations

#: (floor, modules), lowest first
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("_version", "_typing", "_numba", "_layers", "filekinds", "case", "closures",
              "errors", "files", "fileio")),
    ("results", ("results",)),
    ("column, kernels", ("column", "kernels", "jacobian", "banded", "linalg")),
    ("steppers", ("pseudotime", "bdf2")),
    ("problems", ("problem", "steady", "dynamics")),
    ("files", ("io", "history")),
    ("routes", ("routes", "bvp", "continuation")),
    ("runs", ("controller", "branch", "sweep", "fit", "xsection")),
    ("figures", ("plotting",)),
    ("command line", ("cli", "cli_args", "progress", "warmup", "__main__", "__init__")),
)

#: imports that go up a floor today, each with why (module, imported module): reason
UPWARD: dict[tuple[str, str], str] = {
    ("routes", "controller"): "SteadySolve.physical_time runs run_history where no steady "
                              "route converged (lazy import); run_history is being rewritten "
                              "(issue 30 item 4), after which the route takes it as a callable",
    ("routes", "branch"): "fast_arm traces the branch from a steeper slope with branch.trace "
                          "(lazy import); trace moves onto continuation (issue 30 item 3)",
}


def floor_of(module: str) -> int:
    """The floor (0 = lowest) of a module of the package, by its name without the package
    (``"io"``; ``"plotting"``, ``"fileio"``, ``"xsection"`` for any module of those
    packages)."""
    for k, (_, modules) in enumerate(LAYERS):
        if module in modules:
            return k
    raise KeyError(f"module {module!r} is on no floor of ekt_transient._layers.LAYERS")
