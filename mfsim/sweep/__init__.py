"""Many runs and many frames at once, on Dask (the optional extra ``pip install 'mfsim[dask]'``).

    from mfsim.sweep import DaskPool, load_sweep, run_sweep

    sweep = load_sweep("sweep.toml")            # every variant checked; nothing runs yet
    rows = run_sweep(sweep, workers=2)          # what `mfsim sweep sweep.toml --workers 2` does

    with DaskPool(workers=2) as pool:           # or DaskPool(scheduler="tcp://head:8786")
        results = pool.map(fn, [(a, b), ...])   # fn(a, b) per task, numba threads set, in order

* :mod:`mfsim.sweep.cluster`: :class:`DaskPool`, a local cluster sized to the machine (worker
  processes x numba threads <= cores) or a connection to a running scheduler; every task it
  submits runs with its numba thread count set.
* :mod:`mfsim.sweep.spec`: the sweep file (base scene, [parameters], [output]).
* :mod:`mfsim.sweep.run`: the variant task (``mfsim run``'s own code), resume, summary.
* :mod:`mfsim.sweep.measures`: the summary's measures of a finished frame file.
* :mod:`mfsim.sweep.extract`: ``mfsim extract --workers N | --scheduler ADDRESS``.

A script that runs its own function per task (a dt sweep, validation cases) passes it to
:meth:`DaskPool.map` (or :meth:`DaskPool.run_calls` for ``(fn, args, kwargs)`` triples); the
function and its arguments must pickle, and it runs in the worker processes, so it must be
importable there or defined at module level of the script (cloudpickle carries it).
"""

from __future__ import annotations

_NAMES = {
    "DaskPool": "mfsim.sweep.cluster",
    "require_dask": "mfsim.sweep.cluster",
    "stop_requested": "mfsim.sweep.cluster",
    "load_sweep": "mfsim.sweep.spec",
    "run_sweep": "mfsim.sweep.run",
    "run_variant": "mfsim.sweep.run",
    "extract_parallel": "mfsim.sweep.extract",
}


def __getattr__(name: str):
    if name in _NAMES:
        import importlib

        return getattr(importlib.import_module(_NAMES[name]), name)
    raise AttributeError(f"module 'mfsim.sweep' has no attribute {name!r}")


__all__ = [
    "DaskPool",
    "extract_parallel",
    "load_sweep",
    "require_dask",
    "run_sweep",
    "run_variant",
    "stop_requested",
]
