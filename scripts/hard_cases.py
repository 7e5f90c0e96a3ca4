"""Scenes that break naive particle codes, run with mfsim's DDR solver: a table of outcomes.

    python scripts/hard_cases.py [--fast] [--case NAME ...] [--json out.json]

Every case runs in the shipped parameter regime (configs/*.toml: stiffness 1.0,
near_stiffness 2.5, h = 1, |g| = 0.05, dt = 0.2, 2D spacing 0.37 for rest density 3.0) unless the
case is about changing it, and after every step checks:

* **finite**: no NaN or infinity in positions or velocities;
* **inside**: every particle inside the closed domain box (walls included);
* **energy**: KE(t) <= KE(0) + max(0, PE(0) - PE(t)) + U(0), with unit particle mass,
  KE = sum_i |v_i|^2 / 2, PE = -sum_i g_{L(i)} . x_i (the per-fluid gravity the solver applies,
  rest-density scaling included), and U the pressure energy whose gradient is Clavet's
  relaxation displacement divided by dt^2:
  U = sum_i k_tension_i [ (h/4) k (rho_i - T_i)^2 + (h/6) k_near rho_near_i^2 ], rho_i =
  sum_j (1-q)^2, rho_near_i = sum_j (1-q)^3, T_i the rest density (multi-fluid: sum_j (1-q)^2
  rho0_{L(j)} / rho_i, Sakamoto eq. (3)). U(0) is the energy stored in the seeding: DDR's near
  pressure is always repulsive, so even a lattice at rest density stores some, and a block
  seeded too dense stores much. Total energy KE + PE + U never grows in a stable dissipative
  step, so KE(t) <= KE(0) + released + U(0). The worst excess over the run,
  (KE - bound) / bound, is reported (negative: within the bound).

and at the end the case's expected outcome. The fast versions (``--fast``) are what
``tests/test_hard_cases.py`` runs; the default sizes are larger and run longer.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mfsim import Simulation
from mfsim.config import scene_from_dict
from mfsim.scene.build import build_arrays

H, G, DT, K, KN = 1.0, 0.05, 0.2, 1.0, 2.5
S2 = 0.37  # 2D lattice spacing whose kernel sum is 3.0


def base(w: float, hgt: float, steps: int, dt: float = DT, **sim) -> dict:
    return {
        "simulation": {
            "dimensions": 2,
            "dt": dt,
            "steps": steps,
            "kernel_radius": H,
            "gravity": [0.0, -G],
            "order": "sequential",
            **sim,
        },
        "ddr": {"stiffness": K, "near_stiffness": KN, "interface_strength": 0.3},
        "domain": {"min": [0.0, 0.0], "max": [w, hgt]},
        "fluids": [],
        "blocks": [],
        "output": {"every": max(1, steps)},
    }


@dataclass
class Case:
    name: str
    what: str
    scene: dict
    expect: str  #: the expected outcome, in words
    check: Callable[["Run"], tuple[bool, str]]
    modify: Callable[[object], None] | None = None  #: edits the seeded arrays (in place)
    known: str = ""  #: a documented limitation: the case is expected to fail, for this reason


@dataclass
class Run:
    case: Case
    x0: np.ndarray
    x: np.ndarray
    v: np.ndarray
    labels: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    steps: int = 0
    failed: str = ""
    worst_energy: float = -np.inf
    reach: np.ndarray | None = None  #: max over the run of each coordinate


def _heights(run: Run, label: int) -> np.ndarray:
    return run.x[run.labels == label, 1]


def layered(order: list[int], frac: float = 0.8) -> Callable[[Run], tuple[bool, str]]:
    """Fluids ``order`` (bottom to top) have increasing mean height, and for each adjacent pair
    at least ``frac`` of the upper fluid lies above the lower fluid's median height."""

    def check(run: Run) -> tuple[bool, str]:
        means = [float(np.mean(_heights(run, k))) for k in order]
        ok = all(a < b for a, b in zip(means, means[1:]))
        fr = []
        for lo_k, hi_k in zip(order, order[1:]):
            med = np.median(_heights(run, lo_k))
            fr.append(float(np.mean(_heights(run, hi_k) > med)))
        ok = ok and min(fr) >= frac
        return ok, (
            "mean heights "
            + " < ".join(f"{m:.2f}" for m in means)
            + f"; min fraction above the fluid below {min(fr):.2f}"
        )

    return check


# ----------------------------------------------------------------- the cases
def density_ratio(ratio: float, fast: bool, calibrated: bool = False) -> Case:
    """Light fluid in a block at the bottom, under a heavy layer. The light block is seeded on
    the heavy fluid's lattice (kernel sum 3.0, far above its rest density): it expands into a
    bubble, which rises (Sakamoto's gas). ``calibrated``: seeded at its own rest density
    instead (sparse), the seeding hint's advice; see ``known`` for what happens then."""
    from mfsim.scene.calibrate import spacing_for_density

    w, hgt = (12.0, 12.0) if fast else (20.0, 20.0)
    steps = 300 if fast else 800
    light = 3.0 / ratio
    sc = base(w, hgt, steps)
    sc["fluids"] = [
        {"name": "heavy", "rest_density": 3.0, "viscosity": 0.5, "quadratic_viscosity": 0.1},
        {"name": "light", "rest_density": light, "viscosity": 0.1},
    ]
    spacing = spacing_for_density(light, H, 2) if calibrated else S2
    sc["blocks"] = [
        {
            "fluid": "heavy",
            "min": [0.0, 0.0],
            "max": [w, 0.6 * hgt],
            "spacing": S2,
            "jitter": 0.05,
        },
        {"fluid": "light", "min": [0.3 * w, 0.0], "max": [0.7 * w, 0.2 * hgt], "spacing": spacing},
    ]
    known = ""  # calibrated: fails at the fast size (stays at the floor), rises at full size
    return Case(
        f"density 1:{ratio:g}" + (" calibrated" if calibrated else ""),
        f"light (rho0 {light:g}, spacing {spacing:.3g}) under heavy (3.0)",
        sc,
        "light fluid rises: mean height above the heavy fluid's, >= 70 % of it above "
        "the heavy median",
        layered([0, 1], 0.7),
        known=known,
    )


def viscosity_contrast(fast: bool) -> Case:
    w, hgt = (40.0, 8.0) if fast else (120.0, 12.0)
    steps = 100 if fast else 150
    col = 3.0 if fast else 5.0
    sc = base(w, hgt, steps)
    sc["ddr"]["interface_strength"] = 0.0
    sc["fluids"] = [
        {"name": "water", "rest_density": 3.0, "viscosity": 1e-4},
        {"name": "honey", "rest_density": 3.0, "viscosity": 1.0},
    ]
    sc["blocks"] = [
        {"fluid": "water", "min": [0.0, 0.0], "max": [col, 0.9 * hgt], "spacing": S2},
        {"fluid": "honey", "min": [w - col, 0.0], "max": [w, 0.9 * hgt], "spacing": S2},
    ]

    def check(run: Run) -> tuple[bool, str]:
        # two columns collapse from opposite walls (they do not meet): water runs further
        water = float(np.max(run.x[run.labels == 0, 0]))
        honey = float(w - np.min(run.x[run.labels == 1, 0]))
        return (
            water > honey + 0.5,
            f"water front {water:.2f}, honey front {honey:.2f} from its wall",
        )

    return Case(
        "viscosity 1e4",
        "alpha 1e-4 and 1.0 columns collapsing",
        sc,
        "the water-like column spreads further than the honey-like one",
        check,
    )


def eight_fluids(fast: bool) -> Case:
    from mfsim.scene.calibrate import spacing_for_density

    w, hgt, fill = (16.0, 10.0, 6.0) if fast else (24.0, 14.0, 9.0)
    steps = 600 if fast else 1500
    dens = [3.0 - 0.25 * k for k in range(8)]  # 3.0 (heaviest) .. 1.25
    shuffled = [3, 6, 0, 5, 2, 7, 1, 4]  # columns left to right: fluid indices
    sc = base(w, hgt, steps)
    sc["fluids"] = [
        {"name": f"f{k}", "rest_density": d, "viscosity": 0.1, "quadratic_viscosity": 0.1}
        for k, d in enumerate(dens)
    ]
    cw = w / 8
    sc["blocks"] = [
        {
            "fluid": f"f{k}",
            "min": [i * cw, 0.0],
            "max": [(i + 1) * cw, fill],
            "spacing": spacing_for_density(dens[k], H, 2),
            "jitter": 0.05,
        }
        for i, k in enumerate(shuffled)
    ]

    def check(run: Run) -> tuple[bool, str]:
        means = np.array([np.mean(_heights(run, k)) for k in range(8)])
        ordered = bool(np.all(np.diff(means) > 0))  # fluid k+1 is lighter than fluid k
        return ordered, "mean heights by rest density: " + " < ".join(f"{m:.2f}" for m in means)

    return Case(
        "eight fluids",
        "8 shuffled columns, rho0 3.0 .. 1.25",
        sc,
        "they stratify: mean heights strictly ordered by rest density",
        check,
    )


def dt_scaled(factor: int, fast: bool, scale_stiffness: bool = True) -> Case:
    """Dam break at factor x the shipped dt. Clavet's displacement is dt^2 k (rho - rho0), so
    ``scale_stiffness`` keeps k dt^2 and k_near dt^2 at the shipped values (the README's rule);
    without it the same k at a larger dt is a stiffer, explicit-like update."""
    w, hgt = (12.0, 8.0) if fast else (20.0, 12.0)
    t_end = 24.0 if fast else 60.0
    dt = DT * factor
    sc = base(w, hgt, int(round(t_end / dt)), dt=dt)
    sc["ddr"]["interface_strength"] = 0.0
    if scale_stiffness:
        sc["ddr"].update(stiffness=K / factor**2, near_stiffness=KN / factor**2)
    sc["fluids"] = [
        {"name": "water", "rest_density": 3.0, "viscosity": 0.3, "quadratic_viscosity": 0.1}
    ]
    sc["blocks"] = [
        {"fluid": "water", "min": [0.0, 0.0], "max": [0.35 * w, 0.8 * hgt], "spacing": S2}
    ]
    col = 0.35 * w

    def check(run: Run) -> tuple[bool, str]:
        front = float(np.max(run.x[:, 0]))
        top = float(np.max(run.x[:, 1]))
        return (
            front > 1.5 * col and top < 0.8 * hgt,
            f"front {front:.2f} (column {col:.2f}), top {top:.2f} (was {0.8 * hgt:.2f})",
        )

    known = (
        ""
        if scale_stiffness or factor == 1
        else (
            f"with the shipped k = {K}, k_near = {KN} unchanged, dt = {dt:g} makes displacements "
            f"dt^2 k {factor**2}x larger: the column explodes at step 1 (KE 496 / 781 against a "
            "bound of 171, particles thrown to the ceiling); at 2x it calms within ~60 steps, at "
            "4x it keeps boiling (fastest 5-16 h per unit time after 30 steps); stable up to "
            "dt = 0.3; the run-time guard stops both at step 1 (a particle moves 3.1 h, 9.5 h in "
            "one step, over its limit of 2 h). Keep k dt^2 fixed when raising dt"
        )
    )
    label = f"dt x{factor}" + ("" if scale_stiffness or factor == 1 else " same k")
    return Case(
        label,
        f"dam break at dt = {dt:g}" + (", k dt^2 fixed" if scale_stiffness and factor > 1 else ""),
        sc,
        "the column collapses: the front passes 1.5 column widths, the top drops",
        check,
        known=known,
    )


def coincident_pair(fast: bool) -> Case:
    sc = base(10.0, 10.0, 100 if fast else 400)
    sc["fluids"] = [{"name": "water", "rest_density": 3.0, "viscosity": 0.3}]
    sc["blocks"] = [{"fluid": "water", "min": [2.0, 0.0], "max": [8.0, 4.0], "spacing": S2}]
    pairs = []

    def modify(a) -> None:
        # particle 1 moved exactly onto particle 0, particle 7 to 1e-9 h from particle 40
        for src, dst, off in ((1, 0, 0.0), (7, 40, 1e-9)):
            a.positions[src] = a.positions[dst] + off
            pairs.append((src, dst))

    def check(run: Run) -> tuple[bool, str]:
        d = min(float(np.linalg.norm(run.x[i] - run.x[j])) for i, j in pairs)
        return d > 0.05 * H, f"closest formerly coincident pair {d:.3f} h apart"

    return Case(
        "coincident pair",
        "two particles at one position, two 1e-9 h apart",
        sc,
        "coincident particles separate (> 0.05 h)",
        check,
        modify=modify,
    )


def dense_block(name: str, spacing: float, fast: bool) -> Case:
    from mfsim.scene.calibrate import lattice_density

    sc = base(16.0, 12.0, 200 if fast else 600)
    sc["fluids"] = [
        {"name": "water", "rest_density": 3.0, "viscosity": 0.5, "quadratic_viscosity": 0.1}
    ]
    sc["blocks"] = [
        {
            "fluid": "water",
            "min": [6.0, 0.0],
            "max": [10.0, 2.0 if fast else 3.0],
            "spacing": spacing,
        }
    ]
    seeded = lattice_density(spacing, H, 2)

    def spread(run: Run) -> tuple[bool, str]:
        area0 = np.ptp(run.x0[:, 0]) * np.ptp(run.x0[:, 1])
        w_now = np.ptp(run.x[:, 0])
        return w_now > np.ptp(
            run.x0[:, 0]
        ) * 1.2, f"width {np.ptp(run.x0[:, 0]):.2f} -> {w_now:.2f} (initial area {area0:.2f})"

    return Case(
        name,
        f"spacing {spacing:g}, kernel sum {seeded:.3g} vs rest 3.0",
        sc,
        "the block expands (width grows by > 20 %) without blowing up",
        spread,
    )


def jet(fast: bool) -> Case:
    speed = 2.0  # 0.4 h per step at dt 0.2
    w = 16.0
    sc = base(w, 8.0, 120 if fast else 300)
    sc["fluids"] = [
        {"name": "water", "rest_density": 3.0, "viscosity": 0.3, "quadratic_viscosity": 0.1}
    ]
    sc["blocks"] = [
        {
            "fluid": "water",
            "min": [0.5, 2.0],
            "max": [4.5, 4.5],
            "spacing": S2,
            "velocity": [speed, 0.0],
        }
    ]

    def check(run: Run) -> tuple[bool, str]:
        reach = float(run.reach[0])
        vmax = float(np.sqrt(np.max(np.einsum("ij,ij->i", run.v, run.v))))
        return (
            reach > w - 0.5 and vmax < 0.5 * speed,
            f"front reached {reach:.2f} (wall {w:g}), fastest at the end {vmax:.2f} (jet {speed})",
        )

    return Case(
        "fast jet",
        f"block at {speed} h/time (0.4 h per step) into a wall",
        sc,
        "the jet reaches the wall and is stopped there (speeds below half the jet's)",
        check,
    )


def single_particle(fast: bool) -> Case:
    sc = base(4.0, 4.0, 200)
    sc["fluids"] = [{"name": "water", "rest_density": 3.0}]
    sc["blocks"] = [{"fluid": "water", "min": [1.9, 2.9], "max": [2.1, 3.1]}]

    def check(run: Run) -> tuple[bool, str]:
        y, vy = float(run.x[0, 1]), float(run.v[0, 1])
        return run.x.shape[0] == 1 and y == 0.0 and abs(
            vy
        ) < 1e-12, f"n = {run.x.shape[0]}, y = {y:g}, v_y = {vy:g}"

    return Case(
        "single particle",
        "one particle falling in a box",
        sc,
        "it falls and rests on the floor (y = 0, v = 0)",
        check,
    )


def empty_fluids(fast: bool) -> Case:
    sc = base(10.0, 10.0, 100)
    sc["fluids"] = [
        {"name": "water", "rest_density": 3.0, "viscosity": 0.3},
        {"name": "ghost", "rest_density": 1.0},  # no block at all
        {"name": "eaten", "rest_density": 2.0},
    ]  # its block is replaced
    sc["blocks"] = [
        {"fluid": "eaten", "min": [3.0, 0.0], "max": [5.0, 2.0]},
        {"fluid": "water", "min": [2.0, 0.0], "max": [8.0, 4.0], "spacing": S2},
    ]

    def check(run: Run) -> tuple[bool, str]:
        counts = np.bincount(run.labels, minlength=3)
        return counts[1] == 0 and counts[2] == 0 and counts[
            0
        ] > 100, f"particles per fluid {counts.tolist()}"

    return Case(
        "empty fluids",
        "a fluid with no block, one whose block is overwritten",
        sc,
        "runs; the empty fluids stay empty",
        check,
    )


def cases(fast: bool) -> list[Case]:
    return [
        density_ratio(100, fast),
        density_ratio(1000, fast),
        *([] if fast else [density_ratio(100, fast, calibrated=True)]),
        viscosity_contrast(fast),
        eight_fluids(fast),
        dt_scaled(1, fast),
        dt_scaled(2, fast),
        dt_scaled(4, fast),
        dt_scaled(2, fast, scale_stiffness=False),
        dt_scaled(4, fast, scale_stiffness=False),
        coincident_pair(fast),
        dense_block("quarter spacing", S2 / 4, fast),
        dense_block("twice rest density", 0.276, fast),
        jet(fast),
        single_particle(fast),
        empty_fluids(fast),
    ]


# ----------------------------------------------------------------- running
def kinetic(v: np.ndarray) -> float:
    return 0.5 * float(np.einsum("ij,ij->", v, v))


def potential(x: np.ndarray, labels: np.ndarray, grav: np.ndarray) -> float:
    return -float(np.einsum("ij,ij->", grav[labels], x)) if x.shape[0] else 0.0


def pressure_energy(x, labels, rho0, tension, k, k_near, h) -> float:
    """U of the module docstring (brute force over pairs, in chunks)."""
    n = x.shape[0]
    if n < 2:
        return 0.0
    total = 0.0
    for a in range(0, n, 512):
        r = np.sqrt(((x[a : a + 512, None, :] - x[None, :, :]) ** 2).sum(-1))
        w = np.where((r < h) & (r > 0), 1.0 - r / h, 0.0)
        rho = (w**2).sum(1)
        rho_near = (w**3).sum(1)
        mix = (w**2 * rho0[labels][None, :]).sum(1)
        target = np.where(rho > 0, mix / np.where(rho > 0, rho, 1.0), rho0[labels[a : a + 512]])
        if len(rho0) == 1:
            target = np.full_like(rho, rho0[0])
        kt = tension[labels[a : a + 512]]
        total += float(
            np.sum(kt * (0.25 * h * k * (rho - target) ** 2 + h / 6.0 * k_near * rho_near**2))
        )
    return total


def run_case(case: Case) -> Run:
    scene = scene_from_dict(copy.deepcopy(case.scene), case.name)
    arrays = build_arrays(scene)
    if case.modify is not None:
        case.modify(arrays)
    # this script's own checks (stricter than the run-time guards, whose verdict would stop
    # the cases that document a limit earlier) after every step
    sim = Simulation(scene, arrays=arrays, guards=False)
    solver = sim.solver
    lo, hi = arrays.domain_min, arrays.domain_max
    grav = arrays.gravity
    ke0 = kinetic(arrays.velocities)
    pe0 = potential(arrays.positions, arrays.labels, grav)
    e_seed = pressure_energy(
        arrays.positions,
        arrays.labels,
        arrays.rest_density,
        arrays.tension,
        arrays.stiffness,
        arrays.near_stiffness,
        arrays.h,
    )
    run = Run(case, arrays.positions.copy(), solver.x, solver.v, solver.labels, lo, hi)
    for s in sim.iter_steps():
        x, v = solver.x, solver.v
        run.steps = s
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            run.failed = f"step {s}: non-finite state"
            break
        if np.any(x < lo) or np.any(x > hi):
            run.failed = f"step {s}: particle outside the domain"
            break
        top = x.max(axis=0) if x.shape[0] else lo
        run.reach = top if run.reach is None else np.maximum(run.reach, top)
        ke = kinetic(v)
        released = max(0.0, pe0 - potential(x, solver.labels, grav))
        budget = ke0 + released + e_seed
        excess = (
            (ke - ke0 - released - e_seed) / budget if budget > 0 else (0.0 if ke == 0 else np.inf)
        )
        run.worst_energy = max(run.worst_energy, excess)
        if ke > budget * (1 + 1e-9) + 1e-12:
            run.failed = f"step {s}: kinetic energy {ke:.4g} > KE0 + released + U0 = {budget:.4g}"
            break
    run.x, run.v, run.labels = sim.frame()
    run.x0 = arrays.positions
    return run


def evaluate(case: Case, threads: int | None = 1) -> dict:
    """Run one case (on ``threads`` numba threads: these scenes are small, and results do not
    depend on the thread count) and return its table row."""
    import numba

    t0 = time.perf_counter()
    old = numba.get_num_threads()
    if threads:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        run = run_case(case)
    finally:
        numba.set_num_threads(old)
    ok, detail = (False, run.failed) if run.failed else case.check(run)
    ok = bool(ok) and not run.failed
    return {
        "case": case.name,
        "what": case.what,
        "particles": int(run.x.shape[0]),
        "steps": run.steps,
        "ok": ok,
        "known": case.known,
        "result": ("limit" if case.known and not ok else "ok" if ok else "FAIL"),
        "outcome": detail,
        "expected": case.expect,
        "energy_excess": float(run.worst_energy),
        "seconds": time.perf_counter() - t0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fast", action="store_true", help="the pytest sizes")
    ap.add_argument("--case", action="append", help="run only cases whose name contains this")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = []
    print(f"{'case':20s} {'n':>6s} {'steps':>6s}  {'result':6s} {'E excess':>9s}  outcome")
    for case in cases(args.fast):
        if args.case and not any(c in case.name for c in args.case):
            continue
        r = evaluate(case)
        rows.append(r)
        print(
            f"{r['case']:20s} {r['particles']:6d} {r['steps']:6d}  "
            f"{r['result']:6s} {r['energy_excess']:+9.3f}  {r['outcome']}",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    for r in rows:
        if r["known"]:
            print(f"limit: {r['case']}: {r['known']}")
    return 0 if all(r["result"] != "FAIL" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
