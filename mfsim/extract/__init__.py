"""Stage 5 of the data flow: HDF5 frames -> consistent interface meshes (docs/method.md section 9).

* :mod:`~mfsim.extract.density`   eq. (9) per-fluid density on a grid (numba, parallel)
* :mod:`~mfsim.extract.labels`    eqs. (10)-(11) vertex labels
* :mod:`~mfsim.extract.tetra`     Kuhn split and the per-simplex lookup table (3D and 2D)
* :mod:`~mfsim.extract.mesh`      the shared interface mesh: splitting, smoothing, checks
* :mod:`~mfsim.extract.writers`   OBJ / VTK / VTU / .pvd output
* :mod:`~mfsim.extract.pipeline`  one frame end to end
* :mod:`~mfsim.extract.batch`     a run file's frames into a folder of meshes (``mfsim extract``)
"""

_EXPORTS = {
    "Grid": "density",
    "make_grid": "density",
    "sample_density": "density",
    "auto_threshold": "labels",
    "label_vertices": "labels",
    "Interfaces": "mesh",
    "check_interfaces": "mesh",
    "extract_interfaces": "mesh",
    "smooth": "mesh",
    "extract_frame": "pipeline",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    # imported on first use: the kernels pull in numba, which every `mfsim` command
    # (even --help) would otherwise pay for at start-up
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f"mfsim.extract.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'mfsim.extract' has no attribute {name!r}")
