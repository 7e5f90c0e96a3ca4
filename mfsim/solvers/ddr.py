"""The multi-fluid double density relaxation solver (Sakamoto et al., on Clavet et al. 2005).

:class:`DDRSolver` assembles a *plan*: the list of passes this scene needs, each bound to the
kernel variant that fits it. Physics a scene does not use is not in the plan (no interface pass
when every k_interface is 0, no viscosity pass when every alpha and beta is 0, no gravity pass
without gravity, the one-fluid kernels with no label reads when there is one fluid). One step
runs the plan in order, which is docs/method.md section 1:

    1 gravity      v += dt g_L                 (rest-density scaling, Sakamoto sec. 4.1;
                                                uniform with particle_mass = "density")
    2 interface    pair impulses, eqs. (5)-(6)
      viscosity    pair impulses, eqs. (7)-(8)
    3 predict      x_prev = x, x += dt v
    4 relax        double density relaxation, eqs. (1)-(4)
    5 obstacles    project out of [[obstacles]] (friction, restitution), if there are any
      walls        project into the box (onto its closed sides, when some are open)
    6 velocity     v = (x - x_prev) / dt
      outflow      particles beyond an open side leave, if the scene opens one

Neighbour lists (with a skin) are refreshed before the first pair pass and before relaxation,
and rebuilt only when a particle has moved more than half the skin. Before the impulse passes
(parallel order) a few such movers are patched instead: the lists are kept and the pairs they
lack are found around the movers and taken after the listed ones
(:meth:`SortedNeighbourList.refresh`). Relaxation and the walls move a few particles past half
the skin every step, so this saves one of the two builds a step would need. The impulse
passes move no particle, so they then take the listed upper halves cut to the pairs within h
(:meth:`~mfsim.solvers.neighbours.NeighbourList.cut_near`; the same pairs in the same order,
so the same results, without the branch over the skin's entries).

Two orders (``[simulation] order``):

* ``"sequential"``, the reference: particles in seeding order, every pass one Gauss-Seidel
  sweep by index (what the tests' Clavet oracle does), one thread.
* ``"parallel"``: at every list rebuild the particles are re-sorted by grid cell (the longest
  axis slowest), which makes slabs (at least two cutoffs thick, cut where their work is equal:
  :func:`~mfsim.solvers.neighbours.slab_edges`) contiguous index ranges; each pair pass
  sweeps all even slabs at once, then all odd ones, each slab in index order. Slabs of one
  parity share no particle and no neighbour, so this is race-free, still Gauss-Seidel within a
  slab, and gives bit-identical results for any number of threads.

3D scenes run the pair passes from :mod:`mfsim.solvers.ddr_kernels_3d` (the same arithmetic in
the same order, written out for three components: bit-identical results, about 1.5-2x faster);
2D scenes run the dimension-generic reference kernels of :mod:`mfsim.solvers.ddr_kernels`.

Open sides (``[domain] open``, :mod:`mfsim.solvers.outflow`): the arrays keep all n
particles, and the active ones are the prefix ``[0, n_active)`` of the current order; the plan
runs over prefix views. The outflow pass moves the particles that left to the tail (a stable
partition), shrinks ``n_active``, forces a list rebuild and re-makes the plan.

Emitters (``[[emitters]]``, :mod:`mfsim.solvers.emit`): the particles they can emit are
reserved behind the active prefix (and those that left); after each step the layers due enter
at the end of the prefix, the lists are rebuilt and the plan re-made, as after an outflow.

Frames are always written in seeding order (:meth:`DDRSolver.frame_arrays`).

Mass model (``[ddr] particle_mass``, docs/method.md (M20)): with ``"unit"`` (the paper) every
particle has the same mass and every pair's impulse and displacement is split in halves. With
``"density"`` particle i has mass m_i (``SceneArrays.mass``), gravity is uniform, and the pair
passes are the ``*_mass`` kernels, which split each pair's change as m_j / (m_i + m_j) for i
and m_i / (m_i + m_j) for j. Those shares are exactly 1/2 when all masses are equal, so such a
scene runs the unit-mass kernels (the same results bit for bit, without the per-pair shares).
``mass`` follows the particles' order: it is gathered from the seeding-order masses through
``ids`` after every re-sort and outflow, and after :meth:`DDRSolver.set_state` (so a
checkpoint needs no masses of its own).
"""

from __future__ import annotations

import numpy as np

from mfsim.errors import InputError
from mfsim.scene.build import SceneArrays
from mfsim.scene.calibrate import spacing_at_rest
from mfsim.solvers import ddr_kernels as K
from mfsim.solvers import ddr_kernels_3d as K3
from mfsim.solvers import outflow as O
from mfsim.solvers import walls as W
from mfsim.solvers.neighbours import (
    NeighbourList,
    SortedNeighbourList,
    permute_state,
    seeding_order,
)
from mfsim.solvers.plan import Pass, PlanSolver
from mfsim.solvers.timestep import ddr_stable_dt


def masses_differ(mass: np.ndarray | None) -> bool:
    """Whether the mass model needs its mass-split kernels: some particle masses (n,) differ.
    With all masses equal (or no masses: the unit model) the shares are exactly 1/2 and the
    unit-mass kernels give the same results."""
    return mass is not None and mass.shape[0] > 0 and not bool(np.all(mass == mass[0]))


class DDRSolver(PlanSolver):
    """State and plan of one DDR simulation.

    Attributes ``x``, ``v`` (n, d) float64 and ``labels`` (n,) int32 are the particle state in
    the solver's current order; ``ids`` (n,) int64 maps it to seeding order (particle ``i`` is
    seeded particle ``ids[i]``). ``time`` and ``step_index`` count progress. ``n_active``: the
    particles still in the simulation are ``[0, n_active)`` (all n unless a side is open).
    ``mass`` (n,) float64, in the current order: the particle masses of
    ``particle_mass = "density"`` when they differ (the mass-split kernels run), else None.
    """

    name = "ddr"

    def __init__(self, arrays: SceneArrays):
        self.arrays = a = arrays
        self.order = a.order
        self.x = np.ascontiguousarray(a.positions, dtype=np.float64).copy()
        self.v = np.ascontiguousarray(a.velocities, dtype=np.float64).copy()
        self.labels = np.ascontiguousarray(a.labels, dtype=np.int32).copy()
        self.ids = np.arange(a.n, dtype=np.int64)
        self.x_prev = self.x.copy()
        self._tmp_rows = np.empty_like(self.x)
        self._tmp_rows2 = np.empty_like(self.x)
        self._tmp_ints = np.empty(a.n, dtype=np.int64)
        self._tmp_labels = np.empty(a.n, dtype=np.int32)
        self.step_index = 0
        self.time = 0.0
        self.dt = float(a.dt)  # the step's dt: the passes read it when they run
        self.n_active = a.n_seeded  # emitters: reserved particles wait behind the seeded ones
        self._perm = np.empty(a.n if a.has_open_sides else 0, dtype=np.int64)
        self.mass = a.mass.astype(np.float64, copy=True) if masses_differ(a.mass) else None
        # seeding-order masses, the solver's own: emission writes those of emitted particles
        self._mass_seed = a.mass.copy() if a.mass is not None else None
        # the lighter particle of a pair takes the larger share (over every mass the run can
        # hold: emitters' reserved particles included, whatever order they are emitted in)
        self._share = 0.5
        if self.mass is not None:
            self._share = float(a.mass.max() / (a.mass.min() + a.mass.max()))
        if self.order == "parallel":
            self.neighbours: NeighbourList = SortedNeighbourList(a.h, a.skin)
        else:
            self.neighbours = NeighbourList(a.h, a.skin)
        self.pass_seconds: dict[str, float] = {}
        self.plan: list[Pass] = self._make_plan()
        self._start_emission()

    # -- emission ([[emitters]], mfsim.solvers.emit) ---------------------------------------
    def _emission_arrays(self) -> tuple:
        """The per-particle arrays in the current order (emission rotates their tails)."""
        return (self.x, self.v, self.x_prev, self.labels, self.ids)

    def _place(self, rows: slice, e: int) -> None:
        """Rows of newly emitted particles of emitter e (x, v, labels set): at rest between
        x_prev and x, masses in seeding order."""
        self.x_prev[rows] = self.x[rows]
        if self._mass_seed is not None:
            self._mass_seed[self.ids[rows]] = self.arrays.emitters.mass[e]

    def _emitted(self, n_before: int) -> None:
        self._sync_mass()
        super()._emitted(n_before)

    # -- neighbours and particle order --------------------------------------------------
    def _refresh(self, patch: bool = False, near: bool = False, v_live: bool = True) -> None:
        """Rebuild the lists if needed; in parallel order also re-sort the particles. With
        ``patch`` (before the impulse passes) a few movers get their missing pairs instead of
        a rebuild (:meth:`SortedNeighbourList.refresh`); with ``near`` the upper halves are
        then cut to the pairs within h, which the impulse passes take
        (:meth:`NeighbourList.cut_near`: they move no particle, so these pairs hold for them).
        ``v_live`` False: v is not re-sorted (before relaxation: step 6 overwrites it)."""
        nb, na = self.neighbours, self.n_active
        if isinstance(nb, SortedNeighbourList):
            perm = nb.refresh(self.x[:na], patch=patch)  # permutes x itself
            if perm is not None:
                permute_state(
                    perm,
                    self.v[:na],
                    self.x_prev[:na],
                    self.labels[:na],
                    self.ids[:na],
                    self._tmp_rows[:na],
                    self._tmp_rows2[:na],
                    self._tmp_labels[:na],
                    self._tmp_ints[:na],
                    v_live,
                )
                self._sync_mass()
        else:
            nb.refresh(self.x[:na])
        if near:
            nb.cut_near(self.x[:na])

    def _sync_mass(self) -> None:
        """mass (current order) from the seeding-order masses: mass[i] = m[ids[i]]."""
        if self.mass is not None:
            np.take(self._mass_seed, self.ids, out=self.mass, mode="clip")

    def _pairs(self, name: str, detail: str, kernel, slab_kernel, args: tuple, upper: bool):
        """A pair pass: the sequential kernel over [0, n) or its slab driver. ``args``: the
        kernel's arguments before dt; dt (``self.dt``, the step's) is read when the pass runs."""
        nb, n = self.neighbours, self.n_active
        if self.order == "parallel":
            if upper:  # the listed pairs (cut to h) by slabs, then (in order, one thread) the
                # patched ones
                def run():
                    dt = self.dt
                    slab_kernel(
                        *args, dt, nb.near_ends, nb.near_indices, nb.upper, nb.slabs, nb.tasks
                    )
                    if nb.n_extra:
                        kernel(
                            *args,
                            dt,
                            nb.extra_offsets,
                            nb.extra_indices,
                            nb.extra_offsets,
                            *nb.extra_rows,
                        )

                # warm_up compiles the patched pairs' kernel too (over no particle)
                self._warm.append(
                    lambda: kernel(
                        *args, self.dt, nb.extra_offsets, nb.extra_indices, nb.extra_offsets, 0, 0
                    )
                )
            else:

                def run():
                    slab_kernel(*args, self.dt, nb.offsets, nb.indices, nb.slabs, nb.tasks)
        elif upper:

            def run():
                kernel(*args, self.dt, nb.near_ends, nb.near_indices, nb.upper, 0, n)
        else:

            def run():
                kernel(*args, self.dt, nb.offsets, nb.indices, 0, n)

        return Pass(name, detail, run)

    # -- the plan -------------------------------------------------------------------------
    def _make_plan(self) -> list[Pass]:
        self._warm: list = []  # calls that compile kernels the plan may need late
        a = self.arrays
        na = self.n_active  # the active prefix (all particles unless some left)
        x, v, lab = self.x[:na], self.v[:na], self.labels[:na]
        h = a.h  # dt: self.dt, read by every pass when it runs (adaptive steps change it)
        one = a.n_fluids == 1
        # pair passes: the 3D forms (same results, x_i in registers, branch-free relaxation)
        # or the dimension-generic reference kernels
        P = K3 if a.d == 3 else K
        plan: list[Pass] = []
        # before relaxation v is dead (step 6 sets it from x and x_prev): not re-sorted. A pass
        # between this refresh and the velocity pass must not read v (test_parallel checks
        # that frames are the same as with v re-sorted)
        refresh = Pass("neighbours", "refresh lists (skin)", lambda: self._refresh(v_live=False))

        # 1. gravity
        if np.any(a.gravity != 0.0):
            if one or np.all(a.gravity == a.gravity[0]):
                g = np.ascontiguousarray(a.gravity[0])
                plan.append(
                    Pass("gravity", "uniform", lambda: K.apply_gravity_uniform(v, g, self.dt))
                )
            else:
                grav = a.gravity
                plan.append(
                    Pass(
                        "gravity",
                        "per fluid (rest-density scaling)",
                        lambda: K.apply_gravity(v, lab, grav, self.dt),
                    )
                )

        # 2. pair impulses on the velocities of the start of the step
        # the mass model with unequal masses: the mass-split kernels (multi-fluid forms, which
        # also serve one fluid seeded at several spacings)
        mass = self.mass[:na] if self.mass is not None else None
        kint = a.interface
        use_interface = bool(np.any(kint > 0.0))
        use_viscosity = bool(np.any(a.viscosity > 0.0) or np.any(a.quadratic_viscosity > 0.0))
        if use_interface or use_viscosity:
            detail = (
                "refresh lists (skin, patched for movers)"
                if self.order == "parallel"
                else "refresh lists (skin)"
            )
            plan.append(
                Pass(
                    "neighbours",
                    detail + "; rows cut to h",
                    lambda: self._refresh(patch=True, near=True),
                )
            )
        if use_interface:
            if mass is not None:
                plan.append(
                    self._pairs(
                        "interface",
                        "eqs. (5)-(6), split by mass",
                        P.interface_impulses_mass,
                        P.interface_impulses_mass_slabs,
                        (x, v, lab, mass, kint, h),
                        upper=True,
                    )
                )
            elif one:
                k0 = float(kint[0, 0])
                plan.append(
                    self._pairs(
                        "interface",
                        f"cohesion, eq. (5), k={k0:g}",
                        P.cohesion_impulses,
                        P.cohesion_impulses_slabs,
                        (x, v, k0, h),
                        upper=True,
                    )
                )
            else:
                plan.append(
                    self._pairs(
                        "interface",
                        "attract like / repel unlike, eqs. (5)-(6)",
                        P.interface_impulses,
                        P.interface_impulses_slabs,
                        (x, v, lab, kint, h),
                        upper=True,
                    )
                )
        if use_viscosity:
            if mass is not None:
                plan.append(
                    self._pairs(
                        "viscosity",
                        "per-fluid alpha, beta, eqs. (7)-(8), split by mass",
                        P.viscosity_impulses_mass,
                        P.viscosity_impulses_mass_slabs,
                        (x, v, lab, mass, a.viscosity, a.quadratic_viscosity, h),
                        upper=True,
                    )
                )
            elif one:
                al, be = float(a.viscosity[0]), float(a.quadratic_viscosity[0])
                plan.append(
                    self._pairs(
                        "viscosity",
                        f"eqs. (7)-(8), alpha={al:g} beta={be:g}",
                        P.viscosity_impulses_single,
                        P.viscosity_impulses_single_slabs,
                        (x, v, al, be, h),
                        upper=True,
                    )
                )
            else:
                plan.append(
                    self._pairs(
                        "viscosity",
                        "per-fluid alpha, beta, eqs. (7)-(8)",
                        P.viscosity_impulses,
                        P.viscosity_impulses_slabs,
                        (x, v, lab, a.viscosity, a.quadratic_viscosity, h),
                        upper=True,
                    )
                )

        # 3. prediction
        xp = self.x_prev[:na]
        plan.append(Pass("predict", "x_prev = x; x += dt v", lambda: K.predict(x, xp, v, self.dt)))

        # 4. double density relaxation
        plan.append(refresh)
        k, kn = a.stiffness, a.near_stiffness
        if a.walls == "density":
            plan.append(self._density_walls(x, lab, mass))
        elif mass is not None:
            plan.append(
                self._pairs(
                    "relax",
                    f"multi-fluid DDR, eqs. (1)-(4), {a.n_fluids} "
                    "fluid(s), displacements split by mass",
                    P.relax_multi_mass,
                    P.relax_multi_mass_slabs,
                    (x, lab, mass, a.rest_density, a.tension, k, kn, h),
                    upper=False,
                )
            )
        elif one:
            kt = float(a.tension[0])
            plan.append(
                self._pairs(
                    "relax",
                    "Clavet double density relaxation (one fluid)",
                    P.relax_single,
                    P.relax_single_slabs,
                    (x, float(a.rest_density[0]), kt * k, kt * kn, h),
                    upper=False,
                )
            )
        else:
            plan.append(
                self._pairs(
                    "relax",
                    f"multi-fluid DDR, eqs. (1)-(4), {a.n_fluids} fluids",
                    P.relax_multi,
                    P.relax_multi_slabs,
                    (x, lab, a.rest_density, a.tension, k, kn, h),
                    upper=False,
                )
            )

        # 5. walls, 6. velocities
        lo, hi = a.domain_min, a.domain_max
        if a.obstacle_kind.shape[0] > 0:
            ob = (
                a.obstacle_kind,
                a.obstacle_a,
                a.obstacle_b,
                a.obstacle_radius,
                a.obstacle_friction,
                a.obstacle_restitution,
                a.obstacle_sdf,
                a.obstacle_sdf_start,
                a.obstacle_sdf_dims,
            )
            plan.append(
                Pass(
                    "obstacles",
                    f"{a.obstacles_summary()}, friction, restitution",
                    lambda: K.obstacle_collisions(x, xp, self.dt, *ob),
                )
            )
        if a.has_open_sides:
            olo, ohi, sides = a.open_lo, a.open_hi, ", ".join(a.open_side_names())
            plan.append(
                Pass(
                    "walls", f"box open at {sides}", lambda: O.box_walls_open(x, lo, hi, olo, ohi)
                )
            )
        else:
            plan.append(Pass("walls", "closed box", lambda: K.box_walls(x, lo, hi)))
        plan.append(
            Pass("velocity", "v = (x - x_prev) / dt", lambda: K.update_velocity(x, xp, v, self.dt))
        )
        if a.has_open_sides:
            plan.append(Pass("outflow", f"particles beyond {sides} leave", self._outflow))
        return plan

    def _density_walls(self, x, lab, mass) -> Pass:
        """The relaxation pass with density walls, docs/method.md (M22) (one kernel for one
        fluid or several: eq. (3) with one fluid is Clavet's P = k (rho - rho0))."""
        if mass is not None:
            raise InputError(
                'domain.walls: "density" needs equal particle masses (particle_mass = "unit", '
                "or one spacing and density for every fluid)"
            )
        a = self.arrays
        d, h = a.d, a.h
        n0h = np.array(
            [
                (h / spacing_at_rest(float(r), h, d, a.stiffness, a.near_stiffness)) ** d
                for r in a.rest_density
            ]
        )
        wlo, whi = W.closed_flags(a.open_lo, a.open_hi, d)
        args = (x, lab, a.rest_density, a.tension, n0h, a.stiffness, a.near_stiffness, h)
        tail = (a.domain_min, a.domain_max, wlo, whi, W.ddr_table(d), a.n_fluids == 1)
        tail += W.obstacle_arrays(a)
        nb = self.neighbours
        if self.order == "parallel":

            def run():
                W.relax_walls_slabs(
                    *args, self.dt, nb.offsets, nb.indices, nb.slabs, nb.tasks, *tail
                )
        else:

            def run():
                W.relax_walls(*args, self.dt, nb.offsets, nb.indices, 0, self.n_active, *tail)

        return Pass(
            "relax",
            f"multi-fluid DDR, eqs. (1)-(4), {a.n_fluids} fluid(s), density walls (M22)",
            run,
        )

    def _outflow(self) -> None:
        """Move the active particles beyond an open side to the tail; re-make the plan."""
        a, na = self.arrays, self.n_active
        keep = O.remove_outflow(
            na,
            a.domain_min,
            a.domain_max,
            a.open_lo,
            a.open_hi,
            self._perm,
            ((self.x, self._tmp_rows), (self.v, self._tmp_rows), (self.x_prev, self._tmp_rows)),
            ((self.labels, self._tmp_labels), (self.ids, self._tmp_ints)),
        )
        if keep != na:
            self._sync_mass()
            self._set_active(keep)

    def _summary(self) -> str:
        kernels = "3D pair kernels" if self.arrays.d == 3 else "generic pair kernels"
        a = self.arrays
        if a.particle_mass == "density":
            masses = (
                "masses split the pairs"
                if self.mass is not None
                else "equal masses: unit-mass kernels"
            )
            mass = f", particle_mass density ({masses})"
        else:
            mass = ""
        return f"{self.order} order, {kernels}{mass}"

    def frame_arrays(self, dtype=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, v, labels) in seeding order, for output: the state arrays themselves while the
        order is the seeding order (sequential, nobody left), else new arrays, with x and v of
        float type ``dtype`` (default float64; float32 frames get theirs rounded in the same
        pass)."""
        if self.order == "sequential" and self.n_active == self.arrays.n:
            return self.x, self.v, self.labels
        return seeding_order(self.ids, self.x, self.v, self.labels, dtype)

    def state(self) -> dict:
        """Everything needed to continue this run bit for bit (copies), in the current order:
        x, v (n, d), labels (n,), ids (n,) (current index -> seeding index), x_ref (n, d) (the
        positions the neighbour lists were built from, as rebuild times depend on it),
        lists_built (0 before the first build, when x_ref is just a copy of x), n_active, step,
        time, dt (the last step's).
        """
        nb = self.neighbours
        built = nb._x_ref is not None
        x_ref = nb._x_ref.copy() if built else self.x.copy()
        return {
            "x": self.x.copy(),
            "v": self.v.copy(),
            "labels": self.labels.copy(),
            "ids": self.ids.copy(),
            "x_ref": x_ref,
            "lists_built": int(built),
            "n_active": self.n_active,
            "step": self.step_index,
            "time": self.time,
            "dt": self.dt,
            **self._emission_state(),
        }

    def _emission_state(self) -> dict:
        """The emitters' progress and the masses of the emitted particles (seeding order)."""
        if self.emission is None:
            return {}
        st = self.emission.state()
        if self._mass_seed is not None:
            st["emit_mass"] = self._mass_seed[self.arrays.n_seeded :].copy()
        return st

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`state`: the same order, lists rebuilt from the same positions."""
        n_active = int(state.get("n_active", self.arrays.n))  # absent: written before outflow
        if self.emission is not None:
            self.emission.set_state(state)
            if self._mass_seed is not None:
                self._mass_seed[self.arrays.n_seeded :] = state["emit_mass"]
        if n_active != self.n_active:
            self._set_active(n_active)
        self.ids[...] = state["ids"]
        self.labels[...] = state["labels"]
        self._sync_mass()
        x_ref = np.ascontiguousarray(state["x_ref"], dtype=np.float64).copy()
        nb = self.neighbours
        if not int(state.get("lists_built", 1)):
            nb.invalidate()  # no list yet: the next refresh builds (and sorts) one
        elif isinstance(nb, SortedNeighbourList):
            perm = nb.build_sorted(x_ref)  # x_ref is cell-sorted already: perm is the identity
            if not np.array_equal(perm, np.arange(perm.shape[0])):
                raise ValueError("checkpoint x_ref is not in cell order; cannot resume exactly")
        else:
            nb.build(x_ref)
        self.x[...] = state["x"]
        self.v[...] = state["v"]
        self.x_prev[...] = self.x
        self.step_index = int(state["step"])
        self.time = float(state["time"])
        self.dt = float(state.get("dt", self.arrays.dt))  # absent: written before adaptive steps

    def stable_dt(self, v_max: float) -> float:
        """The relaxation's and viscosity's bound on dt at fastest speed ``v_max``
        (:func:`mfsim.solvers.timestep.ddr_stable_dt`)."""
        a = self.arrays
        share = self._share
        return ddr_stable_dt(
            a.h,
            a.stiffness,
            a.near_stiffness,
            a.tension,
            a.rest_density,
            a.viscosity,
            a.quadratic_viscosity,
            v_max,
            share,
        )

    def gravity_max(self) -> float:
        """The largest |g| any fluid feels."""
        g = self.arrays.gravity
        return float(np.sqrt(np.max(np.einsum("ij,ij->i", g, g)))) if g.size else 0.0

    def warm_up(self) -> None:
        """Compile (or load from cache) every kernel of the plan without changing the state."""
        saved = self.state()
        if self.arrays.has_open_sides:
            O.warm_up_kernels(self.arrays.d)
        if isinstance(self.neighbours, SortedNeighbourList):
            self.neighbours.warm_up(self.arrays.d)
        self.step()
        for call in self._warm:
            call()
        K.state_check(self.x, self.v, self.arrays.domain_min, self.arrays.domain_max)
        if self.order == "parallel" or self.arrays.has_open_sides:  # frames re-ordered
            for dt in (np.float64, np.float32):  # either precision
                seeding_order(self.ids, self.x, self.v, self.labels, dt)
        self.set_state(saved)
