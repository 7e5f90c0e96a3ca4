"""The numba flags of every mfsim kernel, in one place.

Kernels are decorated with :func:`kernel` (``@kernel``, ``@kernel(parallel=True)``,
``@kernel(inline="always")``); nothing else in mfsim calls ``numba.njit``, so a flag changes here
for all of them. Numba compiles a kernel per argument types, never per value, so one compiled
form serves every scene of the same dimension and dtypes. Its on-disk cache is checked against
the kernel's own source file only: after changing a flag here, clear the ``__pycache__``
``*.nbi``/``*.nbc`` files (or point ``NUMBA_CACHE_DIR`` at a new folder), or old builds load.

- ``cache=True``: later runs load the compiled kernels from ``__pycache__`` (or
  ``NUMBA_CACHE_DIR``) instead of compiling them again (the first run compiles; see README).
- ``error_model="numpy"``: a float division by zero gives inf or NaN, as in numpy, instead of
  a test and a raised ZeroDivisionError at every division (an integer ``//`` or ``%`` by zero
  gives 0; no kernel divides by a value that can be 0: cell counts, chunk and thread counts
  are at least 1). The kernels skip coincident pairs themselves, and the run's guards
  (:mod:`mfsim.solvers.guards`) report non-finite state with its step and particles, which an
  exception from inside a kernel could not. Same results bit
  for bit; on three_fluids at 89k a step measured 4-9 % faster on two threads (relaxation 8 %).
- No ``fastmath``: it lets LLVM contract ``a * b + c`` into FMAs and reorder sums, which
  changes results (the tests compare orders and thread counts bit for bit).

A parallel kernel is its own module-level function, never a serial twin built from the same
Python function: with ``cache=True`` the two would share a cache entry.
"""

from __future__ import annotations

import numba

FLAGS: dict = {"cache": True, "error_model": "numpy"}


def kernel(fn=None, **extra):
    """``numba.njit`` with :data:`FLAGS` (plus ``extra``, e.g. ``parallel=True``).

    Used bare (``@kernel``) or with arguments (``@kernel(parallel=True)``).
    """
    flags = {**FLAGS, **extra}
    if fn is None:
        return numba.njit(**flags)
    return numba.njit(**flags)(fn)
