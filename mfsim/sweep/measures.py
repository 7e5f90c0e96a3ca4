"""The summary columns of a sweep, measured on a variant's frame file (its last frame).

* ``wall_seconds``, ``compile_seconds``: the stepping loop's wall time and the kernels' compile
  (or cache load) time of the steps this sweep ran (a resumed variant: the steps after its
  checkpoint; see ``resumed_from``).
* ``layer_heights``: for the fluids stacked by rest density (heaviest lowest, along gravity),
  the height of the top of each fluid's layer (its interface with the next, the free surface
  for the lightest), from :func:`mfsim.validation.measure.interface_heights` on the middle
  half of the domain's width; one column ``layer_heights.<fluid>`` per fluid.
* ``density_deviation``: mean |rho / rho0 - 1| of the bulk particles
  (:func:`mfsim.validation.measure.bulk_density_deviation`, Sakamoto eq. (1)); DDR runs only
  (an SPH run's density is another quantity): nan for SPH.
* ``rms_speed``: RMS particle speed (scene length / time units), nan without stored velocities.
"""

from __future__ import annotations

import math

import numpy as np

FILE_MEASURES = ("layer_heights", "density_deviation", "rms_speed")


def _up_axis(gravity) -> tuple[int, float]:
    """(axis, sign): up is sign * axis, against the largest gravity component (y if none)."""
    g = np.asarray(gravity, dtype=np.float64)
    if not np.any(g):
        return 1, 1.0
    axis = int(np.argmax(np.abs(g)))
    return axis, (-1.0 if g[axis] > 0 else 1.0)


def measure_file(path, names) -> dict:
    """The ``names`` of :data:`FILE_MEASURES` measured on the last frame of the run file at
    ``path``: {"layer_heights": {fluid: height}, "density_deviation": float, ...}."""
    from mfsim.io.hdf5 import open_run
    from mfsim.validation import measure as M

    want = [n for n in names if n in FILE_MEASURES]
    if not want:
        return {}
    with open_run(path) as run:
        scene = run.scene
        fr = run.frame(run.n_frames - 1)
        h, lo, hi = run.kernel_radius, run.domain_min, run.domain_max
        names_f = list(run.fluid_names)
    keep = fr.active if fr.active is not None else np.ones(fr.labels.shape[0], bool)
    x = np.asarray(fr.positions, np.float64)[keep]
    lab = fr.labels[keep]
    v = None if fr.velocities is None else np.asarray(fr.velocities, np.float64)[keep]
    rho0 = np.array([f["rest_density"] for f in scene["fluids"]], np.float64)
    axis, sign = _up_axis(scene["simulation"]["gravity"])
    # measure with up along +axis: flip the axis when gravity points along it
    xs, los, his = x.copy(), lo.copy(), hi.copy()
    if sign < 0:
        xs[:, axis] = -x[:, axis]
        los[axis], his[axis] = -hi[axis], -lo[axis]
    out: dict = {}
    if "layer_heights" in want:
        order = [int(k) for k in np.argsort(-rho0, kind="stable")]
        width_axis = 0 if axis != 0 else 1
        hs = (
            M.interface_heights(
                xs,
                lab,
                order,
                los[axis],
                his[axis],
                axis=axis,
                width_axis=width_axis,
                bin_size=0.25 * h,
            )
            if len(lab)
            else [math.nan] * len(order)
        )
        out["layer_heights"] = {names_f[f]: float(sign * z) for f, z in zip(order, hs)}
    if "density_deviation" in want:
        out["density_deviation"] = (
            M.bulk_density_deviation(xs, lab, rho0, h, los, his, up=axis)
            if scene["simulation"].get("solver", "ddr") == "ddr"
            else math.nan
        )
    if "rms_speed" in want:
        out["rms_speed"] = M.rms_speed(v) if v is not None else math.nan
    return out


def columns(record: dict, measures: list[str], fluids: list[str] | None = None) -> dict:
    """The summary columns of ``measures`` from a variant record (layer_heights flattened to
    ``layer_heights.<fluid>``)."""
    out: dict = {}
    for m in measures:
        val = record.get(m)
        if m == "layer_heights":
            val = val or {}
            for f in fluids or list(val):
                out[f"layer_heights.{f}"] = val.get(f, math.nan)
        else:
            out[m] = math.nan if val is None else val
    return out
