"""Warnings about the mass keys: ``[[fluids]] density``, ``[ddr] particle_mass``.

Input errors (a density that is not a positive finite number, ``gravity_scaling`` other than
"uniform" with ``particle_mass = "density"``) are the schema's (:mod:`mfsim.config.schema`);
what is valid but probably not meant gets a one-line warning here, which ``mfsim run`` and
``mfsim validate`` print.
"""

from __future__ import annotations

from mfsim.config.schema import Scene


def mass_hints(scene: Scene) -> list[str]:
    """One-line warnings: a ``density`` the DDR unit-mass model ignores; a ``reference_density``
    the mass model ignores; a fluid whose blocks have different spacings in the mass model
    (its particles get different masses, docs/method.md (M20)); the deprecated
    ``[sph] rest_density``."""
    out = []
    h = scene.simulation.kernel_radius
    if scene.simulation.solver == "ddr":
        ddr = scene.ddr
        if ddr.particle_mass == "unit":
            keys = [
                f"fluids[{k}].density" for k, f in enumerate(scene.fluids) if f.density is not None
            ]
            if keys:
                out.append(
                    f"warning: {', '.join(keys)}: ignored with ddr.particle_mass = "
                    '"unit" (every particle has the same mass); set particle_mass = '
                    '"density" to use it'
                )
        else:
            if ddr.reference_density is not None:
                out.append(
                    "warning: ddr.reference_density: ignored with ddr.particle_mass = "
                    '"density" (gravity is the same for every fluid)'
                )
            for k, f in enumerate(scene.fluids):
                spacings = sorted(
                    {
                        b.spacing if b.spacing is not None else 0.5 * h
                        for b in scene.blocks
                        if b.fluid == f.name
                    }
                )
                if len(spacings) > 1:
                    out.append(
                        f"warning: fluids[{k}]: blocks of {f.name!r} have spacings "
                        f"{', '.join(f'{s:g}' for s in spacings)}: its particles get different "
                        "masses (density * spacing^d) but relax to one number density, so its "
                        "mass density will not stay uniform; seed it at one spacing"
                    )
    elif scene.sph.rest_density:
        out.append(
            "warning: sph.rest_density: deprecated; set [[fluids]] density instead "
            "(it still overrides density for the fluids it names)"
        )
    return out
