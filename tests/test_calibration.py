"""Stiffness calibration, the stable-dt bisection and ``mfsim calibrate``'s errors."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.errors import InputError
from mfsim.scene.calibrate import spacing_at_rest
from mfsim.validation import calibration as C

S = float(spacing_at_rest(3.0, 1.0, 2, 1.0, 2.5))

#: a tiny 2D column of water, 4 h wide and 9 layers (about 3.8 h) deep: the calibration's own
#: column is this block (about 4 h wide, as deep as the block)
TINY = {
    "simulation": {
        "solver": "ddr",
        "dimensions": 2,
        "dt": 0.2,
        "steps": 50,
        "kernel_radius": 1.0,
        "gravity": [0.0, -0.05],
    },
    "ddr": {"stiffness": 1.0, "near_stiffness": 2.5, "gravity_scaling": "uniform"},
    "domain": {"min": [0.0, 0.0], "max": [8.0, 8.0]},
    "fluids": [
        {"name": "water", "rest_density": 3.0, "viscosity": 0.5, "quadratic_viscosity": 0.1}
    ],
    "blocks": [{"fluid": "water", "min": [0.0, 0.0], "max": [8.0, 9 * S], "spacing": S}],
}


def tiny_sph() -> dict:
    d = copy.deepcopy(TINY)
    d["simulation"]["solver"] = "sph"
    d["simulation"]["kernel_radius"] = 2.0 * S  # spacing h / 2
    d.pop("ddr")
    d["fluids"] = [{"name": "water", "rest_density": 3.0}]
    d["sph"] = {"stiffness": 5.0, "viscosity": 0.3, "particle_mass": "lattice"}
    # 14 layers: at 9 the bottom layer (3 spacings up, the number kernel's reach) sits in the
    # floor's packed zone and hardly follows k
    d["blocks"][0]["max"][1] = 14 * S
    return d


# --------------------------------------------------------------------------- the column
def test_column_is_heaviest_fluid_as_deep_as_deepest_block():
    d = copy.deepcopy(TINY)
    d["fluids"].append({"name": "gas", "rest_density": 1.0})
    # gas on a coarser lattice: fewer particles per volume, so lighter under uniform gravity
    d["blocks"].append({"fluid": "gas", "min": [0.0, 9 * S], "max": [8.0, 6.0], "spacing": 0.6})
    w = C.weight_per_volume(d)
    assert w["water"] == pytest.approx(0.05 / S**2)
    assert w["gas"] == pytest.approx(0.05 / 0.6**2)
    col = C.column_scene(d)
    (blk,) = col["blocks"]
    assert blk["fluid"] == "water" and blk["spacing"] == S
    # as deep as the highest block top (6.0), in whole layers; width a whole number of spacings
    assert blk["max"][1] == pytest.approx(math.floor(6.0 / S) * S)
    assert blk["max"][0] / S == pytest.approx(round(blk["max"][0] / S))
    # rest-density gravity scaling makes the gas lighter still; the paper's effective ratio
    d["ddr"]["gravity_scaling"] = "rest_density"
    w2 = C.weight_per_volume(d)
    assert w2["water"] / w2["gas"] == pytest.approx((0.6 / S) ** 2 * 3.0)


def test_column_needs_gravity_down_and_depth():
    d = copy.deepcopy(TINY)
    d["simulation"]["gravity"] = [0.05, 0.0]
    with pytest.raises(InputError, match="simulation.gravity"):
        C.column_scene(d)
    d = copy.deepcopy(TINY)
    d["blocks"][0]["max"][1] = 2.0
    with pytest.raises(InputError, match="blocks"):
        C.column_scene(d)


def test_with_stiffness_keeps_the_near_ratio():
    d = C.with_stiffness(TINY, 4.0)
    assert d["ddr"]["stiffness"] == 4.0 and d["ddr"]["near_stiffness"] == pytest.approx(10.0)
    assert TINY["ddr"]["stiffness"] == 1.0  # a copy


@pytest.mark.parametrize("d", [2, 3])
def test_number_density_follows_the_volume(d):
    """Inside a lattice it is the lattice value; squeezed uniformly by eps it rises by
    (1 - eps)^-d - 1 within 3 % (the smooth kernel over ~30 / ~65 neighbours), which DDR's own
    kernel sum (about 12 neighbours in 2D) misses by a third."""
    from mfsim.scene.calibrate import lattice_sums

    k = 9 if d == 2 else 7
    ax = S * np.arange(k)
    x = np.stack(np.meshgrid(*([ax] * d), indexing="ij"), axis=-1).reshape(-1, d)
    centre = int(np.argmin(np.linalg.norm(x - x.mean(axis=0), axis=1)))
    radius = C.NUMBER_KERNEL[d] * S
    lat = C.lattice_number_density(S, d)
    assert C.number_density(x, radius)[centre] == pytest.approx(lat, rel=1e-12)
    assert C.number_density(x, radius)[0] < 0.5 * lat  # a corner misses most neighbours
    eps = 0.03
    squeezed = C.number_density(x * (1 - eps), radius)[centre] / lat - 1.0
    want = (1 - eps) ** -d - 1.0
    assert squeezed == pytest.approx(want, rel=0.03)
    if d == 2:
        own = lattice_sums(S * (1 - eps), 1.0, 2)["rho"] / lattice_sums(S, 1.0, 2)["rho"] - 1.0
        assert abs(own - want) > 0.2 * want
    # only the particle's own fluid: a second fluid's neighbours do not count
    lab = (x[:, 0] > x[centre, 0]).astype(np.int64)
    assert C.number_density(x, radius, lab)[centre] < 0.75 * lat


@pytest.mark.parametrize("make", [lambda: copy.deepcopy(TINY), tiny_sph], ids=["ddr", "sph"])
def test_calibration_reaches_its_target(make):
    """The returned stiffness compresses the column by the target within the 10 % the
    calibration promises; measured again from the lattice (not from the settled column the
    calibration ended on), within 15 %: a second settling of the same column stops at another
    point of its last wobble (the settled test allows 2 % of the target), and the secant's
    last step is not re-measured. Stiffer means less compressed."""
    target = 0.05
    data, history = C.calibrate_stiffness(make(), target)
    assert abs(history[-1].compression - target) <= 0.1 * target
    again = C.measure_compression(data, tol=0.02 * target)
    assert abs(again.compression - target) <= 0.15 * target
    stiffer = C.measure_compression(
        C.with_stiffness(data, 2.0 * C.get_stiffness(data)), tol=0.02 * target
    )
    assert stiffer.compression < 0.75 * again.compression
    assert again.layer_particles > 0


def test_calibration_rejects_a_target_out_of_range():
    for bad in (0.0, -0.1, 0.5, 2.0):
        with pytest.raises(InputError, match="--compression"):
            C.calibrate_stiffness(copy.deepcopy(TINY), bad)


# --------------------------------------------------------------------------- bisection
@pytest.mark.parametrize("limit", [0.0137, 0.237, 3.9])
@pytest.mark.parametrize("dt0", [0.01, 0.2, 5.0])
def test_bisection_brackets_a_known_limit_to_5_percent(limit, dt0):
    calls = []

    def stable(dt):
        calls.append(dt)
        return dt <= limit

    out = C.largest_stable_dt(stable, dt0, rel=0.05)
    assert out.lo <= limit < out.hi
    assert out.hi / out.lo <= 1.05
    assert all(ok == (dt <= limit) for dt, ok, _ in out.trials)
    assert len(calls) == len(out.trials) == len(set(calls))
    # factors of 2 to bracket (at most log2 of the distance), then halvings of log(hi/lo)
    assert (
        len(calls) <= abs(math.log2(limit / dt0)) + 2 + math.log2(math.log(2) / math.log(1.05)) + 1
    )


def test_bisection_reads_a_payload_and_reports_no_bracket():
    class R:
        def __init__(self, ok):
            self.stable = ok

    out = C.largest_stable_dt(lambda dt: R(dt < 0.3), 0.1)
    assert out.lo < 0.3 <= out.hi and isinstance(out.trials[0][2], R)
    never = C.largest_stable_dt(lambda dt: False, 0.1, dt_min=0.01)
    assert never.lo is None and never.hi == 0.01  # dt_min itself is the last one tried
    always = C.largest_stable_dt(lambda dt: True, 0.1, dt_max=1.0)
    assert always.hi is None and always.lo == 1.0


def test_run_checked_tells_stable_from_exploding():
    ok = C.run_checked(TINY, 0.2, 4.0)
    assert ok.stable and ok.steps == 20 and ok.seconds > 0.0
    bad = C.run_checked(C.with_stiffness(TINY, 30.0), 0.5, 20.0)
    assert not bad.stable and bad.steps < 40 and bad.why


def _stored(data: dict) -> tuple[float, object]:
    from mfsim.simulation import Simulation

    run = Simulation(copy.deepcopy(data), guards=False, warm_up=False, source="test")
    return C.stored_energy(run.solver), run


def test_stored_energy_is_sph_own_equation_of_state_on_its_own_density():
    e5, run = _stored(C.with_stiffness(tiny_sph(), 5.0))
    e50, _ = _stored(C.with_stiffness(tiny_sph(), 50.0))
    # the free surface and the walls leave the seeded lattice off its rest density: energy
    assert e5 > 0.0
    # the density does not depend on k, so the store of p = k (rho - rho0) is linear in k
    assert e50 == pytest.approx(10.0 * e5, rel=1e-12)
    run.warm_up()
    run.step()  # its first density pass, on the seeded positions
    s = run.solver
    ratio = s.rho / s.rest
    want = np.dot(s.mass, 5.0 * (np.log(ratio) + 1.0 / ratio - 1.0)) / s.mass.sum()
    assert e5 == pytest.approx(want, rel=1e-9)  # round-off of two summation orders


def test_stored_energy_of_ddr_is_its_relaxation_potential():
    e1, run = _stored(TINY)
    e2, _ = _stored(C.with_stiffness(TINY, 2.0))
    assert e1 > 0.0 and e2 == pytest.approx(2.0 * e1, rel=1e-12)
    s = run.solver
    x, n, h = s.x, s.x.shape[0], 1.0
    rho = np.zeros(n)
    for i in range(n):  # eq. (1), the slow way
        r = np.linalg.norm(x - x[i], axis=1)
        q = r[(r < h) & (r > 0.0)] / h
        rho[i] = np.sum((1.0 - q) ** 2)
    assert e1 == pytest.approx(np.mean(h / 8.0 * (rho - 3.0) ** 2), rel=1e-9)


def test_run_checked_counts_the_seeded_store_and_still_catches_blow_ups():
    # at k = 200 the seeded SPH column turns its store into more kinetic energy than the free
    # fall from the lid gives (about 0.9 per unit mass against 0.4) and then settles: stable
    dt = 0.02
    calm = C.with_stiffness(tiny_sph(), 200.0)
    ok = C.run_checked(calm, dt, 2.0)
    assert ok.stable, ok.why
    assert ok.kinetic_peak > 0.4 and ok.kinetic_peak < 0.4 + ok.stored_energy
    # at k = 800 the same step is past the acoustic limit: the energy runs far past the store
    bad = C.run_checked(C.with_stiffness(tiny_sph(), 800.0), dt, 2.0)
    assert not bad.stable and "e_0" in bad.why


# --------------------------------------------------------------------------- the command
def _run(args):
    res = CliRunner().invoke(main, args)
    return res.exit_code, res.output.strip().splitlines()


def _write(tmp_path, data) -> str:
    lines = []

    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return str(v) if isinstance(v, int) else repr(float(v))

    for key in ("simulation", "ddr", "domain"):
        lines.append(f"[{key}]")
        lines += [f"{k} = {val(v)}" for k, v in data[key].items()]
    for key in ("fluids", "blocks"):
        for item in data[key]:
            lines.append(f"[[{key}]]")
            lines += [f"{k} = {val(v)}" for k, v in item.items()]
    p = tmp_path / "scene.toml"
    p.write_text("\n".join(lines) + "\n")
    return str(p)


@pytest.mark.parametrize(
    "extra, key",
    [
        ([], "--compression"),
        (["--compression", "abc"], "--compression"),
        (["--compression", "0"], "--compression"),
        (["--compression", "0.7"], "--compression"),
        (["--compression", "nan"], "--compression"),
        (["--compression", "0.03", "--time", "-1"], "--time"),
    ],
)
def test_command_bad_values(tmp_path, extra, key):
    scene = _write(tmp_path, TINY)
    out = tmp_path / "cal.json"
    code, lines = _run(["calibrate", scene, *extra, "--json", str(out)])
    assert code == 2 and len(lines) == 1 and key in lines[0] and lines[0].startswith("error:")
    assert not out.exists()


def test_command_bad_scene(tmp_path):
    code, lines = _run(["calibrate", str(tmp_path / "missing.toml"), "--compression", "0.03"])
    assert code == 2 and len(lines) == 1 and "missing.toml" in lines[0]
    flat = copy.deepcopy(TINY)
    flat["simulation"]["gravity"] = [0.0, 0.0]
    code, lines = _run(["calibrate", _write(tmp_path, flat), "--compression", "0.03"])
    assert code == 2 and len(lines) == 1 and "simulation.gravity" in lines[0]


def test_command_prints_stiffness(tmp_path):
    code, lines = _run(
        [
            "calibrate",
            _write(tmp_path, TINY),
            "--compression",
            "0.1",
            "--no-dt",
            "-q",
            "--json",
            str(tmp_path / "cal.json"),
        ]
    )
    assert code == 0, lines
    assert len(lines) == 1 and lines[0].startswith("ddr: stiffness ")
    import json

    got = json.loads((tmp_path / "cal.json").read_text())
    assert abs(got["compression"] - 0.1) <= 0.01
    assert got["near_stiffness"] == pytest.approx(2.5 * got["stiffness"])
