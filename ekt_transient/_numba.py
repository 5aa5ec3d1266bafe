"""The one Numba configuration of every compiled function in the package.

``error_model="numpy"``: a division by zero gives inf or NaN, as in numpy, instead of
raising ZeroDivisionError from inside a kernel.  The solvers already treat a non-finite
residual as a state outside the domain (the step is cut), whereas an exception escaped
the Newton loop and ended the run with a traceback: a Newton iterate with two adjacent
cells at T ~ 1e-167 did that in a DEM run.  It also drops the zero test from every
division.
"""
from numba import njit

jit = njit(cache=True, error_model="numpy")
