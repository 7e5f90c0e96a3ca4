"""The scene file format: pydantic models for every TOML table.

This module only describes and checks a scene; it never touches numpy arrays. Turning a
validated :class:`Scene` into particle arrays is ``mfsim.scene.build``'s job.

Key names are a user-facing contract: do not rename them. Every model forbids
unknown keys, and every field is strict (no string-to-number coercion), so a typo or a quoted
number is an error naming its key path instead of being silently ignored.

Cross-field rules (vector lengths against ``simulation.dimensions``, blocks inside the domain,
fluid names) live in :meth:`Scene._check_consistency`; each raises with the key path as the first
thing in its message, so the one-line error a user sees always names the key to fix.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    model_serializer,
    model_validator,
)

PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
PositiveInt = Annotated[int, Field(ge=1)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vector = list[FiniteFloat]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, validate_default=True)


class Simulation(_Strict):
    """``[simulation]``: what to run and for how long."""

    solver: Literal["ddr", "sph"] = Field(
        "ddr",
        description='"ddr": Sakamoto et al. multi-fluid double density relaxation; '
        '"sph": the Müller et al. 2005 fluid-fluid SPH baseline (parameters in [sph]).',
    )
    dimensions: Literal[2, 3] = Field(3, description="2 or 3; every vector has this many entries.")
    time_step: Literal["fixed", "adaptive"] = Field(
        "fixed",
        description='"fixed": every step is dt long; "adaptive": each step is as long as the '
        "fastest particle (cfl), the solver's stability bound and dt allow, and shortened to "
        "land on the next frame (output.interval); runs to end_time (docs/time_steps.md).",
    )
    dt: PositiveFloat = Field(
        0.2,
        description='Time step, in scene time units (with time_step = "adaptive": the '
        "largest step allowed).",
    )
    cfl: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = Field(
        0.4,
        description='With time_step = "adaptive": the largest displacement of a particle in '
        "one step, as a fraction of h (dt <= cfl h / v_max).",
    )
    steps: Annotated[int, Field(ge=0)] | None = Field(
        None,
        description="Number of steps (give this or end_time; default 400; fixed steps only).",
    )
    end_time: NonNegFloat | None = Field(
        None,
        description="Simulated time to reach; fixed steps: steps = round(end_time / dt); "
        'required with time_step = "adaptive".',
    )
    kernel_radius: PositiveFloat = Field(1.0, description="h, the interaction radius.")
    gravity: Vector | None = Field(
        None, description="Gravity vector (default: -0.02 along the second axis, y up)."
    )
    seed: Annotated[int, Field(ge=0)] = Field(0, description="Seed for block jitter.")
    neighbour_skin: Annotated[float, Field(ge=0.0, le=1.0)] = Field(
        0.1,
        description="Verlet skin of the neighbour lists, as a fraction of h; lists are rebuilt "
        "once a particle has moved more than half of it (in the parallel order, before the "
        "impulse passes, a few such particles are patched instead). In the sequential order "
        "only speed depends on it; in the parallel order it also sets the grid cells, so the "
        "particle order (scripts/bench_run.py --skins compares values).",
    )
    threads: Literal["auto"] | PositiveInt = Field(
        "auto",
        description='Threads of the parallel passes. "auto": numba\'s thread count '
        "(NUMBA_NUM_THREADS) at most, fewer while other processes keep the cores busy "
        "(probed as the run goes, back up when they leave; each change is logged once); an "
        "integer: that many on every step (at most numba's). mfsim run --threads overrides "
        "it. Results do not depend on it (docs/performance.md).",
    )
    order: Literal["parallel", "sequential"] = Field(
        "parallel",
        description='"parallel": particles sorted by grid cell, passes run over slabs at '
        "least two cutoffs thick (even slabs at once, then odd), on all threads, results independent of "
        'the thread count; "sequential": the reference Gauss-Seidel order by particle index, '
        "one thread.",
    )

    @model_validator(mode="after")
    def _steps_or_end_time(self) -> "Simulation":
        if self.steps is not None and self.end_time is not None:
            raise ValueError("simulation: give steps or end_time, not both")
        if self.time_step == "adaptive":
            if self.steps is not None:
                raise ValueError(
                    'simulation.steps: not used with time_step = "adaptive" (the step count '
                    "follows the flow); give end_time, the simulated time to reach"
                )
            if self.end_time is None:
                raise ValueError(
                    'simulation.end_time: required with time_step = "adaptive" (the simulated '
                    "time to reach)"
                )
            if self.end_time <= 0.0:
                raise ValueError(
                    'simulation.end_time: must be greater than 0 with time_step = "adaptive"'
                )
        elif "cfl" in self.model_fields_set:
            raise ValueError(
                'simulation.cfl: only used with time_step = "adaptive" (fixed steps are dt long)'
            )
        return self

    @property
    def adaptive(self) -> bool:
        """Whether each step's length is chosen as the run goes (``time_step = "adaptive"``)."""
        return self.time_step == "adaptive"

    @property
    def n_steps(self) -> int:
        """Number of steps to run (``steps``, else ``round(end_time / dt)``, else 400). With
        adaptive steps: the fewest the run can take, ``ceil(end_time / dt)`` (every step at
        the largest dt); the run itself goes to ``end_time``."""
        if self.adaptive:
            return max(1, int(math.ceil(self.end_time / self.dt - 1e-9)))
        if self.steps is not None:
            return self.steps
        if self.end_time is not None:
            return int(round(self.end_time / self.dt))
        return 400


class InterfacePair(_Strict):
    """``[[ddr.interface_pairs]]``: k_interface for one pair of fluids (Sakamoto eq. (5))."""

    fluids: Annotated[list[str], Field(min_length=2, max_length=2)] = Field(
        description="The two fluids' names (order does not matter)."
    )
    strength: NonNegFloat = Field(description="k_interface between these two fluids.")


class DDR(_Strict):
    """``[ddr]``: parameters of the double density relaxation solver."""

    stiffness: NonNegFloat = Field(0.004, description="k, Sakamoto eq. (3).")
    near_stiffness: NonNegFloat = Field(0.01, description="k_near, Sakamoto eq. (4).")
    interface_strength: NonNegFloat = Field(
        0.0, description="k_interface, Sakamoto eq. (5); 0 switches the interface pass off."
    )
    interface_pairs: list[InterfacePair] = Field(
        default_factory=list, description="Per-pair overrides of interface_strength."
    )
    gravity_scaling: Literal["rest_density", "uniform"] = Field(
        "rest_density",
        description='"rest_density": g_i = g * rho0_i / reference_density (the paper); '
        '"uniform": the same g for every fluid.',
    )
    reference_density: PositiveFloat | None = Field(
        None, description="rho0_ref for gravity scaling (default: the densest fluid's)."
    )
    particle_mass: Literal["unit", "density"] = Field(
        "unit",
        description='"unit": every particle has the same mass and gravity follows '
        'gravity_scaling (the paper); "density": a particle of fluid f has mass '
        "[[fluids]] density times its block's spacing^d, gravity is the same for every "
        "fluid, and pair impulses and relaxation displacements are split by mass (momentum "
        "is conserved; docs/method.md (M20)).",
    )


PerFluid = NonNegFloat | dict[str, NonNegFloat]


class SPHInterfacePair(_Strict):
    """``[[sph.interface_pairs]]``: interface tension sigma_i of one fluid pair (MSKG05 eq. (11))."""

    fluids: Annotated[list[str], Field(min_length=2, max_length=2)] = Field(
        description="Two different fluids' names (order does not matter)."
    )
    tension: NonNegFloat = Field(description="sigma_i between these two fluids.")


class SPH(_Strict):
    """``[sph]``: parameters of the Müller, Solenthaler, Keiser, Gross 2005 SPH baseline.

    Per-fluid values are one number for every fluid or a table keyed by fluid name
    (``viscosity = {water = 3.5, oil = 10}``); fluids a table leaves out get 0 (or, for the
    deprecated ``rest_density``, their ``[[fluids]] density``). rho0_f, the rest mass density,
    is ``[[fluids]] density`` (default: ``[[fluids]] rest_density``).
    """

    stiffness: PositiveFloat = Field(20.0, description="k, MSKG05 eq. (7): p = k (rho - rho0).")
    density: Literal["mass", "number"] = Field(
        "mass",
        description='"mass": rho_i = sum_j m_j W_ij, MSKG05 eq. (2); "number": rho_i = m_i '
        "sum_j W_ij (Solenthaler and Pajarola 2008).",
    )
    rest_density: dict[str, PositiveFloat] | None = Field(
        None,
        description="Deprecated: set [[fluids]] density instead. Per-fluid rho0 "
        "override (default: [[fluids]] density, else rest_density).",
    )
    viscosity: PerFluid = Field(0.0, description="mu, MSKG05 eq. (9); 0 everywhere: no pass.")
    surface_tension: PerFluid = Field(
        0.0, description="sigma_s towards empty space, MSKG05 eq. (12), per particle's fluid."
    )
    interface_tension: NonNegFloat = Field(
        0.0, description="sigma_i between every two fluids, MSKG05 eq. (11)."
    )
    interface_pairs: list[SPHInterfacePair] = Field(
        default_factory=list, description="Per-pair overrides of interface_tension."
    )
    normal_threshold: NonNegFloat = Field(
        0.2, description="Tension acts only where |n| > normal_threshold / h (MCG03 sec. 3.3)."
    )
    particle_mass: Literal["spacing", "lattice"] = Field(
        "spacing",
        description='"spacing": m_f = rho0_f spacing_f^d (MSKG05); "lattice": m_f = rho0_f / '
        "(lattice kernel sum), so a seeded bulk lattice starts exactly at rest density.",
    )
    spacing: PositiveFloat | None = Field(
        None, description="Spacing for particle masses (default: each fluid's first block's)."
    )
    wall_restitution: Annotated[float, Field(ge=0.0, le=1.0)] = Field(
        0.0, description="Outward normal velocity at a wall becomes -restitution times itself."
    )


#: names of the box sides ``[domain] open`` may list (z_* only in 3D)
SIDES = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")


class Domain(_Strict):
    """``[domain]``: the box container; closed on every side unless ``open`` lists some."""

    min: Vector = Field(description="Lower corner of the box.")
    max: Vector = Field(description="Upper corner of the box.")
    open: list[str] = Field(
        default_factory=list,
        description="Sides of the box that are open (outflow): any of x_min, x_max, y_min, "
        "y_max, and z_min, z_max in 3D. A particle that crosses an open side leaves the "
        "simulation for good: from that step on it no longer interacts, is not projected or "
        "checked by the guards, and its last position is kept (frozen) in later frames. "
        "Default: none (a closed box).",
        json_schema_extra={"items": {"type": "string", "enum": list(SIDES)}, "uniqueItems": True},
    )
    walls: Literal["projection", "density"] = Field(
        "projection",
        description='How the closed sides act on the fluid: "projection" (positions are only '
        'clamped into the box) or "density" (each closed side, and each [[obstacles]] '
        "surface, also adds the density and pressure of a half-space of fluid at rest to the "
        "particles within h of it, docs/method.md (M22), so that the fluid next to a wall "
        "has the bulk's density).",
    )


class Obstacle(_Strict):
    """``[[obstacles]]``: a solid that particles collide with (projected out of it): a sphere,
    a box, the half-space behind a plane, or a closed triangle mesh (docs/obstacles.md).

    On contact the normal velocity into the solid becomes ``-restitution`` times itself and
    the tangential velocity loses the fraction ``friction``.
    """

    shape: Literal["sphere", "box", "plane", "mesh"] = Field(
        description='"sphere" (center, radius), "box" (min, max), "plane" (point, normal) or '
        '"mesh" (file; 3D only).'
    )
    center: Vector | None = Field(None, description="sphere: centre")
    radius: PositiveFloat | None = Field(None, description="sphere: radius")
    min: Vector | None = Field(None, description="box: lower corner")
    max: Vector | None = Field(None, description="box: upper corner")
    point: Vector | None = Field(None, description="plane: a point on it")
    normal: Vector | None = Field(
        None, description="plane: normal pointing into the fluid side (the solid is behind it)"
    )
    file: Annotated[str, Field(min_length=1)] | None = Field(
        None,
        description="mesh: a closed (watertight) triangle mesh, an OBJ, STL or PLY file, "
        "relative to the scene file (docs/obstacles.md)",
    )
    scale: PositiveFloat | None = Field(
        None, description="mesh: factor on the file's coordinates (default 1)"
    )
    translate: Vector | None = Field(
        None, description="mesh: added to the scaled coordinates (default zero)"
    )
    sdf_spacing: PositiveFloat | None = Field(
        None, description="mesh: spacing of its signed distance grid (default h/4)"
    )
    friction: Annotated[float, Field(ge=0.0, le=1.0)] = Field(
        0.0, description="Fraction of the tangential velocity lost on contact."
    )
    restitution: Annotated[float, Field(ge=0.0, le=1.0)] = Field(
        0.0, description="Fraction of the normal velocity into the solid bounced back."
    )


class Fluid(_Strict):
    """``[[fluids]]``: one fluid and its material parameters."""

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.+-]+$")] = (
        Field(description="Unique name (letters, digits, _ . + -); blocks and tables use it.")
    )
    rest_density: PositiveFloat = Field(
        10.0, description="rho0, kernel-sum units of Sakamoto eq. (1)."
    )
    tension: NonNegFloat = Field(1.0, description="k_tension, Sakamoto eqs. (3) and (4).")
    viscosity: NonNegFloat = Field(0.0, description="alpha (linear), Sakamoto eq. (7).")
    quadratic_viscosity: NonNegFloat = Field(
        0.0, description="beta (quadratic), Sakamoto eq. (7)."
    )
    density: PositiveFloat | None = Field(
        None,
        description="Mass density (mass per volume): the particle mass of [ddr] "
        'particle_mass = "density" and the SPH baseline\'s rho0 (default: rest_density).',
    )
    color: (
        Annotated[list[Annotated[float, Field(ge=0.0, le=1.0)]], Field(min_length=3, max_length=3)]
        | None
    ) = Field(None, description="RGB in [0, 1], for meshes and previews.")


class Block(_Strict):
    """``[[blocks]]``: particles of one fluid seeded on a lattice.

    A later block replaces earlier ones where they overlap.
    """

    fluid: str = Field(description="Name of a [[fluids]] entry.")
    shape: Literal["box", "sphere"] = Field(
        "box", description='"box" (min, max) or "sphere" (center, radius).'
    )
    min: Vector | None = Field(None, description="box: lower corner (inside the domain).")
    max: Vector | None = Field(None, description="box: upper corner (inside the domain).")
    center: Vector | None = Field(None, description="sphere: centre.")
    radius: PositiveFloat | None = Field(None, description="sphere: radius.")
    spacing: PositiveFloat | None = Field(None, description="Lattice spacing (default h/2).")
    velocity: Vector | None = Field(None, description="Initial velocity (default zero).")
    jitter: Annotated[float, Field(ge=0.0, le=0.5)] = Field(
        0.0, description="Random offset of each particle, as a fraction of spacing."
    )


class Emitter(_Strict):
    """``[[emitters]]``: an opening that pours particles of one fluid into the scene.

    Layers of particles (a lattice of ``spacing`` across the opening) enter at ``speed``
    along ``direction``, a new layer each time the last one has moved ``spacing`` downstream
    (``speed / spacing`` layers per time unit, timed from the simulated time), from ``start``
    to ``end``. A layer that would come closer than half a spacing to a particle already in
    the simulation waits (the emitter pauses until the opening is clear). Arrays for every
    particle the schedule can emit are allocated before the run ([Emitters](emitters.md)).
    """

    fluid: str = Field(description="Name of a [[fluids]] entry.")
    shape: Literal["disc", "rect"] = Field(
        "disc",
        description='"disc" (center, radius; in 2D a segment of half-length radius) or '
        '"rect" (center, size).',
    )
    center: Vector = Field(description="Centre of the opening (inside the domain).")
    direction: Vector = Field(description="Direction of the flow (any length but zero).")
    radius: PositiveFloat | None = Field(None, description="disc: radius of the opening.")
    size: list[PositiveFloat] | None = Field(
        None,
        description="rect: widths of the opening across the flow, one per other axis in "
        "order (direction along y in 3D: x then z; one entry in 2D).",
    )
    speed: PositiveFloat = Field(description="Speed of the entering particles.")
    spacing: PositiveFloat | None = Field(
        None,
        description="Particle spacing across and along the flow (default: the spacing of "
        "the fluid's first block, else h/2).",
    )
    start: NonNegFloat = Field(0.0, description="Simulated time of the first layer.")
    end: NonNegFloat | None = Field(
        None, description="No layer is due from this time on (default: the end of the run)."
    )


class Output(_Strict):
    """``[output]``: where and how often frames are stored."""

    path: Annotated[str, Field(min_length=1)] = Field(
        "out.h5", description="HDF5 frame file; the command line's -o overrides it."
    )
    every: Annotated[int, Field(ge=1)] = Field(
        10, description="Steps per stored frame (fixed steps; the last step is always stored)."
    )
    interval: PositiveFloat | None = Field(
        None,
        description="Simulated time between stored frames, required with simulation.time_step "
        '= "adaptive" (instead of every): frames land on 0, interval, 2 interval, ... and on '
        "end_time.",
    )
    precision: Literal["float32", "float64"] = Field(
        "float32", description="Floating type of stored frames."
    )
    velocities: bool = Field(True, description="Store velocities in each frame.")
    checkpoint_every: Annotated[int, Field(ge=0)] = Field(
        50,
        description="Steps per checkpoint (the state a resumed run continues from exactly); "
        "0: only the checkpoints of step 0, of an interruption and of the end.",
    )


class Scene(_Strict):
    """A whole scene file."""

    simulation: Simulation = Field(default_factory=Simulation)
    ddr: DDR = Field(default_factory=DDR)
    sph: SPH = Field(default_factory=SPH)
    domain: Domain
    fluids: Annotated[list[Fluid], Field(min_length=1, max_length=255)]
    blocks: Annotated[list[Block], Field(min_length=1)]
    obstacles: list[Obstacle] = Field(default_factory=list)
    emitters: list[Emitter] = Field(default_factory=list)
    output: Output = Field(default_factory=Output)
    #: the folder that relative paths in the scene (mesh files) start from: the scene file's
    #: (:func:`mfsim.config.load.load_scene`), else the working directory
    _base_dir: Path | None = PrivateAttr(default=None)

    @property
    def base_dir(self) -> Path:
        """Where relative paths in the scene start (the scene file's folder, else ".")."""
        return self._base_dir if self._base_dir is not None else Path(".")

    @model_serializer(mode="wrap")
    def _drop_unused(self, handler):
        """Dumps leave out the keys the time-step mode does not use (``output.every`` with
        adaptive steps; ``simulation.cfl`` and ``output.interval`` with fixed ones), so that a
        dumped scene validates again (they are errors when given)."""
        data = handler(self)
        if isinstance(data, dict):
            sim, out = data.get("simulation"), data.get("output")
            if self.simulation.adaptive:
                if isinstance(out, dict):
                    out.pop("every", None)
            else:
                if isinstance(sim, dict):
                    sim.pop("cfl", None)
                if isinstance(out, dict):
                    out.pop("interval", None)
        return data

    # -- cross-field rules -------------------------------------------------------------
    @model_validator(mode="after")
    def _check_consistency(self) -> "Scene":
        d = self.simulation.dimensions

        def vec(path: str, v: list[float] | None) -> None:
            if v is not None and len(v) != d:
                raise ValueError(
                    f"{path}: expected {d} entries (simulation.dimensions = {d}), got {len(v)}"
                )

        vec("simulation.gravity", self.simulation.gravity)
        vec("domain.min", self.domain.min)
        vec("domain.max", self.domain.max)
        for a in range(d):
            if not self.domain.max[a] > self.domain.min[a]:
                raise ValueError(
                    f"domain.max[{a}]: must be greater than domain.min[{a}] "
                    f"({self.domain.max[a]} <= {self.domain.min[a]})"
                )

        allowed = ", ".join(SIDES[: 2 * d])
        for k, side in enumerate(self.domain.open):
            if side not in SIDES:
                raise ValueError(f'domain.open: unknown side "{side}" (allowed: {allowed})')
            if SIDES.index(side) >= 2 * d:
                raise ValueError(
                    f'domain.open: "{side}" is not a side of a {d}D domain (allowed: {allowed})'
                )
            if side in self.domain.open[:k]:
                raise ValueError(
                    f'domain.open: side "{side}" is listed twice (allowed: {allowed})'
                )

        names = [f.name for f in self.fluids]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise ValueError(f'fluids[{i}].name: fluid name "{n}" is used twice')

        h = self.simulation.kernel_radius
        lo, hi = self.domain.min, self.domain.max
        for b, blk in enumerate(self.blocks):
            p = f"blocks[{b}]"
            if blk.fluid not in names:
                raise ValueError(
                    f'{p}.fluid: unknown fluid "{blk.fluid}" (known: {", ".join(names)})'
                )
            for key in ("min", "max", "center", "velocity"):
                vec(f"{p}.{key}", getattr(blk, key))
            if blk.shape == "box":
                for key in ("min", "max"):
                    if getattr(blk, key) is None:
                        raise ValueError(f"{p}.{key}: a box block needs min and max")
                for key in ("center", "radius"):
                    if getattr(blk, key) is not None:
                        raise ValueError(f"{p}.{key}: not used by a box block (use min and max)")
                bmin, bmax = blk.min, blk.max
                for a in range(d):
                    if not bmax[a] > bmin[a]:
                        raise ValueError(f"{p}.max[{a}]: must be greater than {p}.min[{a}]")
            else:
                for key in ("center", "radius"):
                    if getattr(blk, key) is None:
                        raise ValueError(f"{p}.{key}: a sphere block needs center and radius")
                for key in ("min", "max"):
                    if getattr(blk, key) is not None:
                        raise ValueError(
                            f"{p}.{key}: not used by a sphere block (use center and radius)"
                        )
                bmin = [c - blk.radius for c in blk.center]
                bmax = [c + blk.radius for c in blk.center]
            key = "min" if blk.shape == "box" else "center"
            for a in range(d):
                if bmin[a] < lo[a] or bmax[a] > hi[a]:
                    raise ValueError(
                        f"{p}.{key}: block extends outside the domain along axis {a} "
                        f"([{bmin[a]}, {bmax[a]}] not inside [{lo[a]}, {hi[a]}])"
                    )
            spacing = blk.spacing if blk.spacing is not None else 0.5 * h
            if spacing > 0 and blk.shape == "box":
                count = 1.0
                for a in range(d):
                    count *= max(1.0, math.floor((bmax[a] - bmin[a]) / spacing + 1e-9))
                if count > 2e8:
                    raise ValueError(
                        f"{p}.spacing: {spacing} would seed about {count:.3g} particles "
                        "(more than 2e8); use a larger spacing"
                    )

        needs = {
            "sphere": ("center", "radius"),
            "box": ("min", "max"),
            "plane": ("point", "normal"),
            "mesh": ("file",),
        }
        optional = {"mesh": ("scale", "translate", "sdf_spacing")}
        keys = ("center", "radius", "min", "max", "point", "normal", "file")
        keys += optional["mesh"]
        for k, obs in enumerate(self.obstacles):
            p = f"obstacles[{k}]"
            if obs.shape == "mesh" and d != 3:
                raise ValueError(
                    f'{p}.shape: "mesh" obstacles need simulation.dimensions = 3 (a triangle '
                    "mesh bounds a 3D solid)"
                )
            for key in ("center", "min", "max", "point", "normal", "translate"):
                vec(f"{p}.{key}", getattr(obs, key))
            for key in keys:
                given = getattr(obs, key) is not None
                if key in needs[obs.shape] and not given:
                    raise ValueError(
                        f"{p}.{key}: a {obs.shape} obstacle needs {' and '.join(needs[obs.shape])}"
                    )
                if key not in needs[obs.shape] + optional.get(obs.shape, ()) and given:
                    raise ValueError(
                        f"{p}.{key}: not used by a {obs.shape} obstacle (use "
                        f"{' and '.join(needs[obs.shape])})"
                    )
            if obs.shape == "box":
                for a in range(d):
                    if not obs.max[a] > obs.min[a]:
                        raise ValueError(f"{p}.max[{a}]: must be greater than {p}.min[{a}]")
            if obs.shape == "plane" and not any(c != 0.0 for c in obs.normal):
                raise ValueError(f"{p}.normal: must not be the zero vector")

        _check_emitters(self, names, vec)

        out, adaptive = self.output, self.simulation.adaptive
        if adaptive and "every" in out.model_fields_set:
            raise ValueError(
                'output.every: not used with simulation.time_step = "adaptive" (steps differ in '
                "length); give output.interval, the simulated time between frames"
            )
        if adaptive and out.interval is None:
            raise ValueError(
                'output.interval: required with simulation.time_step = "adaptive" (the '
                "simulated time between frames)"
            )
        if not adaptive and out.interval is not None:
            raise ValueError(
                'output.interval: only used with simulation.time_step = "adaptive" (fixed '
                "steps store a frame every output.every steps)"
            )

        ddr = self.ddr
        if ddr.particle_mass == "density":
            # buoyancy comes from the masses; scaled gravity would count it twice
            if "gravity_scaling" in ddr.model_fields_set and ddr.gravity_scaling != "uniform":
                raise ValueError(
                    f"ddr.gravity_scaling: {ddr.gravity_scaling!r} is not allowed with "
                    'ddr.particle_mass = "density" (gravity acts alike on every fluid there: '
                    'use "uniform" or leave the key out)'
                )
            ddr.gravity_scaling = "uniform"

        for k, pair in enumerate(self.ddr.interface_pairs):
            for name in pair.fluids:
                if name not in names:
                    raise ValueError(
                        f'ddr.interface_pairs[{k}].fluids: unknown fluid "{name}" '
                        f"(known: {', '.join(names)})"
                    )

        for key in ("rest_density", "viscosity", "surface_tension"):
            table = getattr(self.sph, key)
            if isinstance(table, dict):
                for name in table:
                    if name not in names:
                        raise ValueError(
                            f'sph.{key}.{name}: unknown fluid "{name}" (known: {", ".join(names)})'
                        )
        for k, pair in enumerate(self.sph.interface_pairs):
            for name in pair.fluids:
                if name not in names:
                    raise ValueError(
                        f'sph.interface_pairs[{k}].fluids: unknown fluid "{name}" '
                        f"(known: {', '.join(names)})"
                    )
            if pair.fluids[0] == pair.fluids[1]:
                raise ValueError(
                    f"sph.interface_pairs[{k}].fluids: needs two different fluids "
                    f'(got "{pair.fluids[0]}" twice)'
                )
        return self

    @model_validator(mode="after")
    def _check_runnable(self) -> "Scene":
        from mfsim.config.checks import check_scene

        check_scene(self)
        return self

    # -- derived values ------------------------------------------------------------------
    @property
    def gravity(self) -> list[float]:
        """The gravity vector, with the documented default filled in."""
        if self.simulation.gravity is not None:
            return list(self.simulation.gravity)
        g = [0.0] * self.simulation.dimensions
        g[1] = -0.02
        return g


def _check_emitters(scene: Scene, names: list[str], vec) -> None:
    """The rules of ``[[emitters]]``: a known fluid, a non-zero direction, the opening's keys,
    the opening inside the domain and not all inside one analytic obstacle's solid, start
    before end (each raises naming the key; speed and spacing > 0 are the fields' own rules).
    An emitter that starts after the run ends is valid and emits nothing."""
    from mfsim.config.checks import _inside_obstacle
    from mfsim.scene.emitters import emitter_spacing, opening_points

    d = scene.simulation.dimensions
    lo, hi = scene.domain.min, scene.domain.max
    for k, em in enumerate(scene.emitters):
        p = f"emitters[{k}]"
        if em.fluid not in names:
            raise ValueError(f'{p}.fluid: unknown fluid "{em.fluid}" (known: {", ".join(names)})')
        vec(f"{p}.center", em.center)
        vec(f"{p}.direction", em.direction)
        if not any(c != 0.0 for c in em.direction):
            raise ValueError(f"{p}.direction: must not be the zero vector")
        if em.shape == "disc":
            if em.radius is None:
                raise ValueError(f"{p}.radius: a disc emitter needs center and radius")
            if em.size is not None:
                raise ValueError(f"{p}.size: not used by a disc emitter (use radius)")
        else:
            if em.size is None:
                raise ValueError(f"{p}.size: a rect emitter needs center and size")
            if em.radius is not None:
                raise ValueError(f"{p}.radius: not used by a rect emitter (use size)")
            if len(em.size) != d - 1:
                raise ValueError(
                    f"{p}.size: expected {d - 1} entr{'y' if d == 2 else 'ies'} (the widths "
                    f"across the flow in {d}D), got {len(em.size)}"
                )
        if em.end is not None and not em.start < em.end:
            raise ValueError(f"{p}.end: must be greater than {p}.start ({em.end} <= {em.start})")
        spacing = emitter_spacing(scene, em)
        pts = opening_points(em, spacing)
        for a in range(d):
            if float(pts[:, a].min()) < lo[a] or float(pts[:, a].max()) > hi[a]:
                raise ValueError(
                    f"{p}.center: the opening extends outside the domain along axis {a} "
                    f"([{float(pts[:, a].min()):g}, {float(pts[:, a].max()):g}] not inside "
                    f"[{lo[a]}, {hi[a]}])"
                )
        for j, obs in enumerate(scene.obstacles):
            if all(_inside_obstacle(obs, x, x) for x in pts.tolist()):
                raise ValueError(
                    f"{p}.center: the opening lies inside obstacles[{j}] (a {obs.shape}); "
                    "every particle it emitted would start inside the solid"
                )
