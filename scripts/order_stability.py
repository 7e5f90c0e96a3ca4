#!/usr/bin/env python
"""Stability of the parallel (slab) order against the sequential reference order.

Runs each shipped scene with `order = "sequential"` and `order = "parallel"` at 1x, 2x and 4x
its dt over the same simulated time (steps divided by the factor), and reports whether the
numerical guards held (no NaN, nobody outside the box, kinetic energy under the bound of
`mfsim.solvers.guards`), the peak kinetic energy per particle, and the scene's outcome:

* three_fluids: mean heights ordered heavy < mid < light at the end, and their spread;
* bubbles: the gas's mean height at the end minus the water's;
* dam_break: how far the front (99th percentile of x) has run at the end.

    python scripts/order_stability.py [--scenes three_fluids bubbles] [--factors 1 2 4] [--json P]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def outcome(name: str, solver) -> str:
    x, _, lab = solver.frame_arrays()
    names = solver.arrays.fluid_names
    if name == "three_fluids":
        hs = [float(x[lab == names.index(f), 1].mean()) for f in ("heavy", "mid", "light")]
        ok = hs[0] < hs[1] < hs[2]
        return f"{'ordered' if ok else 'NOT ordered'} {hs[0]:.2f} < {hs[1]:.2f} < {hs[2]:.2f}"
    if name == "bubbles":
        g = lab == names.index("gas")
        return f"gas - water height {float(x[g, 1].mean() - x[~g, 1].mean()):+.2f}"
    if name == "dam_break":
        return f"front x = {float(np.percentile(x[:, 0], 99)):.2f}"
    if name == "outflow":
        return f"{solver.n_active} of {solver.arrays.n} particles still in"
    return ""


def run_one(name: str, order: str, factor: int) -> dict:
    from mfsim import Simulation
    from mfsim.config import scene_from_dict
    from mfsim.errors import BlowUpError

    data = tomllib.loads((ROOT / "configs" / f"{name}.toml").read_text())
    sim = data["simulation"]
    steps = int(sim.get("steps", 400)) // factor
    sim.update(dt=sim.get("dt", 0.2) * factor, steps=steps, order=order)
    run = Simulation(scene_from_dict(data, name))  # seeded, kernels compiled, guards on
    n = run.arrays.n
    peak, status = 0.0, "stable"
    t0 = time.perf_counter()
    try:
        for _ in run.iter_steps(steps):  # the guards check the particles still in
            peak = max(peak, run.guard.last_kinetic_energy / n)
    except BlowUpError as exc:
        status = f"blew up at step {exc.step}: {str(exc).split(':')[1].split(';')[0].strip()}"
    return {
        "scene": name,
        "order": order,
        "dt": run.arrays.dt,
        "steps": steps,
        "status": status,
        "peak_ke_per_particle": peak,
        "seconds": time.perf_counter() - t0,
        "outcome": outcome(name, run.solver) if status == "stable" else "",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--scenes", nargs="+", default=["three_fluids", "bubbles", "dam_break", "outflow"]
    )
    ap.add_argument("--factors", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    print("| scene | order | dt | steps | guards | peak KE / particle | outcome | s |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.scenes:
        for factor in args.factors:
            for order in ("sequential", "parallel"):
                r = run_one(name, order, factor)
                rows.append(r)
                print(
                    f"| {r['scene']} | {r['order']} | {r['dt']:g} | {r['steps']} | {r['status']} "
                    f"| {r['peak_ke_per_particle']:.3g} | {r['outcome']} | {r['seconds']:.1f} |"
                )
                sys.stdout.flush()
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "command": " ".join(sys.argv)}, indent=2))


if __name__ == "__main__":
    main()
