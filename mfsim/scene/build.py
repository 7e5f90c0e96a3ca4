"""The one place where a pydantic :class:`Scene` becomes plain arrays and scalars.

Solvers and kernels never see config objects: they get a :class:`SceneArrays`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mfsim.config.schema import Scene
from mfsim.scene.emitters import build_emitters, reserve_particles
from mfsim.scene.meshes import mesh_arrays
from mfsim.scene.seeding import seed_blocks_with_spacing

if TYPE_CHECKING:
    from mfsim.scene.emitters import EmitterArrays
    from mfsim.solvers.sph_params import SPHArrays


@dataclass
class SceneArrays:
    """Particle state and parameters of one scene, as numpy arrays (SI-free scene units).

    Shapes: n particles, d dimensions, f fluids.
    """

    positions: np.ndarray  #: (n, d) float64
    velocities: np.ndarray  #: (n, d) float64
    labels: np.ndarray  #: (n,) int32, index into the fluid arrays
    fluid_names: list[str]  #: (f,)
    rest_density: np.ndarray  #: (f,) rho0, Sakamoto eq. (3)
    tension: np.ndarray  #: (f,) k_tension, eqs. (3)-(4)
    viscosity: np.ndarray  #: (f,) alpha, eq. (7)
    quadratic_viscosity: np.ndarray  #: (f,) beta, eq. (7)
    interface: np.ndarray  #: (f, f) k_interface per label pair, eq. (5), symmetric
    gravity: np.ndarray  #: (f, d) gravity acting on each fluid (scaling applied)
    domain_min: np.ndarray  #: (d,)
    domain_max: np.ndarray  #: (d,)
    h: float  #: kernel radius
    dt: float  #: time step (adaptive steps: the largest)
    stiffness: float  #: k, eq. (3)
    near_stiffness: float  #: k_near, eq. (4)
    skin: float  #: neighbour-list skin, absolute length
    n_steps: int  #: steps to run (adaptive steps: the fewest the run can take)
    every: int
    order: str = "parallel"  #: "parallel" (cell-sorted slabs) or "sequential" (index order)
    #: ``[simulation] time_step``: "fixed" (every step dt) or "adaptive" (cfl, end_time and
    #: ``[output] interval`` set each step's dt: :mod:`mfsim.solvers.timestep`)
    time_step: str = "fixed"
    cfl: float = 0.4  #: adaptive: largest displacement per step, fraction of h
    end_time: float = 0.0  #: simulated time the run reaches (fixed: n_steps dt)
    interval: float | None = None  #: adaptive: simulated time between frames
    #: obstacles, m of them: kind (m,) int64 (0 sphere, 1 box, 2 plane); a, b (m, d): sphere
    #: centre / box min / plane point and box max / plane unit normal; radius, friction and
    #: restitution (m,)
    obstacle_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    obstacle_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    obstacle_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    obstacle_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    obstacle_friction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    obstacle_restitution: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: mesh obstacles (kind 3; a, b: their SDF grid's origin and far corner, radius its
    #: spacing): every mesh's signed distances, flat (total,) float64; obstacle o's start at
    #: obstacle_sdf_start[o] (m,) int64, C order of its grid obstacle_sdf_dims[o] (m, 3) int64
    obstacle_sdf: np.ndarray = field(default_factory=lambda: np.zeros(0))
    obstacle_sdf_start: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    obstacle_sdf_dims: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    #: per mesh obstacle, what a run file records (:meth:`mfsim.scene.meshes.MeshSDF.record`,
    #: with "obstacle": its index) and how its field was obtained ("cache")
    obstacle_meshes: list = field(default_factory=list)
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  #: (f, 3) RGB
    #: open sides of the box ([domain] open): open_lo[a] / open_hi[a] (d,) bool say whether the
    #: side at domain_min[a] / domain_max[a] lets particles out; all False: a closed box
    open_lo: np.ndarray | None = None
    open_hi: np.ndarray | None = None
    #: ``[domain] walls``: "projection" (clamp only) or "density" (docs/method.md (M22))
    walls: str = "projection"
    sph: SPHArrays | None = None  #: MSKG05 parameters ([sph]); set when simulation.solver = "sph"
    #: the DDR mass model, ``[ddr] particle_mass``: "unit" (the paper) or "density"
    particle_mass: str = "unit"
    #: (f,) mass density of each fluid, ``[[fluids]] density`` (default its rest_density)
    mass_density: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) float64 mass of each particle in seeding order, mass_density[L] * spacing^d (the
    #: spacing of the block that seeded it), with particle_mass = "density"; None with "unit"
    mass: np.ndarray | None = None
    #: ``[[emitters]]`` (None without): the particle arrays then end with the particles the
    #: emitters can emit, reserved (placed at their openings, with their velocities; rows
    #: ``[n_seeded, n)``), which enter the simulation as they are emitted
    emitters: EmitterArrays | None = None

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_seeded(self) -> int:
        """Particles the blocks seed (all n without emitters)."""
        return self.emitters.first if self.emitters is not None else self.n

    @property
    def d(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_fluids(self) -> int:
        return len(self.fluid_names)

    @property
    def has_open_sides(self) -> bool:
        """Whether some side of the box is open (outflow)."""
        return bool(
            (self.open_lo is not None and self.open_lo.any())
            or (self.open_hi is not None and self.open_hi.any())
        )

    def obstacles_summary(self) -> str:
        """``"3 solid(s)"``, with ``" (1 mesh)"`` when some are meshes."""
        m, meshes = self.obstacle_kind.shape[0], len(self.obstacle_meshes)
        return f"{m} solid(s)" + (
            f" ({meshes} mesh{'es' if meshes > 1 else ''})" if meshes else ""
        )

    def obstacle_args(self) -> tuple:
        """The obstacle arrays in the order the collision kernels take them
        (:mod:`mfsim.solvers.obstacles`)."""
        return (
            self.obstacle_kind,
            self.obstacle_a,
            self.obstacle_b,
            self.obstacle_radius,
            self.obstacle_friction,
            self.obstacle_restitution,
            self.obstacle_sdf,
            self.obstacle_sdf_start,
            self.obstacle_sdf_dims,
        )

    def open_side_names(self) -> list[str]:
        """The open sides as named in the scene (``x_max``, ...), axis by axis."""
        out = []
        for a in range(self.d):
            for side, flags in (("min", self.open_lo), ("max", self.open_hi)):
                if flags is not None and flags[a]:
                    out.append(f"{'xyz'[a]}_{side}")
        return out


# Tableau-like colours for fluids without a colour of their own.
_PALETTE = [
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.50, 0.50, 0.50),
]


def gravity_factors(scene: Scene) -> np.ndarray:
    """(f,) the factor on the scene's gravity for each fluid: its rest density over ``[ddr]
    reference_density`` (default: the densest fluid's) when ``[ddr] gravity_scaling =
    "rest_density"`` with unit particle masses (Sakamoto sec. 4.1), else 1 for every fluid
    (with ``particle_mass = "density"`` the masses carry the weight). The one place the
    gravity-scaling rule is written."""
    rho0 = np.array([f.rest_density for f in scene.fluids], dtype=np.float64)
    ddr = scene.ddr
    if ddr.gravity_scaling == "rest_density" and ddr.particle_mass == "unit":
        ref = ddr.reference_density if ddr.reference_density is not None else float(rho0.max())
        return rho0 / ref
    return np.ones_like(rho0)


def fluid_gravity(scene: Scene) -> np.ndarray:
    """(f, d) gravity acting on each fluid: the scene's gravity times
    :func:`gravity_factors`."""
    g = np.asarray(scene.gravity, dtype=np.float64)
    factors = gravity_factors(scene)
    ddr = scene.ddr
    if ddr.gravity_scaling == "rest_density" and ddr.particle_mass == "unit":
        return np.ascontiguousarray(g[None, :] * factors[:, None])
    return np.ascontiguousarray(np.repeat(g[None, :], len(factors), axis=0))


def build_arrays(scene: Scene, progress: bool = False) -> SceneArrays:
    """Seed the blocks and gather every parameter the solver needs into arrays.

    ``progress``: report seeding progress on stderr when it takes more than a second.
    """
    sim, ddr = scene.simulation, scene.ddr
    d = sim.dimensions
    names = [f.name for f in scene.fluids]
    nf = len(names)
    rho0 = np.array([f.rest_density for f in scene.fluids], dtype=np.float64)

    kint = np.full((nf, nf), ddr.interface_strength, dtype=np.float64)
    for pair in ddr.interface_pairs:
        a, b = names.index(pair.fluids[0]), names.index(pair.fluids[1])
        kint[a, b] = kint[b, a] = pair.strength

    colors = np.array(
        [
            f.color if f.color is not None else _PALETTE[i % len(_PALETTE)]
            for i, f in enumerate(scene.fluids)
        ],
        dtype=np.float64,
    )
    pos, vel, lab, spc = seed_blocks_with_spacing(scene, progress=progress)
    dens = np.array(
        [f.density if f.density is not None else f.rest_density for f in scene.fluids],
        dtype=np.float64,
    )
    mass = None
    if ddr.particle_mass == "density":
        # a particle stands for its lattice cell: m = density * spacing^d (docs/method.md (M20))
        mass = np.ascontiguousarray(dens[lab] * spc**d)
    emitters = build_emitters(scene, pos.shape[0], dens)
    if emitters is not None:
        pos, vel, lab, mass = reserve_particles(emitters, pos, vel, lab, mass)
    kinds = {"sphere": 0, "box": 1, "plane": 2, "mesh": 3}
    m = len(scene.obstacles)
    oa, ob = np.zeros((m, d)), np.zeros((m, d))
    orad = np.zeros(m)
    for k, obs in enumerate(scene.obstacles):
        if obs.shape == "mesh":
            continue  # below
        if obs.shape == "sphere":
            oa[k], orad[k] = obs.center, obs.radius
        elif obs.shape == "box":
            oa[k], ob[k] = obs.min, obs.max
        else:
            nrm = np.asarray(obs.normal, dtype=np.float64)
            oa[k], ob[k] = obs.point, nrm / np.linalg.norm(nrm)
    sdf, sdf_start, sdf_dims, meshes = mesh_arrays(scene, oa, ob, orad)
    open_lo, open_hi = np.zeros(d, dtype=np.bool_), np.zeros(d, dtype=np.bool_)
    for side in scene.domain.open:
        axis, end = "xyz".index(side[0]), side[2:]
        (open_lo if end == "min" else open_hi)[axis] = True
    return SceneArrays(
        positions=pos,
        velocities=vel,
        labels=lab,
        fluid_names=names,
        rest_density=rho0,
        tension=np.array([f.tension for f in scene.fluids], dtype=np.float64),
        viscosity=np.array([f.viscosity for f in scene.fluids], dtype=np.float64),
        quadratic_viscosity=np.array(
            [f.quadratic_viscosity for f in scene.fluids], dtype=np.float64
        ),
        interface=kint,
        gravity=fluid_gravity(scene),
        domain_min=np.asarray(scene.domain.min, dtype=np.float64),
        domain_max=np.asarray(scene.domain.max, dtype=np.float64),
        h=float(sim.kernel_radius),
        dt=float(sim.dt),
        stiffness=float(ddr.stiffness),
        near_stiffness=float(ddr.near_stiffness),
        skin=float(sim.neighbour_skin * sim.kernel_radius),
        n_steps=sim.n_steps,
        every=scene.output.every,
        order=sim.order,
        time_step=sim.time_step,
        cfl=float(sim.cfl),
        end_time=float(sim.end_time) if sim.adaptive else sim.n_steps * float(sim.dt),
        interval=scene.output.interval,
        obstacle_kind=np.array([kinds[o.shape] for o in scene.obstacles], dtype=np.int64),
        obstacle_a=oa,
        obstacle_b=ob,
        obstacle_radius=orad,
        obstacle_friction=np.array([o.friction for o in scene.obstacles], dtype=np.float64),
        obstacle_restitution=np.array([o.restitution for o in scene.obstacles], dtype=np.float64),
        obstacle_sdf=sdf,
        obstacle_sdf_start=sdf_start,
        obstacle_sdf_dims=sdf_dims,
        obstacle_meshes=meshes,
        colors=colors,
        open_lo=open_lo,
        open_hi=open_hi,
        walls=scene.domain.walls,
        sph=_sph_arrays(scene) if sim.solver == "sph" else None,
        particle_mass=ddr.particle_mass,
        mass_density=dens,
        mass=mass,
        emitters=emitters,
    )


def _sph_arrays(scene: Scene) -> SPHArrays:
    """The SPH solver's parameters, built by the solver's own module (imported here:
    :mod:`mfsim.solvers` imports this module)."""
    from mfsim.solvers.sph_params import build_sph_arrays

    return build_sph_arrays(scene)
