#!/usr/bin/env python
"""The largest stable dt of DDR's relaxation against k, k_near and rest density: the constants
of mfsim.solvers.timestep's DDR bound.

Each case is a hydrostatic column of one fluid (6 h wide, 8 h deep, 3 h deep in 3D, 3 h of air
above it, gravity 0.05 along -y, h = 1) seeded at its at-rest spacing
(:func:`mfsim.scene.calibrate.spacing_at_rest`), run to T = 40 under the calibration's one
stability test (:func:`mfsim.validation.calibration.run_checked`: the guards, no particle
moving more than h in a step, the kinetic energy under the free fall from the lid plus the
elastic energy the seeded column stores, nobody at the lid at the end). The largest stable dt is bisected to 3 %
(:func:`~mfsim.validation.calibration.largest_stable_dt`). The table gives, at the stable
end of each bracket, k rho0 dt^2 / h and k_near rho0 dt^2 / h (k_tension = 1): the first is
what :data:`mfsim.solvers.timestep.RELAX_K` bounds, the second (cases with k_near >> k)
:data:`~mfsim.solvers.timestep.RELAX_NEAR`.

    python scripts/relax_stability.py                       # the whole grid (about 15 min)
    python scripts/relax_stability.py --quick               # 2D, rest density 3, two ratios
    python scripts/relax_stability.py --json stab.json

Runs on one numba thread (``--threads``); the results do not depend on it (sequential order).
"""

from __future__ import annotations

import argparse
import json
import time

from mfsim.cpu import cpu_name

#: (dimensions, rest density, k, k_near) of the full grid
GRID = (
    [(2, r, 1.0, q) for r in (2.0, 3.0, 6.0, 10.0) for q in (0.5, 1.0, 2.5, 5.0)]
    + [(3, r, 1.0, q) for r in (3.0, 6.0, 10.0) for q in (1.0, 2.5, 5.0)]
    # the near pressure alone (k_near / k = 20, 100)
    + [(2, r, 1.0 / q, 1.0) for r in (3.0, 6.0) for q in (20.0, 100.0)]
)
QUICK = [(2, 3.0, 1.0, 1.0), (2, 3.0, 1.0, 5.0)]


def column(d: int, rho0: float, k: float, kn: float, g: float = 0.05) -> tuple[float, dict]:
    """(spacing, scene dict) of the column of one case."""
    from mfsim.scene.calibrate import spacing_at_rest

    s = spacing_at_rest(rho0, 1.0, d, k, kn)
    n = [round(6.0 / s), round(8.0 / s), round(3.0 / s)][:d]
    size = [c * s for c in n]
    top = list(size)
    top[1] += 3.0
    return s, {
        "simulation": {
            "dimensions": d,
            "dt": 0.1,
            "kernel_radius": 1.0,
            "gravity": [0.0, -g, 0.0][:d],
            "order": "sequential",
        },
        "ddr": {"stiffness": k, "near_stiffness": kn},
        "domain": {"min": [0.0] * d, "max": top},
        "fluids": [{"name": "w", "rest_density": rho0}],
        "blocks": [{"fluid": "w", "min": [0.0] * d, "max": size, "spacing": s}],
    }


def case(d: int, rho0: float, k: float, kn: float, t_end: float = 40.0) -> dict:
    from mfsim.validation.calibration import largest_stable_dt, run_checked

    try:
        s, data = column(d, rho0, k, kn)
    except ValueError as exc:  # no spacing between 0.15 h and 0.95 h is at rest
        return {"d": d, "rho0": rho0, "k": k, "k_near": kn, "skipped": str(exc)}
    t0 = time.perf_counter()
    b = largest_stable_dt(lambda dt: run_checked(data, dt, t_end), 0.2, rel=0.03)
    fail = next((t[2].why for t in b.trials if not t[1]), "").split(" (")[0]
    out = {
        "d": d,
        "rho0": rho0,
        "k": k,
        "k_near": kn,
        "spacing": s,
        "dt_stable": b.lo,
        "dt_unstable": b.hi,
        "first_failure": fail,
        "seconds": time.perf_counter() - t0,
    }
    if b.lo is not None:
        out["k_rho0_dt2"] = k * rho0 * b.lo**2
        out["k_near_rho0_dt2"] = kn * rho0 * b.lo**2
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two 2D cases")
    ap.add_argument("--threads", type=int, default=1, help="numba threads (default 1)")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)

    import numba

    numba.set_num_threads(args.threads)
    rows = []
    print(
        "| d | rho0 | k | k_near | spacing | dt stable / unstable | k rho0 dt^2 | "
        "k_near rho0 dt^2 | first failure |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for d, rho0, k, kn in QUICK if args.quick else GRID:
        r = case(d, rho0, k, kn)
        rows.append(r)
        if "skipped" in r:
            print(f"| {d} | {rho0:g} | {k:g} | {kn:g} | - | skipped: {r['skipped']} | | | |")
            continue
        lo = f"{r['dt_stable']:.4g}" if r["dt_stable"] else "-"
        hi = f"{r['dt_unstable']:.4g}" if r["dt_unstable"] else "-"
        kd = f"{r['k_rho0_dt2']:.3g}" if "k_rho0_dt2" in r else "-"
        nd = f"{r['k_near_rho0_dt2']:.3g}" if "k_near_rho0_dt2" in r else "-"
        print(
            f"| {d} | {rho0:g} | {k:g} | {kn:g} | {r['spacing']:.4g} | {lo} / {hi} | {kd} | "
            f"{nd} | {r['first_failure']} |",
            flush=True,
        )
    main_rows = [r for r in rows if "k_rho0_dt2" in r and r["k_near"] / r["k"] <= 5.0]
    near_rows = [r for r in rows if "k_near_rho0_dt2" in r and r["k_near"] / r["k"] > 5.0]
    if main_rows:
        v = [r["k_rho0_dt2"] for r in main_rows]
        print(
            f"\nk rho0 dt^2 / h at the largest stable dt (k_near / k <= 5): {min(v):.3g} .. "
            f"{max(v):.3g}"
        )
    if near_rows:
        v = [r["k_near_rho0_dt2"] for r in near_rows]
        print(
            f"k_near rho0 dt^2 / h at the largest stable dt (k_near / k > 5): {min(v):.3g} .. "
            f"{max(v):.3g}"
        )
    print(f"CPU: {cpu_name()}, {args.threads} numba thread(s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cpu": cpu_name(), "threads": args.threads, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
