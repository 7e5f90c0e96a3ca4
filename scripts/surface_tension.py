#!/usr/bin/env python
"""Surface tension of mfsim's DDR solver, measured (docs/surface_tension.md).

Runs, in-process (mfsim.validation.tension):

1. the check of the pressure definition (docs/method.md (M21)) on a settled hydrostatic column,
   2D and 3D: the vertical normal stress against the weight above;
2. Laplace's law: drops of several radii, inside another fluid in a closed box and free in
   empty space, 2D and 3D; the fit Delta p = (d - 1) sigma / R gives sigma and its uncertainty,
   for the parameters of the shipped scenes (configs/*.toml);
3. the same at half the time step (sigma depends on k dt^2 / h);
4. an elliptic drop's mode-2 motion against the inviscid period with that sigma.

    python scripts/surface_tension.py --quick                  # a few minutes on 2 cores
    python scripts/surface_tension.py --json docs/surface_tension.json \\
        --doc docs/surface_tension.md --table                   # the full set, ~20 minutes
    python scripts/surface_tension.py --render docs/surface_tension.json --doc docs/surface_tension.md

``--table`` rewrites mfsim.validation.tension.TABLE (what effective_sigma looks up) with the
fitted sigma of every Laplace series; ``--doc`` the generated block of the page between its
markers; ``--render`` runs nothing and rewrites them from a JSON this script wrote.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from mfsim.validation import tension as T  # noqa: E402

BEGIN, END = "<!-- surface_tension.py results -->", "<!-- /surface_tension.py results -->"
TABLE_BEGIN = "# BEGIN TABLE (scripts/surface_tension.py)"
TABLE_END = "# END TABLE"
TABLE_FILE = ROOT / "mfsim" / "validation" / "tension.py"
K, K_NEAR, RHO0 = 1.0, 2.5, 3.0  # the shipped [ddr] stiffnesses and the water's rest density


def at_rest(d: int) -> float:
    return T._at_rest_spacing(d, RHO0, K, K_NEAR)


def fluid(d: int, kint: float, viscosity: float = 0.3, quadratic: float = 0.1) -> T.Fluid:
    return T.Fluid(
        interface_strength=kint,
        k=K,
        k_near=K_NEAR,
        spacing=at_rest(d),
        dims=d,
        viscosity=viscosity,
        quadratic_viscosity=quadratic,
    )


def plan(quick: bool) -> dict:
    """What to run: (label, dims, surface, k_interface, dt, radii, seeds, times)."""
    if quick:
        short = {"t_avg": 30.0}
        return {
            "columns": [(2, 0.2)],
            "laplace": [
                ("main", 2, "interface", 0.3, 0.2, (4.0, 8.0), (0, 1), short),
                ("main", 2, "free", 0.3, 0.2, (4.0, 8.0), (0, 1), short),
                ("main", 3, "free", 0.3, 0.2, (3.0, 4.0), (0,), short),
            ],
            "oscillation": [(2, "free", 0.3, 8.0, 3.0)],
        }
    full = {}
    lean = {"t_avg": 40.0}
    return {
        "columns": [(2, 0.2), (3, 0.2), (2, 0.1)],
        "laplace": [
            ("main", 2, "interface", 0.3, 0.2, (3.0, 4.0, 6.0, 8.0), (0, 1, 2), full),
            ("main", 2, "free", 0.3, 0.2, (3.0, 4.0, 6.0, 8.0), (0, 1, 2), full),
            ("main", 3, "interface", 0.3, 0.2, (2.5, 3.0, 4.0), (0, 1), lean),
            ("main", 3, "free", 0.3, 0.2, (3.0, 4.0, 6.0), (0, 1), lean),
            ("shipped", 2, "interface", 0.2, 0.2, (4.0, 6.0, 8.0), (0, 1), lean),
            ("shipped", 2, "free", 0.2, 0.2, (4.0, 6.0, 8.0), (0, 1), lean),
            ("shipped", 3, "interface", 0.1, 0.2, (2.5, 3.0), (0, 1), lean),
            ("shipped", 3, "free", 0.1, 0.2, (3.0, 4.0), (0, 1), lean),
            ("shipped", 3, "free", 0.0, 0.2, (3.0, 4.0), (0, 1), lean),
            ("dt", 2, "interface", 0.3, 0.1, (4.0, 8.0), (0, 1), full),
            ("dt", 2, "free", 0.3, 0.1, (4.0, 8.0), (0, 1), full),
        ],
        "oscillation": [
            (2, "free", 0.3, 8.0, 4.0),
            (2, "interface", 0.3, 8.0, 4.0),
            (3, "free", 0.3, 4.0, 4.0),
            (3, "interface", 0.3, 3.0, 3.0),
        ],
    }


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


SECTIONS = ("columns", "laplace", "oscillation")


def run(quick: bool, only=None, sigma_of: dict | None = None) -> dict:
    """Run the plan's sections (``only``: some of :data:`SECTIONS`). ``sigma_of``: the main
    fits' (sigma, uncertainty) by (dims, surface), for an oscillation run without its Laplace
    section."""
    p = plan(quick)
    want = set(only or SECTIONS)
    for key in SECTIONS:
        if key not in want:
            p[key] = []
    out: dict = {"columns": [], "laplace": [], "oscillation": []}
    for d, dt in p["columns"]:
        t0 = time.perf_counter()
        c = T.hydrostatic_column(d, dt)
        out["columns"].append({**c.as_dict(), "seconds": time.perf_counter() - t0})
        log(f"column {d}D dt {dt}: p_yy / weight {c.ratio:.3f} ({c.n} particles)")
    sigma_of = dict(sigma_of or {})
    for label, d, surface, kint, dt, radii, seeds, times in p["laplace"]:
        t0 = time.perf_counter()

        def progress(r, d=d):
            log(
                f"  {d}D {surface} k_int {kint} dt {dt} R {r.radius:g} seed {r.seed}: "
                f"dp {r.dp:.4f} +- {r.dp_err:.4f} (R_eq {r.r_eq:.2f}, {r.n} particles)"
            )

        fit = T.laplace(fluid(d, kint), radii, surface, dt, seeds, progress=progress, **times)
        row = {**fit.as_dict(), "label": label, "seconds": time.perf_counter() - t0}
        row["times"] = {
            "t_damp": times.get("t_damp", T.T_DAMP),
            "t_skip": times.get("t_skip", T.T_SKIP),
            "t_avg": times.get("t_avg", T.T_AVG),
            "t_sample": times.get("t_sample", T.T_SAMPLE),
        }
        row["seeds"] = list(seeds)
        out["laplace"].append(row)
        if label == "main":
            sigma_of[(d, surface)] = (fit.sigma, fit.uncertainty)
        log(
            f"{d}D {surface} k_int {kint} dt {dt}: sigma {fit.sigma:.4f} +- "
            f"{fit.uncertainty:.4f} (chi2/dof {fit.chi2:.2f})"
        )
    for d, surface, kint, radius, periods in p["oscillation"]:
        sig, unc = sigma_of[(d, surface)]
        t0 = time.perf_counter()
        o = T.oscillation(
            fluid(d, kint, viscosity=0.0, quadratic=0.0),
            radius,
            sig,
            unc,
            surface,
            0.2,
            0.15,
            periods,
        )
        out["oscillation"].append(
            {**o.as_dict(), "interface_strength": kint, "seconds": time.perf_counter() - t0}
        )
        log(
            f"oscillation {d}D {surface} R {o.radius:.2f}: period {o.period:.1f} "
            f"(predicted {o.period_pred:.1f}), q_end / q0 {o.q_end / o.q0:.2f}, "
            f"{o.crossings} passes through round"
        )
    for key in SECTIONS:
        if key not in want:
            del out[key]
    out["shipped"] = shipped_scenes()
    return out


def main_fits(res: dict) -> dict:
    """(dims, surface) -> (sigma, uncertainty) of the main Laplace fits in a result."""
    return {
        (r["fluid"]["dims"], r["surface"]): (r["sigma"], r["uncertainty"])
        for r in res.get("laplace", [])
        if r.get("label") == "main"
    }


# ----------------------------------------------------------------------- shipped scenes
def shipped_scenes() -> list[dict]:
    """The [ddr] and fluid values of configs/*.toml (the scenes mfsim ships)."""
    rows = []
    for path in sorted((ROOT / "configs").glob("*.toml")):
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        if "simulation" not in data:  # a sweep file
            continue
        sim, ddr = data["simulation"], data.get("ddr", {})
        if sim.get("solver", "ddr") != "ddr":
            continue
        d = int(sim.get("dimensions", 3))
        h = float(sim.get("kernel_radius", 1.0))
        spacing = {}
        for b in data.get("blocks", []):
            spacing.setdefault(b["fluid"], float(b.get("spacing", 0.5 * h)))
        rows.append(
            {
                "scene": f"configs/{path.name}",
                "dims": d,
                "dt": float(sim.get("dt", 0.2)),
                "h": h,
                "k": float(ddr.get("stiffness", 0.004)),
                "k_near": float(ddr.get("near_stiffness", 0.01)),
                "interface_strength": float(ddr.get("interface_strength", 0.0)),
                "fluids": [
                    {
                        "name": f["name"],
                        "rest_density": float(f.get("rest_density", 10.0)),
                        "tension": float(f.get("tension", 1.0)),
                        "spacing": spacing.get(f["name"]),
                    }
                    for f in data["fluids"]
                ],
            }
        )
    return rows


# ----------------------------------------------------------------------- output
def fmt(x, spec=".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(x, spec)


def pm(x, e, spec=".3f") -> str:
    return f"{fmt(x, spec)} ± {fmt(e, spec)}"


def column_lines(res: dict) -> list[str]:
    lines = [
        "| case | dt | particles | samples | p_yy / weight, mean (range) | pressure / weight "
        "| p_yy / weight without the replay |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in res.get("columns", []):
        w = np.asarray(c["weight"])
        r = np.asarray(c["p_yy"]) / w
        q = np.asarray(c["pressure"]) / w
        f = np.asarray(c["p_yy_formula"]) / w if c.get("p_yy_formula") else None
        lines.append(
            f"| {c['dims']}D column | {c['dt']:g} | {c['n']} | {c['samples']} | "
            f"{r.mean():.3f} ({r.min():.3f} .. {r.max():.3f}) | {q.mean():.3f} | "
            f"{fmt(f.mean(), '.3f') if f is not None else 'n/a'} |"
        )
    return lines


def regime(row: dict) -> str:
    f = row["fluid"]
    return f"{f['dims']}D {row['surface']}, k_int {f['interface_strength']:g}, dt {row['dt']:g}"


def sigma_lines(res: dict) -> list[str]:
    lines = [
        "| regime | radii R / h | seeds | sigma (Laplace fit) | chi² / dof | "
        "fit with an offset: sigma, c | runs' wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in res.get("laplace", []):
        radii = ", ".join(f"{p['R_seeded']:g}" for p in row["points"])
        off = row.get("offset_fit") or {}
        offs = (
            f"{pm(off['sigma'], off['sigma_err'])}, {pm(off['c'], off['c_err'], '.4f')}"
            if off
            else "n/a"
        )
        lines.append(
            f"| {regime(row)} | {radii} | {len(row['seeds'])} | "
            f"**{pm(row['sigma'], row['uncertainty'])}** | {fmt(row['chi2'], '.2f')} | {offs} | "
            f"{row['seconds']:.0f} s |"
        )
    return lines


def point_lines(res: dict) -> list[str]:
    lines = [
        "| regime | R / h (seeded) | R / h (equimolar) | Delta p | sigma_R = Delta p R / (d - 1) "
        "| density inside, outside |",
        "|---|---|---|---|---|---|",
    ]
    for row in res.get("laplace", []):
        for p in row["points"]:
            lines.append(
                f"| {regime(row)} | {p['R_seeded']:g} | {p['R']:.2f} | "
                f"{pm(p['dp'], p['dp_err'], '.4f')} | {pm(p['sigma_R'], p['sigma_R_err'])} | "
                f"{p['density_in']:.2f}, {p['density_out']:.2f} |"
            )
    return lines


def oscillation_lines(res: dict) -> list[str]:
    lines = [
        "| drop | R / h | sigma used | densities in, out | predicted period | fitted period "
        "| damping rate | q / q_0 at a quarter period (inviscid: 0) | q_end / q_0 "
        "| passes through round | spin |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in res.get("oscillation", []):
        quarter = float(np.interp(0.25 * o["period_pred"], o["t"], o["q"])) / o["q0"]
        lines.append(
            f"| {o['dims']}D {o['surface']}, k_int {o['interface_strength']:g} | "
            f"{o['radius']:.2f} | {pm(o['sigma'], o['sigma_err'])} | "
            f"{o['density_in']:.2f}, {o['density_out']:.2f} | "
            f"{pm(o['period_pred'], o['period_pred_err'], '.0f')} | "
            f"{fit_period(o)} | {fmt(o['gamma'], '.3f')} | {quarter:.2f} | "
            f"{o['q_end'] / o['q0']:.2f} | {o['crossings']} | {o['turned']:.0f}° |"
        )
    return lines


def fit_period(o: dict) -> str:
    if o.get("period") is None or not math.isfinite(o["period"]):
        return "none (no oscillation)"
    return pm(o["period"], o["period_err"], ".0f")


def shipped_lines(res: dict) -> list[str]:
    lines = [
        "| scene | d | dt | k, k_near | k_int | fluids (rest density, spacing) | "
        "sigma measured for its k_int (interface; free surface) |",
        "|---|---|---|---|---|---|---|",
    ]
    fits = {}
    for row in res.get("laplace", []):
        if row["dt"] != 0.2:
            continue
        f = row["fluid"]
        fits[(f["dims"], row["surface"], f["interface_strength"])] = row
    for s in res["shipped"]:
        fl = ", ".join(
            f"{f['name']} ({f['rest_density']:g}, {fmt(f['spacing'], '.3g')})" for f in s["fluids"]
        )
        got = []
        for surface in ("interface", "free"):
            if surface == "interface" and len(s["fluids"]) < 2:
                got.append("one fluid")
                continue
            row = fits.get((s["dims"], surface, s["interface_strength"]))
            got.append(pm(row["sigma"], row["uncertainty"]) if row else "not measured")
        lines.append(
            f"| {s['scene']} | {s['dims']} | {s['dt']:g} | {s['k']:g}, {s['k_near']:g} | "
            f"{s['interface_strength']:g} | {fl} | {'; '.join(got)} |"
        )
    return lines


def cpu_name() -> str:
    """The CPU's model name, family and model (from /proc/cpuinfo where there is one), count."""
    info = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            info.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    name = info.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in info and "model" in info:
        name += f" (family {info['cpu family']} model {info['model']})"
    return f"{name}, {os.cpu_count()} CPUs"


def made_by(res: dict) -> list[str]:
    out = []
    for r in res["runs"]:
        out.append(
            f"Made by `{r['command']}` (the tables of: {', '.join(r['sections'])}); the run "
            f"took {r['seconds'] / 60:.0f} minutes on {r['cpu']}, python {r['python']}."
        )
        out.append("")
    return out[:-1]


def write_doc(path: Path, res: dict) -> None:
    block = "\n".join(
        [
            BEGIN,
            *made_by(res),
            "",
            "**The pressure definition against a known answer** (section 2):",
            "",
            *column_lines(res),
            "",
            "**sigma from Laplace's law** (section 3; k = 1, k_near = 2.5, k_tension = 1, both "
            f"fluids rest density {RHO0:g} on their at-rest lattice, spacing "
            f"{at_rest(2):.4f} h in 2D and {at_rest(3):.4f} h in 3D; uncertainties are one "
            "standard error):",
            "",
            *sigma_lines(res),
            "",
            "Per radius (means over the seeds):",
            "",
            *point_lines(res),
            "",
            "**The shipped scenes** and the sigma measured for their [ddr] values (section 4):",
            "",
            *shipped_lines(res),
            "",
            "**An elliptic drop** (section 5; eps = 0.15, no viscosity, dt = 0.2):",
            "",
            *oscillation_lines(res),
            END,
        ]
    )
    old = path.read_text() if path.exists() else ""
    if BEGIN in old and END in old:
        text = old[: old.index(BEGIN)] + block + old[old.index(END) + len(END) :]
    else:
        text = old + ("\n" if old else "") + block + "\n"
    path.write_text(text)


def table_rows(res: dict) -> list[dict]:
    rows = []
    for row in res.get("laplace", []):
        if not math.isfinite(row["sigma"]):
            continue
        f = row["fluid"]
        rows.append(
            {
                "dims": f["dims"],
                "surface": row["surface"],
                "tension": f["tension"],
                "interface_strength": f["interface_strength"],
                "k": f["k"],
                "k_near": f["k_near"],
                "spacing": round(f["spacing"], 6),
                "h": f["h"],
                "dt": row["dt"],
                "rest_density": round(T.Fluid(**f).rho0, 6),
                "sigma": round(row["sigma"], 5),
                "uncertainty": round(row["uncertainty"], 5),
                "chi2": round(row["chi2"], 3),
                "radii": [p["R_seeded"] for p in row["points"]],
                "seeds": len(row["seeds"]),
            }
        )
    return rows


def write_table(res: dict) -> None:
    text = TABLE_FILE.read_text()
    if TABLE_BEGIN not in text or TABLE_END not in text:
        raise SystemExit(f"error: {TABLE_FILE.name}: no {TABLE_BEGIN!r} ... {TABLE_END!r} block")
    # laid out as ruff format lays out a list of dicts too long for one line each
    lines = [TABLE_BEGIN, "TABLE: list[dict] = ["]
    for r in table_rows(res):
        lines.append("    {")
        lines += [f"        {json.dumps(k)}: {json.dumps(v)}," for k, v in r.items()]
        lines.append("    },")
    lines.append("]")
    head = text[: text.index(TABLE_BEGIN)]
    tail = text[text.index(TABLE_END) :]
    TABLE_FILE.write_text(head + "\n".join(lines) + "\n" + tail)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _finite(o):
    """JSON has no NaN: replace them by None, recursively."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a small set of runs (a smoke check)")
    ap.add_argument("--json", type=Path, help="write every number as JSON here")
    ap.add_argument("--doc", type=Path, help="rewrite the generated block of this page")
    ap.add_argument("--table", action="store_true", help="rewrite mfsim.validation.tension.TABLE")
    ap.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        help="run only these sections; with --json naming a file this script wrote, the "
        "others are kept from it",
    )
    ap.add_argument(
        "--render",
        type=Path,
        metavar="JSON",
        help="run nothing: rewrite --doc (and --table) from a JSON this script wrote",
    )
    args = ap.parse_args(argv)
    for p in (args.json, args.doc):
        if p is not None and not p.parent.is_dir():
            print(f"error: {p}: no such directory {p.parent}", file=sys.stderr)
            return 2
    if args.render:
        try:
            res = json.loads(args.render.read_text())
        except (OSError, ValueError) as exc:
            print(f"error: {args.render}: {exc}", file=sys.stderr)
            return 2
    else:
        old = None
        if args.only and args.json and args.json.exists():
            try:
                old = json.loads(args.json.read_text())
            except ValueError as exc:
                print(f"error: {args.json}: {exc}", file=sys.stderr)
                return 2
        t0 = time.perf_counter()
        res = run(args.quick, args.only, main_fits(old) if old else None)
        this = {
            "command": " ".join(["python", "scripts/surface_tension.py", *(argv or sys.argv[1:])]),
            "seconds": time.perf_counter() - t0,
            "cpu": cpu_name(),
            "python": platform.python_version(),
            "sections": list(args.only or SECTIONS),
        }
        if old is not None:  # keep the other sections, and who made them
            runs = []
            for r in old.get("runs", []):
                r["sections"] = [k for k in r["sections"] if k not in this["sections"]]
                if r["sections"]:
                    runs.append(r)
            res = {**old, **res, "runs": runs + [this]}
        else:
            res["runs"] = [this]
        res["quick"] = bool(args.quick)
    print("\n".join(column_lines(res) + [""] + sigma_lines(res) + [""] + oscillation_lines(res)))
    if args.json and not args.render:
        args.json.write_text(json.dumps(_finite(res), indent=1, default=_json_default) + "\n")
    if args.doc:
        write_doc(args.doc, res)
    if args.table:
        write_table(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
