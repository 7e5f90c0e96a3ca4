"""The validation cases: scene, measurement, reference and tolerance.

Every case reads its scene from ``configs/validation/<name>.toml``, may scale it (``size``:
every length of the domain and blocks, not h or the spacings, so a larger size is a finer
resolution of the same shape) or change dt, runs it in-process (:func:`mfsim.validation.sim.
simulate`) and returns :class:`Row` objects: one measured quantity each, with its reference,
error and the tolerance it must meet. Every tolerance (:data:`TOL`) carries its basis: an
experiment's resolution, a convergence estimate, a known limit of the method, or, said as
such, only a regression bound (what the method gives today, with margin); ``docs/validation.md``
explains each.

:func:`run_variants` runs a case once per :class:`~mfsim.validation.sim.Variant` (the sweep
orders and seeds of the lattice offsets) and :func:`combine` folds the results into one
:class:`CaseResult` whose rows give the mean, the range over the runs and which run was worst;
a combined row passes only if the row of every run passes.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mfsim.scene.calibrate import spacing_at_rest
from mfsim.validation import measure as M
from mfsim.validation.sim import SEED_JITTER as SEED_JITTER
from mfsim.validation.sim import Run, Variant, simulate, variant

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs" / "validation"

#: Martin and Moyce (1952), the column of width a = 2.25 in and height 2a (n^2 = 2): the surge
#: front Z = x / a (steps of half an inch, 1 + k / 4.5) against T = t sqrt(2 g / a) (their
#: n t sqrt(g / a), n^2 = 2), as (T, Z) rows.
MARTIN_MOYCE = np.array(
    [
        (0.41, 1.11),
        (0.84, 1.22),
        (1.19, 1.44),
        (1.43, 1.67),
        (1.63, 1.89),
        (1.83, 2.11),
        (1.98, 2.33),
        (2.20, 2.56),
        (2.32, 2.78),
        (2.51, 3.00),
        (2.65, 3.22),
        (2.83, 3.44),
        (2.98, 3.67),
        (3.11, 3.89),
        (3.33, 4.11),
    ]
)


@dataclass(frozen=True)
class Tol:
    """A tolerance and why it is what it is: ``kind`` is "experiment" (the reference's own
    resolution or scatter), "convergence" (an estimate of the discretisation error), "limit" (a
    known limit of the method at these settings) or "regression" (only a bound on what the
    method gives today); ``reason`` says it in a few words."""

    value: float
    kind: str
    reason: str

    @property
    def basis(self) -> str:
        return f"{self.kind}: {self.reason}"


@dataclass
class Row:
    case: str
    quantity: str
    measured: float
    reference: float | None
    error: float | None  #: measured - reference, or a relative error (see ``error_kind``)
    error_kind: str  #: "abs", "rel" or "" (no reference)
    tolerance: float | None  #: |error| <= tolerance passes; None: reported, not judged
    unit: str = ""
    note: str = ""
    passed: bool | None = None
    basis: str = ""  #: why the tolerance is what it is (:class:`Tol`); "" when not judged
    runs: int = 1  #: how many runs (orders x seeds) the row folds together
    spread: tuple[float, float] | None = None  #: (min, max) of ``measured`` over the runs
    worst: str = ""  #: the run with the largest |error| (or the first that failed)

    def __post_init__(self):
        if isinstance(self.tolerance, Tol):
            self.basis = self.basis or self.tolerance.basis
            self.tolerance = self.tolerance.value
        if self.passed is None and self.tolerance is not None and self.error is not None:
            self.passed = bool(np.isfinite(self.error) and abs(self.error) <= self.tolerance)

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class CaseResult:
    name: str
    rows: list[Row]
    n_particles: int
    steps: int
    seconds: float
    extra: dict = field(default_factory=dict)


def load(name: str) -> dict:
    with open(CONFIGS / f"{name}.toml", "rb") as fh:
        return tomllib.load(fh)


def scaled(data: dict, size: float) -> dict:
    """A copy of a scene with every domain and block length multiplied by ``size``."""
    out = copy.deepcopy(data)
    if size == 1.0:
        return out
    out["domain"]["min"] = [size * v for v in out["domain"]["min"]]
    out["domain"]["max"] = [size * v for v in out["domain"]["max"]]
    for b in out["blocks"]:
        for key in ("min", "max", "center"):
            if key in b:
                b[key] = [size * v for v in b[key]]
        if "radius" in b:
            b["radius"] = size * b["radius"]
    return out


def with_dt(data: dict, dt: float | None, t_end: float | None = None) -> dict:
    """Set dt (keeping the simulated time, or making it ``t_end``)."""
    sim = data["simulation"]
    t = t_end if t_end is not None else sim.get("steps", 400) * sim.get("dt", 0.2)
    if dt is not None:
        sim["dt"] = dt
    sim["steps"] = int(round(t / sim["dt"]))
    sim.pop("end_time", None)
    return data


def check_spacings(data: dict) -> list[str]:
    """Blocks whose spacing is not their fluid's at-rest spacing (to 1e-3 h)."""
    sim, ddr = data["simulation"], data["ddr"]
    h, d = sim.get("kernel_radius", 1.0), sim["dimensions"]
    rho = {f["name"]: f["rest_density"] for f in data["fluids"]}
    bad = []
    for i, b in enumerate(data["blocks"]):
        want = spacing_at_rest(rho[b["fluid"]], h, d, ddr["stiffness"], ddr["near_stiffness"])
        if abs(b["spacing"] - want) > 1e-3 * h:
            bad.append(f"blocks[{i}]: spacing {b['spacing']} (at rest: {want:.4f})")
    return bad


def _particle_volume(data: dict, run: Run) -> np.ndarray:
    """Per-fluid volume (area) of one particle: the fluid's at-rest spacing^d."""
    sim, ddr = data["simulation"], data["ddr"]
    d = sim["dimensions"]
    return np.array(
        [
            spacing_at_rest(
                f["rest_density"],
                sim.get("kernel_radius", 1.0),
                d,
                ddr["stiffness"],
                ddr["near_stiffness"],
            )
            ** d
            for f in data["fluids"]
        ]
    )


# ----------------------------------------------------------------------- case 1: hydrostatic
def hydrostatic(
    name: str = "hydrostatic_three",
    size: float = 1.0,
    dt: float | None = None,
    settle_fraction: float = 0.2,
) -> CaseResult:
    """Layer heights against the fluids' volumes; residual RMS speed over the last
    ``settle_fraction`` of the run (spurious currents), against the free-fall speed scale."""
    data = with_dt(scaled(load(name), size), dt)
    run = simulate(data, every=10)
    case = f"1 hydrostatic ({len(data['fluids'])} fluids)"
    if run.failed:
        return _failed(case, run)
    lab = run.labels
    rho0 = np.array([f["rest_density"] for f in data["fluids"]])
    order = [int(i) for i in np.argsort(-rho0, kind="stable")]  # heavy at the bottom
    vol = _particle_volume(data, run)
    lo, hi = run.arrays.domain_min, run.arrays.domain_max
    width = hi[0] - lo[0]
    if run.arrays.d == 3:
        width *= hi[2] - lo[2]
    counts = np.bincount(lab, minlength=len(rho0))
    ref = np.cumsum([counts[f] * vol[f] / width for f in order]) + lo[1]
    last = run.snapshots[-1]
    # average heights over the last settle_fraction of the run (sloshing noise)
    tail = [s for s in run.snapshots if s.step >= (1 - settle_fraction) * last.step]
    hs = np.array([M.interface_heights(s.x, lab, order, lo[1], hi[1]) for s in tail])
    meas = np.nanmean(hs, axis=0)
    names = [data["fluids"][f]["name"] for f in order]
    rows = []
    depth = ref[-1] - lo[1]
    for k in range(len(order)):
        q = (
            f"interface {names[k]}/{names[k + 1]} height"
            if k < len(order) - 1
            else "free surface height"
        )
        rows.append(
            Row(
                case,
                q,
                float(meas[k]),
                float(ref[k]),
                float((meas[k] - ref[k]) / depth),
                "rel",
                TOL["hydro_height"],
                "h",
                f"error relative to the depth {depth:.3g} h; mean over the last 20 %",
            )
        )
    vres = float(np.mean([M.rms_speed(s.v) for s in tail]))
    vscale = math.sqrt(abs(data["simulation"]["gravity"][1]) * depth)
    rows.append(
        Row(
            case,
            "residual RMS speed / sqrt(g H)",
            vres / vscale,
            0.0,
            vres / vscale,
            "abs",
            TOL["hydro_residual"],
            "",
            f"sqrt(g H) = {vscale:.3g} h/time",
        )
    )
    order_ok = all(np.nanmean(hs[:, k]) < np.nanmean(hs[:, k + 1]) for k in range(len(order) - 1))
    return CaseResult(
        case,
        rows,
        run.arrays.n,
        last.step,
        run.seconds,
        {"ordered": bool(order_ok), "heights": meas.tolist(), "reference": ref.tolist()},
    )


# ----------------------------------------------------------------------- case 2: droplet
def droplet(name: str = "droplet_2d", size: float = 1.0, dt: float | None = None) -> CaseResult:
    """Square (cube) to circle (sphere): radius vs the area (volume) preserving radius,
    roundness, time to settle."""
    data = with_dt(scaled(load(name), size), dt)
    d = data["simulation"]["dimensions"]
    run = simulate(data, every=10)
    case = f"2 droplet ({'square to circle' if d == 2 else 'cube to sphere'}, {d}D)"
    if run.failed:
        return _failed(case, run)
    drop = run.labels == 1
    blk = data["blocks"][1]
    # the seeded square (cube): its lattice holds floor(side / s) layers, so its area (volume)
    # is N s^d, a little under side^d; the reference is that area's (volume's) radius
    s = blk["spacing"]
    size_ = (int(np.count_nonzero(drop)) * s**d) ** (1.0 / d)
    side = size_
    r_ref = side / math.sqrt(math.pi) if d == 2 else side * (3.0 / (4.0 * math.pi)) ** (1 / 3)
    times = np.array([s.time for s in run.snapshots])
    rnd = np.array([M.roundness(s.x[drop]) for s in run.snapshots])
    rad = np.array([M.equivalent_radius(s.x[drop]) for s in run.snapshots])
    tail = slice(int(0.8 * len(times)), None)
    r_fin, rnd_fin = float(np.mean(rad[tail])), float(np.mean(rnd[tail]))
    target = rnd[0] + 0.9 * (rnd_fin - rnd[0])
    hit = np.nonzero(rnd >= target)[0]
    t_settle = float(times[hit[0]]) if len(hit) else float("nan")
    rows = [
        Row(
            case,
            "radius (second moment)",
            r_fin,
            r_ref,
            (r_fin - r_ref) / r_ref,
            "rel",
            TOL["drop_radius"],
            "h",
            f"{side:.3g} h {'square' if d == 2 else 'cube'} (a side of 0.3 at "
            f"{side / 0.3:.3g} h per unit)",
        ),
        Row(
            case,
            "roundness (min/max outer radius)",
            rnd_fin,
            1.0,
            rnd_fin - 1.0,
            "abs",
            TOL["drop_round"][d],
            "",
            f"initial {rnd[0]:.2f}",
        ),
        Row(
            case,
            "time to settle (90 % of roundness change)",
            t_settle,
            None,
            None,
            "",
            None,
            "time",
            f"{t_settle / data['simulation']['dt']:.0f} steps",
        ),
    ]
    return CaseResult(
        case,
        rows,
        run.arrays.n,
        run.snapshots[-1].step,
        run.seconds,
        {"t": times.tolist(), "roundness": rnd.tolist(), "radius": rad.tolist()},
    )


# ----------------------------------------------------------------------- case 3: dam break
def dam_break(
    size: float = 1.0, dt: float | None = None, t_star_end: float = 3.5, name: str = "dam_break_2d"
) -> CaseResult:
    """Surge front Z(T) against Martin and Moyce (1952), T = t sqrt(2 g / a)."""
    base = scaled(load(name), size)
    a = base["blocks"][0]["max"][0] - base["blocks"][0]["min"][0]
    g = abs(base["simulation"]["gravity"][1])
    t_end = t_star_end / math.sqrt(2.0 * g / a)
    data = with_dt(base, dt, t_end)
    step_dt = data["simulation"]["dt"]
    run = simulate(data, every=max(1, int(round(0.5 / step_dt))))
    case = "3 dam break (Martin & Moyce)"
    if run.failed:
        return _failed(case, run)
    s = data["blocks"][0]["spacing"]
    T = np.array([sn.time for sn in run.snapshots]) * math.sqrt(2.0 * g / a)
    Z = np.array([(M.front_position(sn.x, band=2.0) + 0.5 * s) / a for sn in run.snapshots])
    zi = np.interp(MARTIN_MOYCE[:, 0], T, Z)
    err = zi - MARTIN_MOYCE[:, 1]
    rms = float(np.sqrt(np.mean(err**2)))
    rel = float(np.max(np.abs(err) / MARTIN_MOYCE[:, 1]))
    # the same run read with the other convention, T' = t sqrt(g / a), for the record
    zi_alt = np.interp(MARTIN_MOYCE[:, 0], T / math.sqrt(2.0), Z)
    rms_alt = float(np.sqrt(np.mean((zi_alt - MARTIN_MOYCE[:, 1]) ** 2)))
    rows = [
        Row(
            case,
            "front Z at T = 3.33",
            float(zi[-1]),
            4.11,
            float(err[-1]),
            "abs",
            TOL["dam_last"],
            "a",
            f"a = {a:g} h",
        ),
        Row(
            case,
            "RMS of Z - Z_exp over 15 points",
            rms,
            0.0,
            rms,
            "abs",
            TOL["dam_rms"],
            "a",
            f"mean error {np.mean(err):+.3f}; max |dZ|/Z {rel:.1%}; read with T = t sqrt(g/a) "
            f"instead the RMS would be {rms_alt:.2f}",
        ),
    ]
    return CaseResult(
        case,
        rows,
        run.arrays.n,
        run.snapshots[-1].step,
        run.seconds,
        {
            "T": T.tolist(),
            "Z": Z.tolist(),
            "Z_at_reference": zi.tolist(),
            "error": err.tolist(),
            "rms_alt_convention": rms_alt,
            "a": a,
            "dt": step_dt,
        },
    )


# ----------------------------------------------------------------------- case 4: RT
def perturb_interface(arrays, data: dict, y0: float, amp: float, wavelength: float) -> None:
    """Re-seed a flat light/heavy interface at y0 as y0 - amp cos(2 pi x / wavelength), each
    fluid on its own at-rest lattice: both blocks' lattices are extended over the whole box and
    each keeps only its side of the curve. ``arrays`` (SceneArrays) is edited in place."""
    from mfsim.scene.seeding import _lattice_box

    lo, hi = arrays.domain_min, arrays.domain_max
    xs, ls = [], []
    for label, b in enumerate(data["blocks"]):
        fl = [f["name"] for f in data["fluids"]].index(b["fluid"])
        pts = _lattice_box(list(lo), list(hi), b["spacing"])
        # keep the block's own lattice phase along y: shift so a layer sits where it did
        yb = _lattice_box(b["min"], b["max"], b["spacing"])[:, 1].min()
        pts[:, 1] += (yb - pts[:, 1].min()) % b["spacing"] - b["spacing"] * 0.0
        pts = pts[(pts[:, 1] > lo[1]) & (pts[:, 1] < hi[1])]
        curve = y0 - amp * np.cos(2.0 * np.pi * (pts[:, 0] - lo[0]) / wavelength)
        heavy_side = b["min"][1] >= y0 - 1e-9
        keep = pts[:, 1] >= curve if heavy_side else pts[:, 1] < curve
        xs.append(pts[keep])
        ls.append(np.full(int(keep.sum()), fl, dtype=np.int32))
    arrays.positions = np.ascontiguousarray(np.concatenate(xs))
    arrays.velocities = np.zeros_like(arrays.positions)
    arrays.labels = np.ascontiguousarray(np.concatenate(ls))


def atwood_g(data: dict, heavy: int, light: int) -> float:
    """A g = (n_h g_h - n_l g_l) / (n_h + n_l): number densities from the at-rest spacings,
    each fluid's gravity the solver's (:func:`mfsim.scene.build.fluid_gravity`: scaled by rest
    density when the scene says so; mfsim.scene.calibrate)."""
    from mfsim.config import scene_from_dict
    from mfsim.scene.build import fluid_gravity

    sim, ddr = data["simulation"], data["ddr"]
    d, h = sim["dimensions"], sim.get("kernel_radius", 1.0)
    rho0 = np.array([f["rest_density"] for f in data["fluids"]])
    n = np.array(
        [spacing_at_rest(r, h, d, ddr["stiffness"], ddr["near_stiffness"]) ** -d for r in rho0]
    )
    gl = np.abs(fluid_gravity(scene_from_dict(data))[:, 1])
    return float((n[heavy] * gl[heavy] - n[light] * gl[light]) / (n[heavy] + n[light]))


def rayleigh_taylor(
    size: float = 1.0, dt: float | None = None, amp: float = 0.6, name: str = "rayleigh_taylor_2d"
) -> CaseResult:
    data = with_dt(scaled(load(name), size), dt)
    width = data["domain"]["max"][0] - data["domain"]["min"][0]
    lam = 2.0 * width  # the box's fundamental mode cos(pi x / W), allowed by free-slip walls
    y0 = data["blocks"][1]["min"][1]
    names = [f["name"] for f in data["fluids"]]
    heavy, light = names.index("heavy"), names.index("light")
    ag = atwood_g(data, heavy, light)
    k = 2.0 * math.pi / lam
    sigma_ref = math.sqrt(ag * k)

    run = simulate(
        data,
        every=max(1, int(round(1.0 / data["simulation"]["dt"]))),
        edit=lambda arr: perturb_interface(arr, data, y0, amp, lam),
    )
    case = "4 Rayleigh-Taylor (2D)"
    t = np.array([s.time for s in run.snapshots])
    hv = run.labels == heavy
    A = np.array(
        [M.mode_amplitude(s.x, hv, lam, data["domain"]["min"][0], width) for s in run.snapshots]
    )
    rate, used = M.growth_rate(t, A, 1.5 * amp, 0.1 * lam)
    # the late, nonlinear stage can trip the guards; the linear window may still be complete
    window_done = bool(np.any(A > 0.1 * lam))
    if run.failed and not (window_done and used >= 4):
        return _failed(case, run)
    rows = [
        Row(
            case,
            "early growth rate sigma",
            rate,
            sigma_ref,
            (rate - sigma_ref) / sigma_ref,
            "rel",
            TOL["rt_rate"],
            "1/time",
            f"sqrt(A k g), A g = {ag:.4g}, lambda = {lam:g} h; fit over {used} samples with "
            f"amplitude {1.5 * amp:g}..{0.1 * lam:.3g} h",
        ),
    ]
    if run.failed:
        last = run.snapshots[-1].step
        rows.append(
            Row(
                case,
                "steps run (a guard stopped it after the fit window)",
                last,
                float(run.arrays.n_steps),
                None,
                "",
                None,
                "steps",
                f"blew up: {run.failed}",
            )
        )
    return CaseResult(
        case,
        rows,
        run.arrays.n,
        run.snapshots[-1].step,
        run.seconds,
        {"t": t.tolist(), "amplitude": A.tolist(), "sigma_ref": sigma_ref},
    )


# ----------------------------------------------------------------------- case 5: bubble
def bubble_velocity(run: Run, gas: int, r: float, y_start: float) -> tuple[float, np.ndarray]:
    """Mean rise speed of the bubble's centroid while it climbs from y_start + R to
    y_start + 4 R (after it has accelerated, before it meets the surface)."""
    t = np.array([s.time for s in run.snapshots])
    yc = np.array([s.x[run.labels == gas, 1].mean() for s in run.snapshots])
    a, b = y_start + 1.0 * r, y_start + 4.0 * r
    ia = np.nonzero(yc >= a)[0]
    ib = np.nonzero(yc >= b)[0]
    if len(ia) == 0 or len(ib) == 0 or ib[0] <= ia[0]:
        return float("nan"), yc
    i0, i1 = ia[0], ib[0]
    return float((yc[i1] - yc[i0]) / (t[i1] - t[i0])), yc


def bubble_rise(size: float = 1.0, dt: float | None = None, name: str = "bubble_rise_2d") -> dict:
    data = scaled(load(name), size)
    # the window is 3 R long and the bubble rises at about Fr sqrt(g R): the time it needs
    # grows as sqrt(R), so a larger bubble runs longer (a smaller one as written)
    sim = data["simulation"]
    t_end = sim["steps"] * sim["dt"] * math.sqrt(max(size, 1.0))
    data = with_dt(data, dt, t_end)
    gas = [f["name"] for f in data["fluids"]].index("gas")
    blk = data["blocks"][1]
    r = blk["radius"]
    g = abs(data["simulation"]["gravity"][1])
    run = simulate(data, every=max(1, int(round(1.0 / data["simulation"]["dt"]))))
    u, yc = (float("nan"), None) if run.failed else bubble_velocity(run, gas, r, blk["center"][1])
    return {
        "R": r,
        "dt": data["simulation"]["dt"],
        "n": run.arrays.n,
        "U": u,
        "Fr": u / math.sqrt(g * r) if np.isfinite(u) else float("nan"),
        "seconds": run.seconds,
        "failed": run.failed,
    }


def bubble_convergence(
    sizes=(2 / 3, 1.0, 4 / 3, 5 / 3), dts=(0.2, 0.1, 0.05), dt_size: float = 2 / 3
) -> CaseResult:
    """Froude number U / sqrt(g R) at four resolutions R / h (dt 0.2) and three dt (at size
    ``dt_size``, R = 2 h by default, to keep the run short).
    Reference: the finest run of each series; passes when the change between successive
    refinements shrinks and the last change is within the tolerance."""
    case = "5 bubble rise (2D)"
    by_size = [bubble_rise(size=s) for s in sizes]
    by_dt = [bubble_rise(size=dt_size, dt=d) for d in dts]
    rows = []
    for label, series, key in (("R / h", by_size, "R"), ("dt", by_dt, "dt")):
        fr = np.array([x["Fr"] for x in series])
        ref = fr[-1]
        diffs = np.abs(np.diff(fr))
        rel = float(diffs[-1] / abs(ref)) if np.isfinite(ref) and ref != 0 else float("nan")
        shrinking = bool(np.all(np.isfinite(diffs)) and diffs[-1] <= diffs[0])
        rows.append(
            Row(
                case,
                f"Fr = U / sqrt(g R), finest {label} = {series[-1][key]:.3g}",
                float(fr[-1]),
                None,
                None,
                "",
                None,
                "",
                "series: " + ", ".join(f"{label} {x[key]:.3g}: {x['Fr']:.3f}" for x in series),
            )
        )
        rows.append(
            Row(
                case,
                f"last change of Fr refining {label} (relative)",
                rel,
                0.0,
                rel,
                "rel",
                TOL["bubble_change"],
                "",
                f"changes {', '.join(f'{v:.3f}' for v in diffs)}; "
                f"{'shrinking' if shrinking else 'NOT shrinking'}",
            )
        )
    n = sum(x["n"] for x in by_size + by_dt)
    secs = sum(x["seconds"] for x in by_size + by_dt)
    return CaseResult(case, rows, n, 0, secs, {"by_size": by_size, "by_dt": by_dt})


# ----------------------------------------------------------------------- case 6: free fall
def mass_model_variant(data: dict) -> dict:
    """The same scene in the mass model (``particle_mass = "density"``): the same lattices
    and kernel-sum rest densities, gravity uniform, and each fluid's ``density`` the weight
    per volume the paper's model gives it, n_L rho0_L / rho0_ref with n_L = 1 / s_L^d (its
    first block's spacing; mfsim.validation.units), so both runs mean the same density ratio."""
    from mfsim.config import scene_from_dict
    from mfsim.scene.build import gravity_factors

    out = copy.deepcopy(data)
    ddr = out.setdefault("ddr", {})
    d = out["simulation"]["dimensions"]
    h = out["simulation"].get("kernel_radius", 1.0)
    factors = gravity_factors(scene_from_dict(data, "free-fall scene"))
    spacing: dict = {}
    for b in out["blocks"]:
        spacing.setdefault(b["fluid"], b.get("spacing", 0.5 * h))
    for f, scale in zip(out["fluids"], factors):
        f["density"] = float(scale) / spacing.get(f["name"], 0.5 * h) ** d
    ddr.pop("gravity_scaling", None)
    ddr.pop("reference_density", None)
    ddr["particle_mass"] = "density"
    return out


def bubble_offset(run: Run, bubble: int, drop: int) -> np.ndarray:
    """(snapshots, d): the bubble's centroid relative to the drop's, less its initial value."""
    c = np.array(
        [
            s.x[run.labels == bubble].mean(axis=0) - s.x[run.labels == drop].mean(axis=0)
            for s in run.snapshots
        ]
    )
    return c - c[0]


def free_fall(
    name: str = "free_fall_2d", dt: float | None = None, reference: bool = True
) -> CaseResult:
    """A light bubble at the centre of a freely falling drop, far from every wall: no pressure
    gradient, so no buoyancy. The bubble's offset from the drop's centre after the run, in the
    paper's model (reported: rest-density gravity pulls the light fluid less, so the bubble
    drifts towards the top of the drop) and in the mass model (judged). ``reference``: also
    the paper's model without gravity (reported), the offset the drop's own motion gives."""
    data = with_dt(load(name), dt)
    names = [f["name"] for f in data["fluids"]]
    drop, gas = names.index("water"), names.index("gas")
    case = "6 bubble in a falling drop (2D)"
    models = [
        ("paper (unit mass, rest-density gravity)", data, None),
        ("mass model (particle_mass = density)", mass_model_variant(data), TOL["fall_offset"]),
    ]
    if reference:
        still = copy.deepcopy(data)
        still["simulation"]["gravity"] = [0.0] * data["simulation"]["dimensions"]
        models.append(("paper, no gravity (reference)", still, None))
    rows, n, secs, extra = [], 0, 0.0, {}
    dens = [f["density"] for f in models[1][1]["fluids"]]
    for label, scene, tol in models:
        run = simulate(scene, every=10)
        n, secs = n + run.arrays.n, secs + run.seconds
        if run.failed:
            rows.append(
                Row(
                    case,
                    f"bubble offset, {label}",
                    float("nan"),
                    0.0,
                    float("nan"),
                    "abs",
                    tol if tol is not None else 0.0,
                    "h",
                    f"blew up: {run.failed}",
                )
            )
            continue
        off = bubble_offset(run, gas, drop)
        fin = float(np.linalg.norm(off[-1]))
        fall = float(run.snapshots[0].x[:, 1].mean() - run.snapshots[-1].x[:, 1].mean())
        rows.append(
            Row(
                case,
                f"bubble offset after {run.snapshots[-1].step} steps, {label}",
                fin,
                0.0,
                fin,
                "abs",
                tol,
                "h",
                f"along gravity {-off[-1][1]:+.2f} h (negative: upwards); the drop fell "
                f"{fall:.0f} h"
                + (f"; densities {dens[0]:.3g} : {dens[1]:.3g}" if tol is not None else ""),
            )
        )
        extra[label] = {"t": [s.time for s in run.snapshots], "offset": off.tolist()}
    return CaseResult(case, rows, n, int(data["simulation"]["steps"]), secs, extra)


def _failed(case: str, run: Run) -> CaseResult:
    return CaseResult(
        case,
        [
            Row(
                case,
                "run",
                float("nan"),
                None,
                float("nan"),
                "abs",
                0.0,
                note=f"blew up: {run.failed}",
            )
        ],
        run.arrays.n,
        0,
        run.seconds,
    )


#: tolerances, each with its basis (docs/validation.md says more)
TOL = {
    "hydro_height": Tol(
        0.2,
        "limit",
        "DDR at k = 1 compresses under a column's own weight by about 16 % of its depth",
    ),
    "hydro_residual": Tol(
        0.05, "regression", "a settled fluid is at rest; today's runs give under 1 %"
    ),
    "drop_radius": Tol(
        0.05,
        "limit",
        "a square's second-moment radius is 2.3 % over its disc's; the drop's own Laplace "
        "pressure compresses it by about as much",
    ),
    "drop_round": {
        2: Tol(0.15, "limit", "one spacing over R (0.13): a lattice disc reads no rounder"),
        3: Tol(0.25, "limit", "one spacing over R (0.23): a lattice sphere reads no rounder"),
    },
    "dam_last": Tol(
        0.5,
        "experiment",
        "the experiment's fronts are read in steps of 0.22 a; twice that plus the 0.05-0.1 a "
        "by which a / h = 10 differs from 20",
    ),
    "dam_rms": Tol(
        0.3,
        "convergence",
        "the RMS falls 0.39 -> 0.18 -> 0.13 a for a / h = 5, 10, 20; the experiment's 0.22 a "
        "reading step adds about 0.1 a",
    ),
    "rt_rate": Tol(
        0.5,
        "regression",
        "sqrt(A k g) leaves out viscosity and tension, which the scene has; not a physical bound",
    ),
    "bubble_change": Tol(
        0.05, "convergence", "a series is called converged when its last refinement moves it < 5 %"
    ),
    "fall_offset": Tol(
        0.2,
        "experiment",
        "the same drop without gravity drifts 0.02-0.15 h over the six runs (the run's own "
        "scatter); the bound is above that",
    ),
}

#: the runs :func:`run_variants` makes of a case by default: both sweep orders, three seeds
VARIANTS = tuple(Variant(order=o, seed=s) for o in ("parallel", "sequential") for s in (0, 1, 2))


def run_variant(v: Variant | None, fn, args: tuple = (), kwargs: dict | None = None):
    """``fn(*args, **kwargs)`` with every run inside it made as the variant ``v`` (a
    module-level function, so a Dask worker can run it)."""
    with variant(v):
        return fn(*args, **(kwargs or {}))


def run_variants(fn, args: tuple = (), kwargs: dict | None = None, variants=VARIANTS):
    """A case run once per variant, folded by :func:`combine`."""
    return combine([run_variant(v, fn, args, kwargs) for v in variants], variants)


def combine(results: list[CaseResult], variants) -> CaseResult:
    """One :class:`CaseResult` from the same case run as each of ``variants``: each row of the
    first run (matched in the others by its quantity, else by its position) becomes the mean
    of the runs' measurements and errors, with their range and the worst run; it passes only
    if every run's row passes. A run that blew up (or lacks the row) fails the row."""
    labels = [v.label if v is not None else "as written" for v in variants]
    first = results[0]
    rows = []
    for i, tmpl in enumerate(first.rows):
        got, missing = [], []
        for res, lab in zip(results, labels):
            match = [r for r in res.rows if r.quantity == tmpl.quantity]
            if not match and len(res.rows) == len(first.rows) and res.rows[i].case == tmpl.case:
                match = [res.rows[i]] if res.rows[i].quantity != "run" else []
            (got.append((match[0], lab)) if match else missing.append(lab))
        meas = np.array([r.measured for r, _ in got], dtype=float)
        errs = [r.error for r, _ in got]
        has_err = all(e is not None for e in errs) and errs
        # the mean over the runs that gave a number (a run that gave none fails the row)
        mean_err = float(np.nanmean(np.array(errs, dtype=float))) if has_err else None
        worst = ""
        if missing:
            worst = f"{missing[0]}: no result"
        elif has_err:
            e = np.abs(np.array(errs, dtype=float))
            worst = got[int(np.argmax(np.where(np.isfinite(e), e, np.inf)))][1]
        passed = None
        if tmpl.tolerance is not None:
            passed = not missing and all(bool(r.passed) for r, _ in got)
            failed = [lab for r, lab in got if not r.passed]
            if failed:
                worst = failed[0]
        note = tmpl.note
        gone = [r.note for res in results for r in res.rows if r.note.startswith("blew up")]
        if missing and gone:
            note = f"{note}; {missing[0]} {gone[0]}" if note else f"{missing[0]} {gone[0]}"
        rows.append(
            Row(
                tmpl.case,
                tmpl.quantity,
                float(np.nanmean(meas)) if len(meas) else float("nan"),
                tmpl.reference,
                mean_err,
                tmpl.error_kind,
                tmpl.tolerance,
                tmpl.unit,
                note,
                passed,
                basis=tmpl.basis,
                runs=len(results),
                spread=(float(np.nanmin(meas)), float(np.nanmax(meas))) if len(meas) else None,
                worst=worst,
            )
        )
    extra = dict(first.extra, variants=labels)  # the first run's series, for the record
    return CaseResult(
        first.name,
        rows,
        first.n_particles,
        first.steps,
        float(sum(r.seconds for r in results)),
        extra,
    )
