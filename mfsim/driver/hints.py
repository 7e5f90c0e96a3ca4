"""Hints about a valid scene: DDR blocks seeded far from rest (:func:`seeding_hints`, which
``mfsim run`` and ``mfsim validate`` print) and the time step against the motion
(:func:`dt_hint`, which ``mfsim validate`` prints)."""

from __future__ import annotations

import numpy as np

from mfsim.config.schema import Scene
from mfsim.scene.build import SceneArrays
from mfsim.scene.calibrate import lattice_density, rest_density_at_rest, spacing_at_rest


def _block_list(ids: list[int]) -> str:
    """``blocks[0]``, ``blocks[0], [3] and [7]``, ``blocks[0], [3], [7] and 12 more``."""
    if len(ids) == 1:
        return f"blocks[{ids[0]}]"
    if len(ids) <= 3:
        return "blocks" + ", ".join(f"[{i}]" for i in ids[:-1]) + f" and [{ids[-1]}]"
    return "blocks" + ", ".join(f"[{i}]" for i in ids[:3]) + f" and {len(ids) - 3} more"


def seeding_hints(scene: Scene) -> list[str]:
    """Warnings for DDR blocks seeded far from their fluid's rest density.

    Two references bound where a lattice of a given spacing settles: its kernel sum
    (:func:`lattice_density`; walls and free surfaces pull a fluid towards it) and the rest
    density at which its bulk pressure vanishes with the near pressure counted
    (:func:`rest_density_at_rest`). Warn when the fluid's rest_density lies outside both by more
    than half, and name the spacing of zero bulk pressure. Blocks of one fluid and spacing
    share one warning (each value is worked out once).
    """
    if scene.simulation.solver != "ddr" or scene.ddr.stiffness <= 0.0:
        return []
    d, h = scene.simulation.dimensions, scene.simulation.kernel_radius
    k, kn = scene.ddr.stiffness, scene.ddr.near_stiffness
    rho0 = {f.name: f.rest_density for f in scene.fluids}
    groups: dict[tuple[float, str], list[int]] = {}
    for b, blk in enumerate(scene.blocks):
        spacing = blk.spacing if blk.spacing is not None else 0.5 * h
        if spacing < h:
            groups.setdefault((spacing, blk.fluid), []).append(b)
    out = []
    for (spacing, fluid), ids in groups.items():
        lattice = lattice_density(spacing, h, d)
        at_rest = rest_density_at_rest(spacing, h, d, k, kn)
        want = rho0[fluid]
        lo, hi = min(lattice, at_rest) / 1.5, max(lattice, at_rest) * 1.5
        if not lo <= want <= hi:
            verb = "expand" if want < lo else "collapse"
            try:
                better = f"spacing {spacing_at_rest(want, h, d, k, kn):.3g} starts near rest"
            except ValueError:
                better = "no spacing between 0.15 h and 0.95 h starts at rest"
            out.append(
                f"warning: {_block_list(ids)}: spacing {spacing:.4g} seeds kernel-sum density "
                f"{lattice:.3g} (bulk at rest for rest_density {at_rest:.3g}), but "
                f'"{fluid}" has rest_density {want:.4g}: it will {verb} at the start '
                f"({better})"
            )
    return out


def dt_hint(a: SceneArrays) -> str:
    """How far the fastest plausible particle moves per step, against h: its initial speed
    plus the free fall over the box's largest extent. Over half of h is large."""
    g = float(np.abs(a.gravity).max(initial=0.0) if a.gravity.size else 0.0)
    height = float(np.max(a.domain_max - a.domain_min))
    v0 = float(np.sqrt((a.velocities**2).sum(axis=1)).max(initial=0.0))
    v_fall = float(np.sqrt(2.0 * g * height))
    per_step = (v0 + v_fall) * a.dt / a.h
    verdict = "fine" if per_step < 0.5 else "large: consider a smaller dt"
    if a.time_step == "adaptive" and per_step > a.cfl:
        verdict = f"at the largest dt; adaptive steps keep it under cfl = {a.cfl:g} h"
    return (
        f"dt hint: fastest plausible motion (initial {v0:.3g} + free fall over the box "
        f"{v_fall:.3g}) moves {per_step:.3g} h per step ({verdict})"
    )
