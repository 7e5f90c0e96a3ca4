"""``[sph]`` table -> arrays for the MSKG05 SPH baseline (:mod:`mfsim.solvers.sph`).

The SPH solver's own parameters, beside it: :func:`mfsim.scene.build.build_arrays` calls
:func:`build_sph_arrays` when ``simulation.solver = "sph"``; the result is ``SceneArrays.sph``.
Per-fluid arrays are indexed by label (the fluid's position in ``[[fluids]]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mfsim.config.schema import Scene
from mfsim.solvers.sph_kernels import kernel_constants, lattice_poly6_sum


@dataclass
class SPHArrays:
    """MSKG05 parameters of one scene. Shapes: F fluids, d dimensions; scene units."""

    rest_density: np.ndarray  #: (F,) rho0_f, mass per volume, MSKG05 eq. (7)
    mass: np.ndarray  #: (F,) particle mass m_f
    spacing: np.ndarray  #: (F,) spacing the mass rule used
    viscosity: np.ndarray  #: (F,) mu_f, eq. (9)
    surface_tension: np.ndarray  #: (F,) sigma_s of particles of fluid f, eq. (12)
    interface_tension: np.ndarray  #: (F, F) sigma_i per fluid pair, eq. (11); diagonal 0
    gravity: np.ndarray  #: (d,) g of the body force rho g (the same for every fluid)
    stiffness: float  #: k, eq. (7)
    density: str  #: "mass" (eq. (2)) or "number" (Solenthaler-Pajarola 2008)
    normal_threshold: float  #: absolute |n| threshold (1/length) for eqs. (11)-(12)
    particle_mass: str  #: "spacing" or "lattice"
    wall_restitution: float


def _per_fluid(value, names: list[str], default: np.ndarray) -> np.ndarray:
    if isinstance(value, dict):
        out = default.copy()
        for name, x in value.items():
            out[names.index(name)] = x
        return out
    return np.full(len(names), float(value))


def build_sph_arrays(scene: Scene) -> SPHArrays:
    """Gather ``[sph]`` (with ``[[fluids]]`` densities and block spacings) into arrays.

    rho0_f, MSKG05's rest (mass) density, is ``[[fluids]] density`` (default: the fluid's
    ``rest_density``), overridden by the deprecated ``[sph] rest_density`` table where it names
    the fluid.

    Particle mass, MSKG05: ``m_f = rho0_f * s_f^d`` (``particle_mass = "spacing"``), or
    ``m_f = rho0_f / sum_lattice W_poly6`` (``"lattice"``: a bulk lattice of spacing s_f then
    has density exactly rho0_f). ``s_f`` is ``[sph] spacing`` if given, else the spacing of
    fluid f's first block (default h/2).
    """
    sph, sim = scene.sph, scene.simulation
    d, h = sim.dimensions, sim.kernel_radius
    names = [f.name for f in scene.fluids]
    nf = len(names)
    zeros = np.zeros(nf)
    # rho0_f is the fluid's mass density, [[fluids]] density (default rest_density), the key
    # DDR's mass model reads; [sph] rest_density (deprecated) still overrides it
    rho0 = _per_fluid(
        sph.rest_density or {},
        names,
        np.array(
            [f.density if f.density is not None else f.rest_density for f in scene.fluids],
            dtype=np.float64,
        ),
    )

    spacing = np.full(nf, 0.5 * h)
    if sph.spacing is not None:
        spacing[:] = sph.spacing
    else:
        seen: set[int] = set()
        for blk in scene.blocks:
            k = names.index(blk.fluid)
            if k not in seen:
                seen.add(k)
                spacing[k] = blk.spacing if blk.spacing is not None else 0.5 * h
        for em in scene.emitters:  # a fluid that only emitters bring: its first emitter's
            k = names.index(em.fluid)
            if k not in seen:
                seen.add(k)
                spacing[k] = em.spacing if em.spacing is not None else 0.5 * h
    if sph.particle_mass == "spacing":
        mass = rho0 * spacing**d
    else:
        c_poly = kernel_constants(d, h)[0]
        mass = np.array([rho0[k] / lattice_poly6_sum(spacing[k], h, d, c_poly) for k in range(nf)])

    sig_i = np.full((nf, nf), sph.interface_tension, dtype=np.float64)
    for pair in sph.interface_pairs:
        a, b = names.index(pair.fluids[0]), names.index(pair.fluids[1])
        sig_i[a, b] = sig_i[b, a] = pair.tension
    np.fill_diagonal(sig_i, 0.0)

    return SPHArrays(
        rest_density=rho0,
        mass=mass,
        spacing=spacing,
        viscosity=_per_fluid(sph.viscosity, names, zeros),
        surface_tension=_per_fluid(sph.surface_tension, names, zeros),
        interface_tension=sig_i,
        gravity=np.asarray(scene.gravity, dtype=np.float64),
        stiffness=float(sph.stiffness),
        density=sph.density,
        normal_threshold=float(sph.normal_threshold) / h,
        particle_mass=sph.particle_mass,
        wall_restitution=float(sph.wall_restitution),
    )
