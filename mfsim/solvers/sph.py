"""The fluid-fluid SPH baseline: Müller, Solenthaler, Keiser, Gross 2005 ("MSKG05").

docs/method.md section 8; the seed paper's point of comparison. :class:`SPHSolver` assembles a plan
of the passes a scene needs, like :class:`mfsim.solvers.ddr.DDRSolver`:

    neighbours   refresh the Verlet lists (skin)
    density      rho_i = sum_j m_j W_poly6 (eq. (2)), or m_i sum_j W_poly6 (Solenthaler and
                 Pajarola 2008, ``[sph] density = "number"``); p_i = k (rho_i - rho0_i), eq. (7)
    pressure     f_i = -sum_j V_j (p_i + p_j)/2 grad W_spiky, eq. (5)
    viscosity    f_i += sum_j V_j (mu_i + mu_j)/2 (v_j - v_i) lap W_visc, eq. (9)   [if any mu]
    tension      colour fields: interface tension eq. (11) (one field per fluid pair),
                 surface tension eq. (12)                                 [if any sigma]
    gravity      v += dt g (the body force rho g over rho)                  [if g != 0]
    integrate    symplectic Euler: v += dt f / rho (eq. (8)); x += dt v
    obstacles    out of [[obstacles]]: normal velocity into a solid -> -restitution * it,
                 tangential velocity loses the fraction friction      [if there are any]
    walls        project into the box, outward normal velocity -> -restitution * it
                 (onto its closed sides, when some are open)
    outflow      particles beyond an open side leave           [if the scene opens one]

Particles stay in seeding order (``ids`` is the identity) unless some leave through an open side
(``[domain] open``, :mod:`mfsim.solvers.outflow`): then, as in the DDR solver, the active ones
are the prefix ``[0, n_active)``, the ones that left are moved behind it (a stable partition, so
the active ones stay in seeding order) and the plan is re-made over the shorter prefix. Every
force is a gather over a particle's own neighbour row (sorted by j), so a step's result does
not depend on when the Verlet lists were rebuilt. Emitters (:mod:`mfsim.solvers.emit`) grow the
active prefix with the particles they reserve, after a step, in the same way.
"""

from __future__ import annotations

import numpy as np

from mfsim.errors import InputError
from mfsim.scene.build import SceneArrays
from mfsim.solvers import outflow as O
from mfsim.solvers import sph_kernels as K
from mfsim.solvers import walls as W
from mfsim.solvers.ddr_kernels import apply_gravity_uniform, state_check
from mfsim.solvers.neighbours import NeighbourList, seeding_order
from mfsim.solvers.obstacles import obstacle_collisions_velocity
from mfsim.solvers.plan import Pass, PlanSolver
from mfsim.solvers.sph_params import SPHArrays
from mfsim.solvers.timestep import sph_stable_dt


class SPHSolver(PlanSolver):
    """State and plan of one MSKG05 simulation.

    Attributes: ``x``, ``v`` (n, d) float64 and ``labels`` (n,) int32, the particle state in
    seeding order; ``rho``, ``p``, ``vol`` (n,) the density, pressure and volume m/rho of the
    last density pass; ``f`` (n, d) the force densities of the last step; ``mass`` (n,)
    per-particle mass; ``step_index``, ``time``; ``n_active``: the particles still in the
    simulation are ``[0, n_active)`` (all n unless a side is open).
    """

    name = "sph"

    def __init__(self, arrays: SceneArrays):
        if arrays.sph is None:
            raise InputError(
                "simulation.solver: the SPH solver needs the [sph] arrays (build the scene with "
                'simulation.solver = "sph")'
            )
        self.arrays = a = arrays
        s: SPHArrays = arrays.sph
        self.params = s
        self.order = "sequential"
        self.x = np.ascontiguousarray(a.positions, dtype=np.float64).copy()
        self.v = np.ascontiguousarray(a.velocities, dtype=np.float64).copy()
        self.labels = np.ascontiguousarray(a.labels, dtype=np.int32).copy()
        self.ids = np.arange(a.n, dtype=np.int64)
        n, d, nf = a.n, a.d, a.n_fluids
        self.mass = np.ascontiguousarray(s.mass[self.labels], dtype=np.float64)
        self.rest = np.ascontiguousarray(s.rest_density[self.labels], dtype=np.float64)
        self.mu = np.ascontiguousarray(s.viscosity[self.labels], dtype=np.float64)
        self.rho = np.zeros(n)
        self.p = np.zeros(n)
        self.vol = np.zeros(n)
        self.f = np.zeros((n, d))
        self._grad_l = np.zeros((nf, d))
        self._lap_l = np.zeros(nf)
        self.step_index = 0
        self.time = 0.0
        self.dt = float(a.dt)  # the step's dt: the passes read it when they run
        self.n_active = a.n_seeded  # emitters: reserved particles wait behind the seeded ones
        if a.has_open_sides:  # work arrays of the outflow pass
            self._perm = np.empty(n, dtype=np.int64)
            self._tmp_rows = np.empty((n, d))
            self._tmp_vals = np.empty(n)
            self._tmp_labels = np.empty(n, dtype=np.int32)
            self._tmp_ints = np.empty(n, dtype=np.int64)
        self.neighbours = NeighbourList(a.h, a.skin)
        self.pass_seconds: dict[str, float] = {}
        self.plan: list[Pass] = self._make_plan()
        self._start_emission()

    # -- emission ([[emitters]], mfsim.solvers.emit) ---------------------------------------
    def _emission_arrays(self) -> tuple:
        """The per-particle arrays (emission rotates their tails)."""
        return (self.x, self.v, self.f, self.labels, self.ids, self.mass, self.rest, self.mu)

    def _place(self, rows: slice, e: int) -> None:
        """Rows of newly emitted particles (x, v, labels set): their fluid's parameters."""
        s, lab = self.params, self.labels[rows]
        self.mass[rows] = s.mass[lab]
        self.rest[rows] = s.rest_density[lab]
        self.mu[rows] = s.viscosity[lab]
        self.f[rows] = 0.0

    # -- the plan -------------------------------------------------------------------------
    def _make_plan(self) -> list[Pass]:
        a, s = self.arrays, self.params
        na = self.n_active  # the active prefix (all particles unless some left)
        x, v, lab, nb = self.x[:na], self.v[:na], self.labels[:na], self.neighbours
        h, d = a.h, a.d  # dt: self.dt, read by the passes when they run
        c_poly, c_pgrad, c_plap, lap_a, lap_b, c_spiky, c_visc = K.kernel_constants(d, h)
        m, rest, mu = self.mass[:na], self.rest[:na], self.mu[:na]
        rho, p, vol, f = self.rho[:na], self.p[:na], self.vol[:na], self.f[:na]
        k = s.stiffness
        plan: list[Pass] = [Pass("neighbours", "refresh lists (skin)", lambda: nb.refresh(x))]

        if s.density == "number":
            plan.append(
                Pass(
                    "density",
                    f"number density (Solenthaler-Pajarola 2008), p = k (rho - rho0), k={k:g}",
                    lambda: K.density_number(
                        x, m, rest, k, h, c_poly, nb.offsets, nb.indices, rho, p, vol
                    ),
                )
            )
        else:
            plan.append(
                Pass(
                    "density",
                    f"rho = sum m W_poly6, eq. (2); p = k (rho - rho0), eq. (7), k={k:g}",
                    lambda: K.density_mass(
                        x, m, rest, k, h, c_poly, nb.offsets, nb.indices, rho, p, vol
                    ),
                )
            )

        if a.walls == "density":  # docs/method.md (M22)
            lo, hi = a.domain_min, a.domain_max
            wlo, whi = W.closed_flags(a.open_lo, a.open_hi, d)
            tab = W.sph_table(d)
            obs = W.obstacle_arrays(a)
            plan.append(
                Pass(
                    "wall density",
                    "half-space at rest behind each closed side (M22)",
                    lambda: W.sph_wall_density(
                        x, m, rest, k, h, c_poly, lo, hi, wlo, whi, tab, rho, p, vol, *obs
                    ),
                )
            )
        plan.append(
            Pass(
                "pressure",
                "spiky gradient, eq. (5)",
                lambda: K.pressure_forces(x, vol, p, h, c_spiky, nb.offsets, nb.indices, f),
            )
        )
        if a.walls == "density":
            plan.append(
                Pass(
                    "wall pressure",
                    "eq. (5) over each closed side's half-space, pressure mirrored (M22)",
                    lambda: W.sph_wall_pressure(x, p, h, c_spiky, lo, hi, wlo, whi, tab, f, *obs),
                )
            )

        if np.any(s.viscosity > 0.0):
            plan.append(
                Pass(
                    "viscosity",
                    "viscosity-kernel Laplacian, eq. (9)",
                    lambda: K.viscosity_forces(
                        x, v, vol, mu, h, c_visc, nb.offsets, nb.indices, f
                    ),
                )
            )

        use_surface = bool(np.any(s.surface_tension > 0.0))
        use_interface = bool(np.any(s.interface_tension > 0.0))
        if use_surface or use_interface:
            parts = []
            if use_interface:
                parts.append("interface eq. (11), one colour field per fluid pair")
            if use_surface:
                parts.append("surface eq. (12)")
            sig_s, sig_i, thr = s.surface_tension, s.interface_tension, s.normal_threshold
            gl, ll = self._grad_l, self._lap_l
            plan.append(
                Pass(
                    "tension",
                    ", ".join(parts) + f", |n| > {thr * h:g}/h",
                    lambda: K.tension_forces(
                        x,
                        lab,
                        vol,
                        sig_s,
                        sig_i,
                        thr,
                        h,
                        c_pgrad,
                        c_plap,
                        lap_a,
                        lap_b,
                        nb.offsets,
                        nb.indices,
                        gl,
                        ll,
                        f,
                    ),
                )
            )

        if np.any(s.gravity != 0.0):
            g = np.ascontiguousarray(s.gravity)
            plan.append(
                Pass(
                    "gravity",
                    "rho g (uniform acceleration)",
                    lambda: apply_gravity_uniform(v, g, self.dt),
                )
            )

        plan.append(
            Pass(
                "integrate",
                "symplectic Euler, a = f / rho (eq. (8))",
                lambda: K.integrate(x, v, f, rho, self.dt),
            )
        )
        if a.obstacle_kind.shape[0] > 0:
            ob = a.obstacle_args()
            plan.append(
                Pass(
                    "obstacles",
                    f"{a.obstacles_summary()}, friction, restitution",
                    lambda: obstacle_collisions_velocity(x, v, *ob),
                )
            )
        lo, hi, e = a.domain_min, a.domain_max, s.wall_restitution
        if a.has_open_sides:
            olo, ohi, sides = a.open_lo, a.open_hi, ", ".join(a.open_side_names())
            plan.append(
                Pass(
                    "walls",
                    f"box open at {sides}, restitution {e:g}",
                    lambda: O.sph_box_walls_open(x, v, lo, hi, olo, ohi, e),
                )
            )
            plan.append(Pass("outflow", f"particles beyond {sides} leave", self._outflow))
        else:
            plan.append(
                Pass(
                    "walls", f"closed box, restitution {e:g}", lambda: K.box_walls(x, v, lo, hi, e)
                )
            )
        return plan

    def _outflow(self) -> None:
        """Move the active particles beyond an open side to the tail; re-make the plan."""
        a, na = self.arrays, self.n_active
        rows, vals = self._tmp_rows, self._tmp_vals
        keep = O.remove_outflow(
            na,
            a.domain_min,
            a.domain_max,
            a.open_lo,
            a.open_hi,
            self._perm,
            ((self.x, rows), (self.v, rows), (self.f, rows)),
            (
                (self.labels, self._tmp_labels),
                (self.ids, self._tmp_ints),
                (self.mass, vals),
                (self.rest, vals),
                (self.mu, vals),
                (self.rho, vals),
                (self.p, vals),
                (self.vol, vals),
            ),
        )
        if keep != na:
            self._set_active(keep)

    def _summary(self) -> str:
        return f"MSKG05 SPH, {self.arrays.n_fluids} fluid(s)"

    def frame_arrays(self, dtype=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, v, labels) in seeding order (new arrays, x and v of float type dtype, once
        particles have left; else the arrays)."""
        if self.n_active == self.arrays.n:  # nobody left: still in seeding order
            return self.x, self.v, self.labels
        return seeding_order(self.ids, self.x, self.v, self.labels, dtype)

    def momentum(self) -> np.ndarray:
        """Total momentum sum_i m_i v_i over the active particles, (d,)."""
        na = self.n_active
        return self.mass[:na] @ self.v[:na]

    def state(self) -> dict:
        """Everything needed to continue this run bit for bit (copies): x, v (n, d), labels
        (n,), ids (n,), x_ref (n_active, d) the positions the neighbour lists were built from
        ((0, d) before the first build; a step does not depend on it, as every pass tests
        r < h and rows are sorted), n_active, step, time, dt (the last step's)."""
        nb = self.neighbours
        x_ref = nb._x_ref.copy() if nb._x_ref is not None else np.empty((0, self.arrays.d))
        return {
            "x": self.x.copy(),
            "v": self.v.copy(),
            "labels": self.labels.copy(),
            "ids": self.ids.copy(),
            "x_ref": x_ref,
            "n_active": self.n_active,
            "step": self.step_index,
            "time": self.time,
            "dt": self.dt,
            **(self.emission.state() if self.emission is not None else {}),
        }

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`state`."""
        if self.emission is not None:
            self.emission.set_state(state)
        self.x[...] = state["x"]
        self.v[...] = state["v"]
        self.labels[...] = state["labels"]
        self.ids[...] = state["ids"]
        self.step_index = int(state["step"])
        self.time = float(state["time"])
        self.dt = float(state.get("dt", self.arrays.dt))  # absent: written before adaptive steps
        n_active = int(state.get("n_active", self.arrays.n))  # absent: written before outflow
        if n_active != self.n_active:
            self._set_active(n_active)
        s = self.params  # per-particle parameters follow the particle order
        self.mass[...] = s.mass[self.labels]
        self.rest[...] = s.rest_density[self.labels]
        self.mu[...] = s.viscosity[self.labels]
        x_ref = np.asarray(state["x_ref"], dtype=np.float64)
        if n_active > 0:
            self.neighbours.build(
                np.ascontiguousarray(x_ref) if x_ref.shape[0] else self.x[:n_active]
            )

    def stable_dt(self, v_max: float) -> float:
        """The acoustic, viscous and capillary bounds on dt at fastest speed ``v_max``
        (:func:`mfsim.solvers.timestep.sph_stable_dt`)."""
        s = self.params
        return sph_stable_dt(
            self.arrays.h,
            s.stiffness,
            s.rest_density,
            s.viscosity,
            s.surface_tension,
            s.interface_tension,
            v_max,
        )

    def gravity_max(self) -> float:
        """|g| (the same for every particle)."""
        return float(np.linalg.norm(self.params.gravity))

    def warm_up(self) -> None:
        """Compile (or load from cache) every kernel of the plan without changing the state."""
        saved = self.state()
        if self.arrays.has_open_sides:
            O.warm_up_kernels(self.arrays.d)
        self.step()
        state_check(self.x, self.v, self.arrays.domain_min, self.arrays.domain_max)
        if self.arrays.has_open_sides:  # frames are re-ordered once particles have left
            for dt in (np.float64, np.float32):
                seeding_order(self.ids, self.x, self.v, self.labels, dt)
        self.set_state(saved)
