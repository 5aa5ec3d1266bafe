"""The two Numba configurations of every compiled function in the package.

``jit``: an entry point, called from Python (a residual, a Jacobian, a factorisation).
Cached on disk (``cache=True``); its cache entry holds the machine code of everything it
calls, so a warm start compiles nothing.

``subroutine``: a function that only compiled code calls in a hot loop (a closure, a face
flux, a root bracket).  It is compiled into each compiled caller that needs it, once per
process, with no Python wrapper of its own and no cache entry (the caller's entry holds
it); called from Python it is the plain Python function, the same arithmetic in double
precision.  Each compiled function costs a fixed ~0.1-0.2 s of a cold start, of which the
Python wrapper and the cache write are a third: a closure needs neither.

The rule: **a subroutine that an entry point calls is called by entry points only.**
Numba compiles a subroutine once per kind of caller, since the caller's compile flags
(an entry point's differ from a subroutine's) are part of its key
(``numba.core.typing.templates._OverloadFunctionTemplate._get_impl``).  So the kernels'
entry points call a few large subroutines (``kernels.column_terms``,
``jacobian.terms_jacobian``, the cell states, the rows) and those call the closures.
Breaking the rule compiled a dozen closures twice; a layer between entry point and
subroutine costs more still, since every compiled caller optimises and emits again the
machine code of all it calls (a ``steady_terms`` layer under ``evaluate`` and the fused
Jacobian cost ~2 s of a cold start).  And what Python needs once per solve stays plain
Python (``kernels.top_temperature``): the closures are the same bits either way.

Both: ``error_model="numpy"``: a division by zero gives inf or NaN, as in numpy, instead
of raising ZeroDivisionError from inside a kernel.  The solvers already treat a
non-finite residual as a state outside the domain (the step is cut), whereas an
exception escaped the Newton loop and ended the run with a traceback: a Newton iterate
with two adjacent cells at T ~ 1e-167 did that in a DEM run.  It also drops the zero
test from every division.  ``no_cfunc_wrapper``: nothing here passes a compiled function
as a first-class value, so the C-callable wrapper Numba builds for that is never used.
"""
from typing import Any

from numba import njit
from numba.extending import register_jitable

# Any: numba's stubs list no ``no_cfunc_wrapper``, a flag its options accept
_OPTIONS: dict[str, Any] = dict(error_model="numpy", no_cfunc_wrapper=True)

jit = njit(cache=True, **_OPTIONS)
subroutine = register_jitable(**_OPTIONS)
