"""Units: DDR's kernel-sum rest density, lattice spacings, and physical (SI) units.

Kernel-sum rest density
-----------------------
DDR's ``rest_density`` rho0 is a kernel sum, sum_j (1 - q)^2 (Sakamoto eq. (1)), not a mass
density. Seeding a block at the spacing whose lattice sum *equals* rho0
(:func:`mfsim.scene.calibrate.spacing_for_density`) does **not** put it at rest: the near
pressure P_near = k_near rho_near is always positive, so at rho = rho0 the bulk pushes outwards
and a free block expands (in 2D at spacing 0.37 with rho0 = 3, k = 1, k_near = 2.5, a free
square block boils off to several times its size; in 3D at spacing 0.5 it swells by about 8 %
in radius). A block is at rest when the virial (the momentum flux across any plane in the bulk)
of Clavet's displacements vanishes. For a particle of a perfect lattice, each neighbour j at
q = r/h is pushed along n_ij by dt^2 (P (1 - q) + P_near (1 - q)^2), and the virial is
sum_j q h (P (1 - q) + P_near (1 - q)^2) = 0, i.e.

    k (rho0 - rho) S1 = k_near rho_near S2,   S1 = sum_j q (1 - q),  S2 = sum_j q (1 - q)^2

    rho0 = rho + (k_near / k) rho_near S2 / S1

with rho, rho_near the lattice's sums of (1 - q)^2 and (1 - q)^3, computed by
:func:`mfsim.scene.calibrate.lattice_sums`, :func:`~mfsim.scene.calibrate.rest_density_at_rest`
and :func:`~mfsim.scene.calibrate.spacing_at_rest`. Checked in the tests: a free block seeded
this way keeps its area (volume) to about 1-2 % while a square rounds off; seeded at
rest_density = lattice sum it expands.

Physical units
--------------
A scene is in units of h (length) and its own time unit. Choosing the metres per h (``length``)
and the physical gravity fixes the seconds per time unit: g_scene h / tau^2 = g_phys m/s^2 gives
tau = sqrt(g_scene * length / g_phys). Every DDR particle has the same (unit) mass: pair
impulses and displacements are equal and opposite. So a fluid's *mass density* is its number
density n_L = 1 / s_L^d (s_L its at-rest lattice spacing), and with
``gravity_scaling = "rest_density"`` its weight per volume is n_L g rho0_L / rho0_ref. For
buoyancy what matters is weight per volume, so the effective density ratio of two fluids is
(n_a rho0_a) / (n_b rho0_b) under rest-density scaling and n_a / n_b under uniform gravity.
:class:`UnitMap` turns these into kg/m^3 given one fluid's physical density (water = 1000).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class UnitMap:
    """Scene units <-> SI. ``length``: metres per scene length unit (per h when h = 1);
    ``g_scene``: |gravity| in scene units; ``g_phys``: m/s^2; ``density``: kg/m^3 of the
    reference fluid, whose at-rest spacing is ``spacing`` (scene units) in ``d`` dimensions."""

    length: float
    g_scene: float
    g_phys: float = 9.81
    density: float = 1000.0
    spacing: float = 0.5
    d: int = 3

    @property
    def time(self) -> float:
        """Seconds per scene time unit: tau = sqrt(g_scene * length / g_phys)."""
        return math.sqrt(self.g_scene * self.length / self.g_phys)

    @property
    def velocity(self) -> float:
        """(m/s) per (scene length / scene time)."""
        return self.length / self.time

    @property
    def particle_mass(self) -> float:
        """kg per particle (d = 3), or kg/m per particle (d = 2, per metre of depth)."""
        return self.density * (self.spacing * self.length) ** self.d

    def fluid_density(self, spacing: float) -> float:
        """kg/m^3 of a fluid whose at-rest spacing is ``spacing`` (unit particle mass)."""
        return self.density * (self.spacing / spacing) ** self.d
