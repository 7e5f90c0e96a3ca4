"""Warnings about a scene that is valid but will not start at rest (DDR seeding spacing)."""

from __future__ import annotations

from mfsim.config.schema import Scene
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
