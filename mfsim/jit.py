"""The numba flags of every mfsim kernel, in one place, and the choice of vector code.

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
  exception from inside a kernel could not. Same results bit for bit, and a faster step.
- No ``fastmath``: it lets LLVM contract ``a * b + c`` into FMAs and reorder sums, which
  changes results (the tests compare orders and thread counts bit for bit).

A parallel kernel is its own module-level function, never a serial twin built from the same
Python function: with ``cache=True`` the two would share a cache entry.

Vector code
-----------
:mod:`mfsim.solvers.simd` has three inner loops in three forms, the *vector paths*, which give
the same results bit for bit: ``"8"`` (8-lane LLVM IR, for CPUs with AVX-512), ``"4"`` (4-lane
IR and a scalar cut, for AVX2) and ``"0"`` (plain numba). :func:`vector_path` picks one per
process, the first time a kernel is compiled or loaded from the cache:

- the environment variable ``MFSIM_SIMD``: ``0`` for the plain code, ``4`` or ``8`` for that
  path on any CPU, unset (or ``1``, ``auto``) to choose by the CPU features numba compiles
  for (:func:`target_features`): ``8`` with AVX-512 (``avx512f``), ``4`` with AVX2, else
  ``0``;
- a vector path is then probed (:func:`mfsim.solvers.simd.probe`: its helpers compiled and run
  on a small case against the plain ones; the first time, while numba's cache holds no build
  of the probe, in a child process, since an LLVM that does not know an intrinsic crashes
  rather than raising: the IR spells them as one LLVM version names them). If they fail to
  compile or run, or disagree, a warning says so once and the plain path runs.
  ``MFSIM_SIMD=0`` never builds the IR at all.

The kernels that call the helpers are compiled for the chosen path, and numba's cache keys
only on a kernel's own source file, bytecode and target CPU: so every kernel made by
:func:`kernel` caches under a key that also holds the path (:class:`_PathCache`). Runs with
different paths share a cache folder without loading each other's builds; each path compiles
once.
"""

from __future__ import annotations

import os
import warnings

import numba
from numba.core.caching import FunctionCache

FLAGS: dict = {"cache": True, "error_model": "numpy"}

#: libgomp's environment variables of how its threads wait: a user's choice wins
WAIT_VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")

#: how numba's threads wait for work, by what the process does first (:func:`start_threads`)
WAITS = ("spin", "passive")


def start_threads(wait: str = "passive") -> str:
    """Start numba's thread pool now, its threads waiting for work as ``wait`` says.

    numba's OpenMP layer (GNU libgomp) lets a thread that waits for work spin some 300,000
    iterations (a few milliseconds) before it sleeps, and fixes how its threads wait when the
    pool starts. A step runs dozens of parallel regions, a few milliseconds apart:

    - ``"spin"``: libgomp's own waiting. On free cores a region then starts within
      microseconds instead of the tens a sleeping thread takes to wake. Beside other busy
      processes a spinning thread holds a core that the thread with work needs, and two
      threads step several times slower than one: for runs whose thread count the governor
      (:mod:`mfsim.threads`) chooses, which drops threads while the cores are taken.
    - ``"passive"``: ``OMP_WAIT_POLICY=PASSIVE`` while the pool starts (then taken out of the
      environment again, so processes mfsim starts do not inherit it): threads sleep as soon
      as they wait. For a fixed thread count and for extraction, which no governor watches.

    The first call in a process decides (the pool starts once); a set ``OMP_WAIT_POLICY`` or
    ``GOMP_SPINCOUNT`` wins over either. Returns the threading layer's name ("" if numba's
    pool could not be started here; the kernels then start it as usual)."""
    from numba.np.ufunc import parallel

    if wait not in WAITS:
        raise ValueError(f"wait must be one of {WAITS}, not {wait!r}")
    if getattr(parallel, "_is_initialized", False):
        return _layer()
    passive = wait == "passive" and not any(v in os.environ for v in WAIT_VARIABLES)
    if passive:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    try:
        parallel._launch_threads()
    except Exception:  # a layer that cannot load here: numba says so at the first kernel
        return ""
    finally:
        if passive:
            os.environ.pop("OMP_WAIT_POLICY", None)
    return _layer()


def _layer() -> str:
    try:
        return numba.threading_layer()
    except ValueError:
        return ""


PATHS = ("8", "4", "0")
_path: str | None = None


def target_features() -> str:
    """The CPU features numba compiles for, as LLVM spells them (``+avx2,-avx512f,...``), as
    numba works them out: ``NUMBA_CPU_FEATURES`` if set (``NUMBA_CPU_NAME=generic``: none),
    else those of the CPU it runs on (less AVX with ``NUMBA_ENABLE_AVX=0``)."""
    from numba.core import config
    from numba.core.codegen import get_host_cpu_features

    return config.CPU_FEATURES if config.CPU_FEATURES is not None else get_host_cpu_features()


def auto_path(features: str) -> str:
    """The vector path for a CPU with these LLVM features: ``"8"`` with AVX-512, ``"4"`` with
    AVX2, else ``"0"``."""
    have = {f[1:] for f in features.split(",") if f.startswith("+")}
    if "avx512f" in have:
        return "8"
    if "avx2" in have:
        return "4"
    return "0"


def vector_path() -> str:
    """The vector path of this process (``"8"``, ``"4"`` or ``"0"``), resolved once: see the
    module's docstring."""
    global _path
    if _path is None:
        want = os.environ.get("MFSIM_SIMD", "").strip().lower()
        if want in ("", "auto", "1"):
            path = auto_path(target_features())
        elif want in PATHS:
            path = want
        else:
            warnings.warn(
                f"MFSIM_SIMD={want!r} is not one of 0, 4, 8, auto: choosing by the CPU",
                RuntimeWarning,
                stacklevel=2,
            )
            path = auto_path(target_features())
        if path != "0":
            from mfsim.solvers.simd import probe

            why = probe(path)
            if why is not None:
                warnings.warn(
                    f"mfsim: the {path}-lane vector code is unusable here ({why}); "
                    "running the plain kernels instead (same results; MFSIM_SIMD=0 "
                    "skips this check)",
                    RuntimeWarning,
                    stacklevel=2,
                )
                path = "0"
        _path = path
    return _path


class _PathCache(FunctionCache):
    """Numba's cache of one kernel, keyed also by :func:`vector_path`."""

    def _index_key(self, *args, **kwargs):
        return (super()._index_key(*args, **kwargs), ("mfsim vector path", vector_path()))


def kernel(fn=None, *, path_key: bool = True, **extra):
    """``numba.njit`` with :data:`FLAGS` (plus ``extra``, e.g. ``parallel=True``).

    Used bare (``@kernel``) or with arguments (``@kernel(parallel=True)``). ``path_key=False``
    caches without the vector path in the key: only for kernels that name one path's helpers
    themselves (the probe), which must not ask for the path.
    """
    flags = {**FLAGS, **extra}

    def build(f):
        disp = numba.njit(**flags)(f)
        if flags.get("cache") and path_key:
            disp._cache = _PathCache(disp.py_func)
        return disp

    return build if fn is None else build(fn)
