#!/usr/bin/env python
"""Wall models compared: ``[domain] walls = "projection"`` against ``"density"`` (docs/method.md
(M5) and (M22)), for both solvers.

For each solver (DDR, MSKG05 SPH) and wall model the script

1. settles a column of one fluid in a closed box (2D, about 1500 particles, and one small 3D
   column) by kinetic damping (every velocity set to zero when the kinetic energy passes a
   peak: it changes the path to rest, not the state at rest), and measures, against the
   distance from the floor and from the side walls, the particle count per layer of one
   spacing and the density the solver itself sees (its kernel sum, walls included), each
   relative to the bulk at the same height; the fraction of the particles within h of a wall
   that sit on it (pinned, closer than 0.02 h); and the free-surface height against the depth
   the particles' volume gives (:func:`mfsim.validation.measure.interface_heights`, the
   hydrostatic case's measurement);
2. runs a 2D dam break until it has settled and counts the particles within h of a side wall
   and more than h above the free surface (clinging).

    NUMBA_NUM_THREADS=1 python scripts/walls.py
    NUMBA_NUM_THREADS=1 python scripts/walls.py --json docs/walls.json --doc docs/walls.md
    python scripts/walls.py --render docs/walls.json --doc docs/walls.md

Exit code 0, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from mfsim.cpu import cpu_name  # noqa: E402
from mfsim.scene.calibrate import spacing_at_rest  # noqa: E402
from mfsim.simulation import Simulation  # noqa: E402
from mfsim.solvers import sph_kernels as SK  # noqa: E402
from mfsim.solvers import walls as W  # noqa: E402
from mfsim.solvers.neighbours import NeighbourList  # noqa: E402
from mfsim.validation import measure as M  # noqa: E402

COMMAND = "NUMBA_NUM_THREADS=1 python scripts/walls.py --json docs/walls.json --doc docs/walls.md"
#: pinned: closer to a wall than this (kernel radii)
PINNED = 0.02
RHO0 = 3.0
G = 0.05
DDR = {"stiffness": 1.0, "near_stiffness": 2.5}
SPH = {"stiffness": 50.0, "viscosity": 0.5, "particle_mass": "lattice"}
SPH_SPACING = 0.5


def spacing(solver: str, d: int) -> float:
    if solver == "sph":
        return SPH_SPACING
    return spacing_at_rest(RHO0, 1.0, d, DDR["stiffness"], DDR["near_stiffness"])


def scene(solver: str, walls: str, d: int, size, block, dt=None) -> dict:
    """A one-fluid scene: domain [0, size], one block [0, block] at the solver's spacing."""
    s = spacing(solver, d)
    data = {
        "simulation": {
            "solver": solver,
            "dimensions": d,
            "dt": dt if dt is not None else (0.2 if solver == "ddr" else 0.05),
            "steps": 1,
            "kernel_radius": 1.0,
            "gravity": [0.0, -G, 0.0][:d],
            "order": "sequential",
        },
        "domain": {"min": [0.0] * d, "max": list(size), "walls": walls},
        "fluids": [
            {"name": "water", "rest_density": RHO0, "viscosity": 0.3, "quadratic_viscosity": 0.1}
        ],
        "blocks": [{"fluid": "water", "min": [0.0] * d, "max": list(block), "spacing": s}],
    }
    if solver == "ddr":
        data["ddr"] = dict(DDR)
    else:
        data["sph"] = dict(SPH)
    return data


def column(solver: str, walls: str, d: int) -> dict:
    """A column about 16 h wide and 12 h deep (2D) or 5 x 6 x 5 h (3D), whole spacings."""
    s = spacing(solver, d)
    if d == 2:
        m, layers = round(16.0 / s), round(12.0 / s)
        block = [m * s, layers * s]
        size = [m * s, layers * s + 4.0]
    else:
        m, layers = round(5.0 / s), round(6.0 / s)
        block = [m * s, layers * s, m * s]
        size = [m * s, layers * s + 3.0, m * s]
    return scene(solver, walls, d, size, block)


def settle(data: dict, t_end: float) -> Simulation:
    """Step with kinetic damping to t_end."""
    sim = Simulation(data, source="walls")
    solver = sim.solver
    dt = float(data["simulation"]["dt"])
    ke_prev = 0.0
    for _ in range(int(round(t_end / dt))):
        sim.step()
        ke = float(np.einsum("ij,ij->", solver.v, solver.v))
        if ke < ke_prev:
            solver.v[...] = 0.0
            ke = 0.0
        ke_prev = ke
    return sim


def model_density(x: np.ndarray, data: dict) -> np.ndarray:
    """(n,) the density each particle's solver computes at x: DDR's kernel sum, Sakamoto eq.
    (1), SPH's number density sum_j W_poly6 (j = i included), each with the walls' term of
    (M22) under walls = "density" and without any under "projection"."""
    d = data["simulation"]["dimensions"]
    solver = data["simulation"]["solver"]
    lo = np.zeros(d)
    hi = np.asarray(data["domain"]["max"], dtype=np.float64)
    nb = NeighbourList(1.0, 0.0)
    nb.build(x)
    rows = np.repeat(np.arange(x.shape[0]), np.diff(nb.offsets))
    cols = nb.indices.astype(np.int64)
    r = np.sqrt(np.einsum("ij,ij->i", x[cols] - x[rows], x[cols] - x[rows]))
    out = np.zeros(x.shape[0])
    density = data["domain"]["walls"] == "density"
    if solver == "ddr":
        np.add.at(out, rows, np.clip(1.0 - r, 0.0, None) ** 2)
        wall = W.ddr_table(d)[:, 0]
        n0 = 1.0 / spacing(solver, d) ** d
    else:
        out += 1.0
        np.add.at(out, rows, np.clip(1.0 - r * r, 0.0, None) ** 3)
        wall = W.sph_table(d)[:, 0]
        c_poly = SK.kernel_constants(d, 1.0)[0]
        # particles per volume of the rest lattice, as the solver's rho0 / m of (M13)
        n0 = SK.lattice_poly6_sum(spacing(solver, d), 1.0, d, c_poly)
    if density:
        u = np.linspace(0.0, 1.0, wall.shape[0])
        for a in range(d):
            for dist in (x[:, a] - lo[a], hi[a] - x[:, a]):
                near = dist < 1.0
                out[near] += n0 * np.interp(np.maximum(dist[near], 0.0), u, wall)
    return out


def profiles(x: np.ndarray, data: dict) -> dict:
    """The column's measurements (module docstring). Layers are counted in bins of the local
    spacing s' = n^(-1/d) from the wall (n the bulk's number density at that height: a fit
    over the floor's distance, the mean over the side walls' band), each count relative to
    n s' times the bin's area, and the density relative to the bulk's at the same height."""
    d = data["simulation"]["dimensions"]
    s = spacing(data["simulation"]["solver"], d)
    hi = np.asarray(data["domain"]["max"], dtype=np.float64)
    rho = model_density(x, data)
    n = x.shape[0]
    lx, lz = hi[0], (hi[2] if d == 3 else 1.0)
    depth = n * s**d / (lx * lz)

    def cross(t):  # the area (length in 2D) of the cross-section at least t from the sides
        return (lx - 2.0 * t) * ((lz - 2.0 * t) if d == 3 else 1.0)

    surface = M.interface_heights(x, np.zeros(n, dtype=np.int32), [0], 0.0, hi[1])[0]
    y = x[:, 1]
    side = np.minimum(x[:, 0], hi[0] - x[:, 0])  # to the nearest side wall
    if d == 3:
        side = np.minimum(side, np.minimum(x[:, 2], hi[2] - x[:, 2]))
    out = {"depth": depth, "surface": surface, "n": n}
    # floor: particles at least b from the side walls (b = 2 h in 2D; 1.5 h in the narrow 3D
    # column, whose middle would otherwise be 1 h wide), fits over [b, depth - b]
    b = 2.0 if d == 2 else 1.5
    mid = side >= b
    ys = np.arange(b, depth - b)
    nd = [np.sum(mid & (y >= y0) & (y < y0 + 1.0)) / cross(b) for y0 in ys]
    n_fit = np.polyfit(ys + 0.5, nd, 1)
    bulk = mid & (y >= b) & (y <= depth - b)
    rho_fit = np.polyfit(y[bulk], rho[bulk], 1)
    sp = np.polyval(n_fit, 0.0) ** (-1.0 / d)
    floor = []
    for k in range(3):
        sel = mid & (y >= k * sp) & (y < (k + 1) * sp)
        want = np.polyval(n_fit, (k + 0.5) * sp) * sp * cross(b)
        rho_k = np.mean(rho[sel]) / np.polyval(rho_fit, (k + 0.5) * sp) if sel.any() else np.nan
        floor.append((float(np.sum(sel) / want), float(rho_k)))
    out["floor"] = floor
    # side walls: particles in the height band [2 h, depth - 2 h]
    y0, y1 = 2.0, depth - 2.0
    band = (y >= y0) & (y <= y1)
    inner = band & (side >= 2.0)
    n_band = np.sum(inner) / (cross(2.0) * (y1 - y0))
    sp = n_band ** (-1.0 / d)
    bulk_rho = float(np.mean(rho[inner]))
    sides = []
    for k in range(3):
        sel = band & (side >= k * sp) & (side < (k + 1) * sp)
        want = n_band * (cross(k * sp) - cross((k + 1) * sp)) * (y1 - y0)
        sides.append((float(np.sum(sel) / want), float(np.mean(rho[sel]) / bulk_rho)))
    out["side"] = sides
    # pinned: of the particles within h of a wall (the floor or a side), those on it
    wall_dist = np.minimum(side, y)
    out["pinned"] = float(np.sum(wall_dist < PINNED) / max(1, np.sum(wall_dist < 1.0)))
    return out


def step_cost(sim: Simulation, steps: int = 200) -> float:
    """Milliseconds per step of the settled column, the best of 3 runs of ``steps`` steps."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        sim.step(steps)
        best = min(best, (time.perf_counter() - t0) / steps)
    return 1e3 * best


def dam_break(solver: str, walls: str) -> dict:
    """A 2D dam break (a 6 x 12 h block in a 24 h wide box), run to t = 600 with its
    viscosity, then kinetic damping to rest; particles within h of a side wall and more than h
    above the free surface."""
    s = spacing(solver, 2)
    block = [round(6.0 / s) * s, round(12.0 / s) * s]
    data = scene(solver, walls, 2, [24.0, 16.0], block)
    dt = float(data["simulation"]["dt"])
    sim = Simulation(data, source="walls")
    for _ in range(int(round(600.0 / dt))):
        sim.step()
    x = np.array(sim.frame()[0])
    surface = M.interface_heights(
        x, np.zeros(x.shape[0], dtype=np.int32), [0], 0.0, 16.0, strip=(6.0, 18.0)
    )[0]
    side = np.minimum(x[:, 0], 24.0 - x[:, 0])
    cling = int(np.sum((side < 1.0) & (x[:, 1] > surface + 1.0)))
    return {"n": int(x.shape[0]), "surface": float(surface), "cling": cling}


def measure(quick: bool = False) -> dict:
    res: dict = {"columns": [], "dam": []}
    t2, t3 = (150.0, 60.0) if quick else (400.0, 150.0)
    for d, t_end in ((2, t2), (3, t3)):
        for solver in ("ddr", "sph"):
            for walls in ("projection", "density"):
                data = column(solver, walls, d)
                t0 = time.perf_counter()
                sim = settle(data, t_end)
                x = np.array(sim.frame()[0])
                row = profiles(x, data)
                row["step_ms"] = step_cost(sim)
                row.update(d=d, solver=solver, walls=walls, seconds=time.perf_counter() - t0)
                res["columns"].append(row)
                print(_column_line(row), flush=True)
    for solver in ("ddr", "sph"):
        for walls in ("projection", "density"):
            row = dam_break(solver, walls)
            row.update(solver=solver, walls=walls)
            res["dam"].append(row)
            print(f"dam break {solver} {walls}: {row}", flush=True)
    return res


def _column_line(r: dict) -> str:
    f = " ".join(f"{c:.2f}/{p:.3f}" for c, p in r["floor"])
    s = " ".join(f"{c:.2f}/{p:.3f}" for c, p in r["side"])
    return (
        f"{r['d']}D {r['solver']:3s} {r['walls']:10s} n={r['n']:5d} pinned={r['pinned']:.2f} "
        f"floor[count/rho]={f} side={s} "
        f"surface {r['surface']:.2f} vs {r['depth']:.2f} ({r['seconds']:.0f} s)"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--doc", help="write the docs page (markdown) here")
    ap.add_argument("--quick", action="store_true", help="shorter settling (a smoke run)")
    ap.add_argument("--json", help="also write the measurements (JSON) here")
    ap.add_argument("--render", help="no runs: render --doc from this JSON of a run")
    args = ap.parse_args(argv)
    if args.render:
        try:
            res = json.loads(Path(args.render).read_text())
        except (OSError, ValueError) as exc:
            print(f"--render: cannot read {args.render}: {exc}", file=sys.stderr)
            return 2
    else:
        res = measure(args.quick)
        res["cpu"] = cpu_name()
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    if args.doc:
        Path(args.doc).write_text(render(res))
    return 0


def render(res: dict) -> str:
    """The docs page."""
    lines = [
        "# Walls",
        "",
        "<!-- made by scripts/walls.py; do not edit by hand -->",
        "",
        'Two wall models for the closed sides of the box, `[domain] walls`: `"projection"`',
        "(the default: positions are clamped into the box, [method (M5)](method.md)) and",
        '`"density"` (each closed side also stands for a half-space of fluid at rest in the',
        "density and pressure, [method (M22)](method.md)). Both solvers, both models, one fluid:",
        "",
        "* **Columns**: a column (2D: about 16 h wide and 12 h deep; 3D: 5 x 6 x 5 h) settled",
        "  from its lattice by kinetic damping. *Pinned*: of the particles within h of a wall,",
        f"  the fraction closer than {PINNED} h to it. Layers k = 1, 2, 3 from the floor (away",
        "  from the sides) and from the side walls (in the band 2 h above the floor to 2 h below",
        "  the surface), each one local spacing s' = n^(-1/d) thick (n the bulk's number",
        "  density at that height): *count* is the particles in the layer over n s' times its",
        "  area (1: the bulk's), *density* the solver's own kernel sum there (DDR: Sakamoto",
        "  eq. (1); SPH: sum W_poly6, j = i included; each with the walls' term under",
        "  `density`) over the bulk's at the same height. *Surface*: the free-surface height",
        "  ([validation](validation.md)'s measurement) against the depth the particles' volume",
        "  gives (n s^d over the floor's area, s the seeding spacing).",
        "* **Dam break**: a 6 x 12 h block released in a 24 h wide box, run to t = 600;",
        "  *clinging* counts the particles within h of a side wall and more than h above the",
        "  free surface.",
        "* **Step**: milliseconds per step of the settled column, one thread (best of 3 x 200",
        "  steps).",
        "",
        f"DDR: k = {DDR['stiffness']:g}, k_near = {DDR['near_stiffness']:g}, rest density "
        f"{RHO0:g}, dt = 0.2, |g| = {G:g}, at-rest spacings. SPH: k = {SPH['stiffness']:g}, mu = "
        f'{SPH["viscosity"]:g}, particle_mass = "{SPH["particle_mass"]}", spacing '
        f"{SPH_SPACING:g} h, dt = 0.05.",
        "",
        "| d | solver | walls | particles | pinned | floor count k=1,2,3 | floor density k=1,2 "
        "| side count k=1,2,3 | side density k=1,2 | surface / depth | step ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["columns"]:
        fc = ", ".join(f"{c:.2f}" for c, _ in r["floor"])
        fd = ", ".join(f"{p:.3f}" for _, p in r["floor"][:2])
        sc = ", ".join(f"{c:.2f}" for c, _ in r["side"])
        sd = ", ".join(f"{p:.3f}" for _, p in r["side"][:2])
        lines.append(
            f"| {r['d']} | {r['solver']} | {r['walls']} | {r['n']} | {r['pinned']:.2f} | {fc} "
            f"| {fd} | {sc} | {sd} | {r['surface']:.2f} / {r['depth']:.2f} "
            f"| {r['step_ms']:.2f} |"
        )
    lines += [
        "",
        "| solver | walls | particles | clinging | free surface |",
        "|---|---|---|---|---|",
    ]
    for r in res["dam"]:
        lines.append(
            f"| {r['solver']} | {r['walls']} | {r['n']} | {r['cling']} | {r['surface']:.2f} |"
        )
    lines += ["", notes(res), "", f"Made with `{COMMAND}` on {res['cpu']}.", ""]
    return "\n".join(lines)


def notes(res: dict) -> str:
    """The reading of the tables, with the measured numbers."""

    def col(d, solver, walls):
        return next(
            r
            for r in res["columns"]
            if r["d"] == d and r["solver"] == solver and r["walls"] == walls
        )

    def dam(solver, walls):
        return next(r for r in res["dam"] if r["solver"] == solver and r["walls"] == walls)

    def drop(r):  # the surface's shortfall, a fraction of the depth
        return 100.0 * (r["depth"] - r["surface"]) / r["depth"]

    cost = ", ".join(
        f"{d}D {sv.upper()} {col(d, sv, 'density')['step_ms'] / col(d, sv, 'projection')['step_ms']:.2f}x"
        for d in (2, 3)
        for sv in ("ddr", "sph")
    )
    pinned = ", ".join(
        f"{col(d, sv, 'projection')['pinned']:.2f}" for d in (2, 3) for sv in ("ddr", "sph")
    )
    return "\n".join(
        [
            "## Obstacles",
            "",
            'Under `walls = "density"` the `[[obstacles]]` (spheres, boxes, planes and meshes) '
            "count the",
            "same way: each one within h of a particle adds the half-space behind the tangent "
            "plane of its",
            "nearest surface point ((M22) of [the method](method.md)). "
            "`tests/test_wall_obstacles.py` checks",
            "it: a plane obstacle gives exactly the terms of the box's floor, a mesh box those "
            "of the",
            "analytic box, and in a 2D tank settling around a sphere (R = 1.5 h, 120 steps) 27 "
            "of the 85",
            "particles within h of the sphere sit on its surface with projection walls, none "
            "with density",
            "walls (the nearest 0.14 h off).",
            "",
            "## Reading",
            "",
            f"* **Pinned layer.** With projection walls {pinned} (2D DDR, 2D SPH, 3D DDR, 3D SPH)",
            "  of the particles within h of a wall sit on it: the first layer from the wall holds",
            "  up to twice the bulk's count (the pinned layer and the next one, with the gap",
            "  between them), and the solver's density there is below the bulk's (the kernel is",
            "  cut off). With density walls no particle is pinned in any case, the first layer",
            "  holds the bulk's count to within 10 % in 2D (the layers of a settled lattice do",
            "  not line up exactly with bins of the mean spacing; in the 5 h wide 3D column the",
            "  floor's layers are counted on a 2 h wide middle, a few dozen particles each, and",
            "  swing by 20-30 % under either model), and the solver's density in the first",
            "  layer is the bulk's within "
            f"{100 * max(abs(1 - c[1]) for r in res['columns'] if r['walls'] == 'density' for c in r['floor'][:1] + r['side'][:1]):.1f} %.",
            "* **Hydrostatic heights.** The free surface lies below the depth the particles'",
            "  volume gives by the fluid's compression under its own weight (DDR at k = 1 is",
            "  soft: about 16 % at the floor of a 12 h column, [validation](validation.md)) and,",
            "  with projection walls, by the volume lost to the pinned layer and its gap: "
            f"{drop(col(2, 'ddr', 'projection')):.1f} % against {drop(col(2, 'ddr', 'density')):.1f} %"
            f" of the depth for 2D DDR, {drop(col(2, 'sph', 'projection')):.1f} % against "
            f"{drop(col(2, 'sph', 'density')):.1f} % for 2D SPH, "
            f"{drop(col(3, 'ddr', 'projection')):.1f} % against {drop(col(3, 'ddr', 'density')):.1f} %"
            f" for 3D DDR and {drop(col(3, 'sph', 'projection')):.1f} % against "
            f"{drop(col(3, 'sph', 'density')):.1f} % for 3D SPH (the narrow 3D column has",
            "  the most wall per volume).",
            "* **Clinging.** After the dam break settles, "
            f"{dam('ddr', 'projection')['cling']} (DDR) and {dam('sph', 'projection')['cling']} "
            "(SPH) particles stay on the side walls more than h above the free surface with "
            f"projection walls, {dam('ddr', 'density')['cling']} and "
            f"{dam('sph', 'density')['cling']} with density walls. This small, shallow case",
            "  does not show clinging under projection walls. Under",
            "  density walls an under-dense particle at the free surface has P < 0, and the",
            "  wall's mirrored pressure then pulls it towards the wall as its neighbours would",
            "  (adhesion, the counterpart of DDR's cohesion): the likely hold of the DDR ones,",
            "  not examined further. A wall that only pushes would remove it, at the price of",
            "  the balance of the layer at rest next to it (where P < 0 and P_near > 0 cancel).",
            f"* **Cost.** The step with density walls against projection walls: {cost}. These",
            "  timings come from a CPU shared with other jobs and vary by more than the",
            "  differences between the passes (an SPH step with more passes measured faster);",
            "  read them as an upper bound only. DDR runs one relaxation kernel with the walls",
            "  for every particle (six distance tests each, table look-ups within h of a side;",
            "  3D then runs the dimension-generic relaxation instead of the 3D form of",
            "  `ddr_kernels_3d`); SPH adds two O(n) passes.",
            "  With projection walls (the default) the plan is what it was.",
        ]
    )


if __name__ == "__main__":
    sys.exit(main())
