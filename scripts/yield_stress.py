"""Why settled DDR fluid freezes: the 3D cube of validation case 2 under one change at a time.

Each run is `configs/validation/droplet_3d.toml` (a 343-particle cube of "drop" inside
"ambient" filling a closed 10 h box, k = 1, k_near = 2.5, interface strength 0.3, dt = 0.2,
viscosity 0.3 / 0.1) with one parameter changed, stepped through `mfsim.Simulation` for 80 time
units. Printed, as Markdown tables:

* roundness (min / max outer radius over 64 directions, the case's measure) at a few times;
* the cube residual c4(t) / c4(0): the cubic fourth moment of the drop about its centroid,
  ``c4 = (<x^4 + y^4 + z^4> - 3/5 <r^4>) / <r^2>^2`` (0 for a ball, -0.126 for a uniform cube),
  as a fraction of its seeded value (1: still the cube; 0: a ball);
* the time after which c4 changes by less than 0.05 of its seeded value (the stall), the
  drop's RMS speed over the last 10 time units and the largest angular velocity of its rigid
  spin, ``|I^-1 L|``.

``--sigma`` measures sigma for the interface strengths and near stiffnesses used (the Laplace
fit of docs/surface_tension.md section 3, shortened); ``--rule`` sets the cube's final
residual against sigma / (R Pi_near) over sizes and three seeds; ``--ellipse`` runs the
elliptic 2D drop of docs/surface_tension.md section 5 at several near stiffnesses.

``--quick`` runs a subset (under two minutes); the default runs every table of the 3D cube (two to five minutes on two CPUs).

    python scripts/yield_stress.py --quick
    python scripts/yield_stress.py
    python scripts/yield_stress.py --sigma
    python scripts/yield_stress.py --rule
    python scripts/yield_stress.py --ellipse
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mfsim.config import scene_from_dict  # noqa: E402
from mfsim.scene.build import build_arrays  # noqa: E402
from mfsim.scene.calibrate import lattice_sums, rest_density_at_rest  # noqa: E402
from mfsim.simulation import Simulation  # noqa: E402
from mfsim.validation import cases as C  # noqa: E402
from mfsim.validation import measure as M  # noqa: E402

T_END = 80.0
TIMES = (4.0, 10.0, 20.0, 40.0, 80.0)


def c4(x: np.ndarray) -> float:
    """Cubic fourth moment about the centroid, in the box's axes: 0 for a ball."""
    r = x - x.mean(axis=0)
    r2 = np.einsum("ij,ij->i", r, r)
    return float((np.mean(np.sum(r**4, axis=1)) - 0.6 * np.mean(r2**2)) / np.mean(r2) ** 2)


def cube(size: float = 1.0, **change) -> dict:
    """The droplet_3d scene (at ``size`` times its lengths) with [ddr] / [simulation] keys,
    both fluids' keys (``fluid_*``), or ``rest_factor`` (rest density = factor x the rest
    density at which the seeded lattice is at rest) changed."""
    data = C.scaled(C.load("droplet_3d"), size)
    sim, ddr = data["simulation"], data["ddr"]
    factor = change.pop("rest_factor", None)
    for key, val in change.items():
        if key.startswith("fluid_"):
            for f in data["fluids"]:
                f[key[6:]] = val
        elif key in ("dt", "order"):
            sim[key] = val
        else:
            ddr[key] = val
    s = data["blocks"][0]["spacing"]
    rho = rest_density_at_rest(s, 1.0, 3, ddr["stiffness"], ddr["near_stiffness"])
    for f in data["fluids"]:
        f["rest_density"] = rho * (factor if factor is not None else 1.0)
    sim["steps"] = int(round(T_END / sim["dt"]))
    return data


def ball_ceiling(x: np.ndarray, n: int, tries: int = 20, seed: int = 0) -> tuple[float, float]:
    """Roundness (mean, min) of the n particles nearest to points near the box's centre: a
    perfect ball of the settled fluid's own structure, the best the measure can read."""
    rng = np.random.default_rng(seed)
    centre = 0.5 * (x.min(axis=0) + x.max(axis=0))
    out = []
    for _ in range(tries):
        c = centre + rng.uniform(-1.0, 1.0, 3)
        idx = np.argsort(np.linalg.norm(x - c, axis=1))[:n]
        out.append(M.roundness(x[idx]))
    return float(np.mean(out)), float(np.min(out))


def spin(x: np.ndarray, v: np.ndarray) -> float:
    """|omega| of a blob's rigid rotation about its centroid, I^-1 L."""
    r, u = x - x.mean(axis=0), v - v.mean(axis=0)
    inertia = np.eye(3) * np.sum(r * r) - r.T @ r
    return float(np.linalg.norm(np.linalg.solve(inertia, np.cross(r, u).sum(axis=0))))


def run(data: dict, noise: float = 0.0, seed: int = 0) -> dict:
    """Step the scene to T_END, sampling every time unit. ``noise``: every time unit, add a
    Gaussian velocity of this RMS per component to every particle (a diagnostic agitation)."""
    scene = scene_from_dict(data)
    arrays = build_arrays(scene)
    sim = Simulation(scene, arrays=arrays, threads=1, log=None)
    dt = data["simulation"]["dt"]
    per = max(1, int(round(1.0 / dt)))
    drop = sim.labels == 1
    rng = np.random.default_rng(seed)
    t, rnd, cc, vrms, om = [], [], [], [], []
    failed = None
    t0 = time.perf_counter()
    for k in range(int(round(T_END / dt / per)) + 1):
        x, v, _ = sim.frame()
        t.append(sim.time)
        rnd.append(M.roundness(x[drop]))
        cc.append(c4(x[drop]))
        vrms.append(M.rms_speed(v[drop]))
        om.append(spin(x[drop], v[drop]))
        if k * per * dt >= T_END - 1e-9:
            break
        if noise > 0.0:
            st = sim.state()
            st["v"] = st["v"] + noise * rng.standard_normal(st["v"].shape)
            sim.set_state(st)
        try:
            sim.step(per)
        except Exception as exc:  # a guard: report it
            failed = type(exc).__name__
            break
    x, _, _ = sim.frame()
    t, rnd, cc, vrms = map(np.asarray, (t, rnd, cc, vrms))
    frac = cc / cc[0]
    moved = np.abs(frac - frac[-1]) > 0.05
    stall = float(t[np.nonzero(moved)[0][-1] + 1]) if moved.any() and not failed else 0.0
    return {
        "t": t,
        "round": rnd,
        "c4": frac,
        "stall": stall if not failed else float("nan"),
        "vrms": float(np.mean(vrms[t >= t[-1] - 10.0])),
        "spin": float(np.max(om)),
        "x": np.array(x, copy=True),
        "drop": drop,
        "n": int(sim.arrays.n),
        "failed": failed,
        "seconds": time.perf_counter() - t0,
    }


def at(r: dict, key: str, tt: float) -> str:
    i = np.nonzero(np.isclose(r["t"], tt))[0]
    return f"{r[key][i[0]]:.2f}" if len(i) else "-"


def table(title: str, label: str, rows: list[tuple[str, dict]]) -> None:
    times = ", ".join(f"{t:g}" for t in TIMES)
    print(f"\n**{title}**\n")
    print(
        f"| {label} | roundness at t = {times} | c4 / c4(0) at t = {times} "
        "| stall after | drop RMS speed, last 10 | drop's spin, largest | note |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, r in rows:
        rnd = " / ".join(at(r, "round", t) for t in TIMES)
        cc = " / ".join(at(r, "c4", t) for t in TIMES)
        note = f"guard stopped it ({r['failed']}) at t = {r['t'][-1]:g}" if r["failed"] else ""
        print(
            f"| {name} | {rnd} | {cc} | {r['stall']:g} | {r['vrms']:.2g} | {r['spin']:.2g} | {note} |"
        )
    sys.stdout.flush()


def sweep(title: str, label: str, changes: list[tuple[str, dict]], **kw) -> None:
    rows = []
    for name, ch in changes:
        ch = dict(ch)
        size = ch.pop("size", 1.0)
        noise = ch.pop("noise", 0.0)
        rows.append((name, run(cube(size, **ch), noise=noise, **kw)))
    table(title, label, rows)


def sigmas(sets: list[tuple[float, float]]) -> None:
    """sigma (3D, between two equal fluids, the cube's spacing and dt) for (interface strength,
    k_near) pairs, by the Laplace fit of docs/surface_tension.md section 3 over R = 3 and 4 h,
    two seeds, 20 time units of samples each (shorter than the section's 40)."""
    from mfsim.validation.tension import Fluid, laplace

    print("\n**sigma for the cube's parameters** (Laplace fit, R = 3, 4 h, seeds 0, 1):\n")
    print("| interface_strength | k_near / k | sigma | sigma_R at R = 3, 4 h | chi² / dof |")
    print("|---|---|---|---|---|")
    for k_int, k_near in sets:
        fluid = Fluid(interface_strength=k_int, k_near=k_near, spacing=0.5197, dims=3)
        fit = laplace(fluid, (3.0, 4.0), "interface", 0.2, (0, 1), t_avg=20.0)
        per = ", ".join(f"{p['sigma_R']:.3f}" for p in fit.points)
        print(
            f"| {k_int:g} | {k_near:g} | {fit.sigma:.3f} ± {fit.uncertainty:.3f} | {per} "
            f"| {fit.chi2:.2f} |"
        )
        sys.stdout.flush()


#: sigma (3D, between two equal fluids) measured by ``--sigma`` for (interface strength,
#: k_near / k) at k = 1, the cube's spacing 0.5197 h and dt = 0.2
SIGMA = {
    (0.3, 2.5): 0.358,
    (0.6, 2.5): 0.605,
    (1.0, 2.5): 0.725,
    (0.3, 0.5): 0.236,
    (0.3, 1.0): 0.278,
}


def near_pressure(k_near: float, spacing: float = 0.5197, d: int = 3) -> float:
    """The pressure of the near term alone in the bulk at rest, n h k_near rho_near S2 / (2 d)
    over the seeded lattice (n = 1 / spacing^d): the repulsion that the negative P of eq. (3)
    balances there (``mfsim.scene.calibrate``). Units of a 3D pressure, mass / (h time^2)."""
    s = lattice_sums(spacing, 1.0, d)
    return k_near * s["near"] * s["s2"] / (2 * d * spacing**d)


def rule(seeds=(0, 1, 2)) -> None:
    """Final cube residual against sigma / (R Pi_near) over interface strengths, near
    stiffnesses and sizes, three seeds of the blocks' jitter each."""
    print(
        "\n**Capillary stress against the near pressure** (c4 / c4(0) at t = 80, mean and range "
        f"over seeds {', '.join(map(str, seeds))}; R the cube's volume radius):\n"
    )
    print(
        "| interface_strength | k_near / k | size | R / h | sigma | Pi_near | "
        "sigma / (R Pi_near) | c4 / c4(0) at t = 80 | roundness at t = 80 | drop RMS speed |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (k_int, k_near), sigma in SIGMA.items():
        for size in (1.0, 1.5, 2.0):
            out = []
            for seed in seeds:
                data = cube(size, interface_strength=k_int, near_stiffness=k_near)
                data["simulation"]["seed"] = seed
                out.append(run(data))
            n = int(out[0]["drop"].sum())
            R = (n * 0.5197**3 * 3.0 / (4.0 * np.pi)) ** (1.0 / 3.0)
            pi = near_pressure(k_near)
            c = np.array([r["c4"][-1] for r in out])
            rd = np.array([r["round"][-1] for r in out])
            vv = max(r["vrms"] for r in out)
            print(
                f"| {k_int:g} | {k_near:g} | {size:g} | {R:.2f} | {sigma:.3f} | {pi:.3f} | "
                f"{sigma / (R * pi):.3f} | {c.mean():.2f} ({c.min():.2f} .. {c.max():.2f}) | "
                f"{rd.mean():.2f} ({rd.min():.2f} .. {rd.max():.2f}) | {vv:.2g} |"
            )
            sys.stdout.flush()


def ellipses(k_nears=(0.5, 1.0, 2.5), periods: float = 2.0) -> None:
    """The elliptic 2D drop of docs/surface_tension.md section 5 (R = 8 h, eps = 0.15, no
    viscosity, dt = 0.2, seeded elliptic) at several near stiffnesses, each fluid's rest
    density at rest on the lattice of spacing 0.4259 h. The run lasts ``periods`` periods
    predicted with the section's sigma for k_near / k = 2.5 (0.174 free, 0.243 interface)."""
    from mfsim.validation.tension import Fluid, oscillation

    print(
        "\n**The elliptic 2D drop against the near stiffness** (R = 8 h, eps = 0.15, no "
        f"viscosity; {periods:g} periods predicted for k_near / k = 2.5):\n"
    )
    print(
        "| surface | k_near / k | q / q_0 at a quarter period | q / q_0 at half a period "
        "| q_end / q_0 | passes through round | predicted period |"
    )
    print("|---|---|---|---|---|---|---|")
    for surface, sigma in (("free", 0.174), ("interface", 0.243)):
        for k_near in k_nears:
            fluid = Fluid(
                k_near=k_near, spacing=0.4259, dims=2, viscosity=0.0, quadratic_viscosity=0.0
            )
            o = oscillation(fluid, 8.0, sigma, surface=surface, periods=periods)
            t, q = np.asarray(o.t), np.asarray(o.q) / o.q0
            quarter = float(np.interp(o.period_pred / 4.0, t, q))
            half = float(np.interp(o.period_pred / 2.0, t, q))
            print(
                f"| {surface} | {k_near:g} | {quarter:.2f} | {half:.2f} | "
                f"{o.q_end / o.q0:.2f} | {o.crossings} | {o.period_pred:.0f} |"
            )
            sys.stdout.flush()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a subset, under two minutes")
    ap.add_argument(
        "--rule",
        action="store_true",
        help="only the table of capillary stress against the near pressure (about seven minutes)",
    )
    ap.add_argument(
        "--ellipse",
        action="store_true",
        help="only the elliptic 2D drop at several near stiffnesses (a few minutes)",
    )
    ap.add_argument(
        "--sigma",
        action="store_true",
        help="only measure sigma for the interface strengths and near stiffnesses of the "
        "tables (about two minutes)",
    )
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cmd = "python scripts/yield_stress.py" + (" --quick" if args.quick else "")
    cmd += " --sigma" if args.sigma else ""
    cmd += " --rule" if args.rule else ""
    cmd += " --ellipse" if args.ellipse else ""
    print(f"Made by `{cmd}`.")
    if args.sigma:
        sigmas([(0.3, 2.5), (0.6, 2.5), (1.0, 2.5), (0.3, 0.5), (0.3, 1.0)])
        print(f"\n{time.perf_counter() - t0:.0f} s wall.")
        return 0
    if args.ellipse:
        ellipses()
        print(f"\n{time.perf_counter() - t0:.0f} s wall.")
        return 0
    if args.rule:
        rule()
        print(f"\n{time.perf_counter() - t0:.0f} s wall.")
        return 0

    base = run(cube())
    x, drop = base["x"], base["drop"]
    m, lo = ball_ceiling(x, int(drop.sum()))
    print("\n**What the measure can read** (roundness of a ball of settled fluid):\n")
    print("| drop | particles | roundness, mean (min) over 20 centres |")
    print("|---|---|---|")
    print(f"| ball of the settled box's own particles | {int(drop.sum())} | {m:.2f} ({lo:.2f}) |")
    if not args.quick:
        for size in (1.5, 2.0):
            r = run(cube(size))
            n = int(r["drop"].sum())
            m, lo = ball_ceiling(r["x"], n)
            print(f"| the same at size {size:g} | {n} | {m:.2f} ({lo:.2f}) |")
    table("The case as written", "scene", [("droplet_3d", base)])

    if args.quick:
        sweep(
            "Interface strength",
            "interface_strength",
            [(f"{v:g}", {"interface_strength": v}) for v in (0.3, 1.0, 3.0)],
        )
        sweep(
            "Agitation (a diagnostic)",
            "noise RMS per time unit",
            [(f"{v:g}", {"noise": v}) for v in (0.0, 0.03)],
        )
    else:
        sweep(
            "Near stiffness (rest density at rest for each)",
            "k_near / k",
            [(f"{v:g}", {"near_stiffness": v}) for v in (0.5, 1.0, 2.5, 5.0)],
        )
        sweep(
            "Rest density / at-rest rest density of the seeded lattice",
            "rest factor",
            [(f"{v:g}", {"rest_factor": v}) for v in (0.8, 0.9, 1.0, 1.1, 1.25)],
        )
        sweep(
            "Time step (same time span)",
            "dt",
            [(f"{v:g}", {"dt": v}) for v in (0.4, 0.2, 0.1, 0.05)],
        )
        sweep(
            "Stiffness k at k_near / k = 2.5 (k dt^2 at fixed dt)",
            "k",
            [
                (f"{v:g}", {"stiffness": v, "near_stiffness": 2.5 * v})
                for v in (0.25, 0.5, 1.0, 2.0)
            ],
        )
        sweep(
            "Sweep order",
            "order",
            [(v, {"order": v}) for v in ("parallel", "sequential")],
        )
        sweep(
            "Viscosity (both fluids)",
            "alpha, beta",
            [
                (f"{a:g}, {b:g}", {"fluid_viscosity": a, "fluid_quadratic_viscosity": b})
                for a, b in ((0.0, 0.0), (0.3, 0.1), (0.0, 0.1), (1.0, 0.3))
            ],
        )
        sweep(
            "Interface strength",
            "interface_strength",
            [(f"{v:g}", {"interface_strength": v}) for v in (0.0, 0.3, 0.6, 1.0, 2.0, 3.0)],
        )
        sweep(
            "Size (R / h) at the shipped parameters and at interface strength 1",
            "size, interface_strength",
            [
                (f"{s:g}, {v:g}", {"size": s, "interface_strength": v})
                for v in (0.3, 1.0)
                for s in (1.0, 1.5, 2.0)
            ],
        )
        sweep(
            "Agitation (a diagnostic, not a fix)",
            "noise RMS per time unit",
            [(f"{v:g}", {"noise": v}) for v in (0.0, 0.01, 0.03, 0.1)],
        )
    print(f"\n{time.perf_counter() - t0:.0f} s wall.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
