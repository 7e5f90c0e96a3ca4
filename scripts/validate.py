#!/usr/bin/env python
"""Validation of mfsim's DDR solver against analytic and experimental references.

Runs the cases of ``configs/validation/`` in-process (mfsim.validation.cases), prints a table
(case, quantity, measured, reference, error, tolerance, pass/fail) and a convergence table, and
writes them as markdown and JSON:

    python scripts/validate.py                       # default size, a few minutes on 2 cores
    python scripts/validate.py --markdown docs/validation.md --json docs/validation.json
    python scripts/validate.py --large               # every case at 1.5x the lengths
    python scripts/validate.py --only dam_break      # one case (names: see CASES)
    python scripts/validate.py --workers 2           # each run one task on a local Dask cluster
    python scripts/validate.py --single              # each case once, as written (quick look)

Cases: 1 hydrostatic stratification (two and three fluids), 2 square -> circle (2D) and cube ->
sphere (3D), 3 dam break against Martin and Moyce (1952), 4 Rayleigh-Taylor early growth,
5 bubble rise (convergence in dt and R / h), 6 a bubble in a freely falling drop (both mass
models). Every case runs in both sweep orders and for three seeds of small lattice offsets
(mfsim.validation.cases.VARIANTS); its rows give the mean, the range and the worst run, and a
row passes only if it passes in every run. The convergence series run once each, as written.
Exit code 0 when every judged row passes, 1 when some fail (a failing row is a result: see
docs/validation.md).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from mfsim.errors import InputError  # noqa: E402
from mfsim.validation import cases as C  # noqa: E402

BEGIN, END = "<!-- validate.py results -->", "<!-- /validate.py results -->"
CASES = ["hydrostatic", "droplet", "dam_break", "rayleigh_taylor", "bubble", "free_fall"]


def case_calls(size: float, only: list[str] | None) -> list[tuple[str, object, tuple, dict]]:
    """Every run of the selected cases as (role, function, args, kwargs), in table order; role
    "result" is a row of the results table, "dam_conv" one of the dam break's convergence."""
    calls = []
    want = set(only or CASES)
    if "hydrostatic" in want:
        calls.append(("result", C.hydrostatic, ("hydrostatic_two",), {"size": size}))
        calls.append(("result", C.hydrostatic, ("hydrostatic_three",), {"size": size}))
    if "droplet" in want:
        calls.append(("result", C.droplet, ("droplet_2d",), {"size": size}))
        calls.append(("result", C.droplet, ("droplet_3d",), {"size": size}))
    if "dam_break" in want:
        calls.append(("result", C.dam_break, (), {"size": size}))
        # RMS of Z - Z_exp at a / h = 5, 10, 20 (dt 0.2) and dt = 0.4, 0.2, 0.1 (a / h = 10)
        for s in (0.5 * size, size, 2.0 * size):
            calls.append(("dam_conv:a / h", C.dam_break, (), {"size": s}))
        for dt in (0.4, 0.2, 0.1):
            calls.append((f"dam_conv:dt:{dt!r}", C.dam_break, (), {"size": size, "dt": dt}))
    if "rayleigh_taylor" in want:
        calls.append(("result", C.rayleigh_taylor, (), {"size": size}))
    if "bubble" in want:
        calls.append(
            (
                "bubble",
                C.bubble_convergence,
                (),
                {
                    "sizes": tuple(size * s for s in (2 / 3, 1.0, 4 / 3, 5 / 3)),
                    "dt_size": size * 2 / 3,
                },
            )
        )
    if "free_fall" in want:  # a fixed scene: no pressure gradient at any size
        calls.append(("result", C.free_fall, (), {}))
    return calls


def expand_variants(calls: list, variants) -> list:
    """Each "result" call once per variant (role "variant:K" for the K-th result); the other
    calls (the convergence series) as they are."""
    out, k = [], 0
    for role, fn, a, kw in calls:
        if role == "result" and variants:
            out += [(f"variant:{k}", C.run_variant, (v, fn, a, kw), {}) for v in variants]
            k += 1
        else:
            out.append((role, fn, a, kw))
    return out


def run_cases(
    size: float,
    only: list[str] | None,
    workers: int | None = None,
    scheduler: str | None = None,
    variants=C.VARIANTS,
) -> tuple[list, list]:
    """Run the cases in this process, or, given workers or a scheduler, each run as one task
    on a Dask cluster (mfsim.sweep.DaskPool, the pool `mfsim sweep` uses). Every result case
    runs once per variant (none: once, as written) and is folded by cases.combine."""
    calls = expand_variants(case_calls(size, only), variants)
    if workers is None and scheduler is None:
        outs = [fn(*a, **kw) for _, fn, a, kw in calls]
    else:
        from mfsim.sweep import DaskPool

        with DaskPool(
            scheduler=scheduler,
            workers=workers,
            tasks=len(calls),
            log=lambda m: print(m, file=sys.stderr),
        ) as pool:
            outs = pool.run_calls(
                [(fn, a, kw) for _, fn, a, kw in calls], progress=True, desc="validation runs"
            )
    results, conv, groups = [], [], {}
    for (role, _, _, _), r in zip(calls, outs):
        if role == "result":
            results.append(r)
        elif role.startswith("variant:"):
            if role not in groups:
                groups[role] = []
                results.append(role)  # its place in the table, filled below
            groups[role].append(r)
        elif role.startswith("dam_conv:"):
            parts = role.split(":")
            if parts[1] == "dt":
                conv.append(_conv_row(r, "dt", float(parts[2])))
            else:
                conv.append(_conv_row(r, "a / h", r.extra.get("a", float("nan"))))
        else:  # the bubble's convergence runs: a result row, and convergence rows
            results.append(r)
            for series, key, label in (("by_size", "R", "R / h"), ("by_dt", "dt", "dt")):
                runs = r.extra[series]
                ref = runs[-1]["Fr"]
                for b in runs:
                    conv.append(
                        {
                            "case": "5 bubble rise",
                            "varied": label,
                            "value": b[key],
                            "particles": b["n"],
                            "dt": b["dt"],
                            "measured": b["Fr"],
                            "quantity": "Fr = U / sqrt(g R)",
                            "error": abs(b["Fr"] - ref) / abs(ref) if ref else float("nan"),
                            "error_vs": "finest run (relative)",
                        }
                    )
    results = [C.combine(groups[r], variants) if isinstance(r, str) else r for r in results]
    return results, conv


def _conv_row(r, label, value) -> dict:
    rms = next((row.measured for row in r.rows if row.quantity.startswith("RMS")), float("nan"))
    return {
        "case": "3 dam break",
        "varied": label,
        "value": value,
        "particles": r.n_particles,
        "dt": r.extra.get("dt", float("nan")),
        "measured": rms,
        "quantity": "RMS Z - Z_exp (a)",
        "error": rms,
        "error_vs": "Martin & Moyce",
    }


def write_markdown(args, results, conv, seconds) -> None:
    tl, cl = table_lines(results), conv_lines(conv)
    cmd = (
        "python scripts/validate.py"
        + (" --single" if getattr(args, "single", False) else "")
        + (f" --workers {args.workers}" if getattr(args, "workers", None) else "")
        + (" --large" if args.large else "")
        + (f" --size {args.size:g}" if not args.large and args.size != 1.0 else "")
    )
    block = "\n".join(
        [
            BEGIN,
            f"Made by `{cmd} --markdown docs/validation.md --json docs/validation.json` "
            f"({run_info(results, seconds, args)}).",
            "",
            "### Results",
            "",
            *tl,
            "",
            "### Convergence",
            "",
            *cl,
            END,
        ]
    )
    old = args.markdown.read_text() if args.markdown.exists() else ""
    if BEGIN in old and END in old:  # keep the hand-written notes around the tables
        text = old[: old.index(BEGIN)] + block + old[old.index(END) + len(END) :]
    else:
        text = "# Validation results\n\n" + block + "\n"
    args.markdown.write_text(text)


def fmt(x, spec=".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "nan"
    return format(x, spec)


def table_lines(results) -> list[str]:
    lines = [
        "| case | quantity | measured | range (runs) | reference | error | tolerance | result "
        "| basis of the tolerance | notes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for res in results:
        for r in res.rows:
            err = (
                "-"
                if r.error is None
                else (f"{r.error:+.1%}" if r.error_kind == "rel" else f"{r.error:+.3g}")
            )
            tol = (
                "-"
                if r.tolerance is None
                else (f"{r.tolerance:.0%}" if r.error_kind == "rel" else f"{r.tolerance:g}")
            )
            ok = "reported" if r.passed is None else ("pass" if r.passed else "FAIL")
            unit = f" {r.unit}" if r.unit else ""
            runs = getattr(r, "runs", 1)
            spread = getattr(r, "spread", None)
            rng = f"{fmt(spread[0])}..{fmt(spread[1])} ({runs})" if spread and runs > 1 else "-"
            worst = getattr(r, "worst", "")
            note = r.note
            if worst and runs > 1:
                note = f"worst: {worst}" + (f"; {note}" if note else "")
            lines.append(
                f"| {r.case} | {r.quantity} | {fmt(r.measured)}{unit} | {rng} | "
                f"{fmt(r.reference)} | {err} | {tol} | {ok} | {getattr(r, 'basis', '')} | "
                f"{note} |"
            )
    return lines


def conv_lines(conv) -> list[str]:
    lines = [
        "| case | varied | value | particles | dt | quantity | measured | error | error against |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in conv:
        lines.append(
            f"| {c['case']} | {c['varied']} | {fmt(c['value'], '.3g')} | {c['particles']} | "
            f"{fmt(c['dt'], '.3g')} | {c['quantity']} | {fmt(c['measured'])} | "
            f"{fmt(c['error'], '.3g')} | {c['error_vs']} |"
        )
    return lines


def run_info(results, seconds: float, args) -> str:
    how = (
        "each case once, as written (DDR in its default parallel order, on the lattice)"
        if getattr(args, "single", False)
        else f"each case in {len(C.VARIANTS)} runs: both orders x seeds 0-2 of a "
        f"{C.SEED_JITTER:g}-spacing lattice offset; the convergence series once each, as written"
    )
    return (
        f"size {args.size:g}{' (--large)' if args.large else ''}; {len(results)} cases, {how}; "
        f"{seconds:.0f} s wall on {cpu_name()}, python {platform.python_version()}"
    )


def cpu_name() -> str:
    """mfsim.cpu.cpu_name with the CPU count and the widest vector extension."""
    from mfsim.cpu import cpu_name as name

    try:
        flags = next(
            (
                ln
                for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("flags")
            ),
            "",
        ).split()
    except OSError:
        flags = []
    simd = "AVX-512" if "avx512f" in flags else ("AVX2" if "avx2" in flags else "")
    return f"{name()}, {os.cpu_count()} CPUs" + (f", {simd}" if simd else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--large", action="store_true", help="every case at 1.5x the lengths")
    ap.add_argument("--size", type=float, default=None, help="length factor (default 1)")
    ap.add_argument("--only", nargs="*", choices=CASES, help="run only these cases")
    ap.add_argument(
        "--single",
        action="store_true",
        help="each case once, as written, instead of in both orders and for three seeds",
    )
    ap.add_argument("--markdown", type=Path, help="write the tables as markdown here")
    ap.add_argument("--json", type=Path, help="write every number as JSON here")
    ap.add_argument(
        "--render",
        type=Path,
        metavar="JSON",
        help="run nothing: rewrite --markdown's tables from a JSON this script wrote",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="run the cases as tasks on a local Dask cluster of N worker processes "
        "(needs mfsim[dask]; see docs/sweeps.md)",
    )
    ap.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the cases as tasks on a running Dask scheduler's workers",
    )
    args = ap.parse_args(argv)
    if args.render:
        return render(args)
    if args.size is None:
        args.size = 1.5 if args.large else 1.0
    t0 = time.perf_counter()
    try:
        results, conv = run_cases(
            args.size, args.only, args.workers, args.scheduler, () if args.single else C.VARIANTS
        )
    except InputError as exc:  # no Dask, a bad cluster size or address
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seconds = time.perf_counter() - t0
    tl, cl = table_lines(results), conv_lines(conv)
    print("\n".join(tl))
    print()
    print("\n".join(cl))
    print(f"\n{run_info(results, seconds, args)}")
    if args.markdown:
        write_markdown(args, results, conv, seconds)
    if args.json:
        payload = {
            "command": " ".join(["python", "scripts/validate.py", *(argv or sys.argv[1:])]),
            "size": args.size,
            "seconds": seconds,
            "cases": [
                {
                    "name": r.name,
                    "n_particles": r.n_particles,
                    "steps": r.steps,
                    "seconds": r.seconds,
                    "rows": [row.as_dict() for row in r.rows],
                    "extra": r.extra,
                }
                for r in results
            ],
            "convergence": conv,
        }
        args.json.write_text(json.dumps(payload, indent=1, default=_json_default) + "\n")
    judged = [row.passed for r in results for row in r.rows if row.passed is not None]
    return 0 if all(judged) else 1


def render(args) -> int:
    """Rewrite the markdown tables from a JSON file (no runs)."""
    from types import SimpleNamespace

    data = json.loads(args.render.read_text())
    results = [
        SimpleNamespace(
            n_particles=c["n_particles"], rows=[SimpleNamespace(**r) for r in c["rows"]]
        )
        for c in data["cases"]
    ]
    for res in results:
        for r in res.rows:
            for k in ("measured", "reference", "error"):
                if getattr(r, k) is None and k == "measured":
                    setattr(r, k, float("nan"))
    args.size = data["size"]
    args.large = data["size"] != 1.0 and "--large" in data.get("command", "")
    args.single = "--single" in data.get("command", "")
    words = data.get("command", "").split()
    args.workers = int(words[words.index("--workers") + 1]) if "--workers" in words else None
    write_markdown(args, results, data["convergence"], data["seconds"])
    return 0


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(type(o))


if __name__ == "__main__":
    sys.exit(main())
