"""The mass model, ``[ddr] particle_mass = "density"`` (docs/method.md (M20)).

* two particles, worked by hand: an interface impulse, a viscosity impulse and a relaxation
  displacement are split m_j / (m_i + m_j) to i and m_i / (m_i + m_j) to j;
* with all masses equal the mass-split kernels give the unit-mass kernels' results bit for
  bit, and a scene in the mass model gives frames bit-identical to ``particle_mass = "unit"``
  with uniform gravity; the 3D mass kernels equal the generic ones bit for bit;
* with unequal masses, no walls and no gravity, momentum sum_i m_i v_i is conserved to
  round-off, in both orders, in 2D and 3D (and the unit model's pair splits do not conserve it);
* masses follow the particles through re-sorts, outflow and a resumed run (bit-identical);
* a light bubble at the centre of a freely falling drop stays there in the mass model;
* files record the mass densities; bad keys are one-line errors or warnings.
"""

from __future__ import annotations

import copy

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

import mfsim.solvers.ddr as ddr_module
from mfsim.cli import main
from mfsim.config import scene_from_dict
from mfsim.driver import resume_run, run_scene
from mfsim.scene import build_arrays
from mfsim.scene.masses import mass_hints
from mfsim.solvers import ddr_kernels as K
from mfsim.solvers import ddr_kernels_3d as K3
from mfsim.solvers import make_solver
from mfsim.solvers.neighbours import NeighbourList, SortedNeighbourList
from mfsim.validation import cases as C

KERNELS = [K, K3]


# ----------------------------------------------------------------------- two particles by hand
def _pair(d, r=0.5):
    x = np.zeros((2, d))
    x[1, 0] = r  # n_ij = +x
    nb = NeighbourList(1.0, 0.1)
    nb.build(x)
    return x, nb


@pytest.mark.parametrize("P", KERNELS, ids=["generic", "3d"])
def test_interface_impulse_split_by_mass(P):
    d = 3 if P is K3 else 2
    x, nb = _pair(d)
    v = np.zeros((2, d))
    labels = np.array([0, 1], dtype=np.int32)
    mass = np.array([1.0, 3.0])
    kint = np.array([[0.0, 0.4], [0.4, 0.0]])
    P.interface_impulses_mass(
        x, v, labels, mass, kint, 1.0, 0.2, nb.offsets, nb.indices, nb.upper, 0, 2
    )
    # unlike fluids repel: I = k s (1 - q) dt n_ij = 0.4 (-1) 0.5 0.2 (+x) = -0.04 x
    imp = -0.04
    assert v[0, 0] == pytest.approx(imp * 3.0 / 4.0, rel=1e-14)  # the lighter i moves more
    assert v[1, 0] == pytest.approx(-imp * 1.0 / 4.0, rel=1e-14)
    assert np.all(v[:, 1:] == 0.0)
    assert mass @ v[:, 0] == pytest.approx(0.0, abs=1e-17)


@pytest.mark.parametrize("P", KERNELS, ids=["generic", "3d"])
def test_viscosity_impulse_split_by_mass(P):
    d = 3 if P is K3 else 2
    x, nb = _pair(d)
    v = np.zeros((2, d))
    v[0, 0], v[1, 0] = 0.2, -0.1  # approaching: u = (v_i - v_j) . n_ij = 0.3
    labels = np.array([0, 1], dtype=np.int32)
    mass = np.array([2.0, 0.5])
    alpha, beta = np.array([0.5, 0.3]), np.array([0.2, 0.0])
    P.viscosity_impulses_mass(
        x, v, labels, mass, alpha, beta, 1.0, 0.2, nb.offsets, nb.indices, nb.upper, 0, 2
    )
    u, sa, sb = 0.3, 0.4, 0.1
    imp = (sa * u + sb * u * u) * 0.5 * 0.2  # (1 - q) = 0.5, dt = 0.2
    assert v[0, 0] == pytest.approx(0.2 - imp * 0.5 / 2.5, rel=1e-14)
    assert v[1, 0] == pytest.approx(-0.1 + imp * 2.0 / 2.5, rel=1e-14)  # the lighter j
    assert mass @ v[:, 0] == pytest.approx(2.0 * 0.2 - 0.5 * 0.1, rel=1e-14)


@pytest.mark.parametrize("P", KERNELS, ids=["generic", "3d"])
def test_relaxation_displacement_split_by_mass(P):
    d = 3 if P is K3 else 2
    x, nb = _pair(d)
    x0 = x.copy()
    labels = np.array([0, 1], dtype=np.int32)
    mass = np.array([1.0, 4.0])
    rho0, kt = np.array([2.0, 1.0]), np.array([1.0, 0.5])
    k, kn, dt = 0.3, 0.6, 0.2
    P.relax_multi_mass(x, labels, mass, rho0, kt, k, kn, 1.0, dt, nb.offsets, nb.indices, 0, 2)
    # Gauss-Seidel by hand: i = 0 first, then j = 1 sees the moved pair
    xi, xj = 0.0, 0.5
    for a, b, li in ((0, 1, 0), (1, 0, 1)):
        pos = [xi, xj]
        r = abs(pos[b] - pos[a])
        w = 1.0 - r
        rho, near = w * w, w**3
        p = kt[li] * k * (rho - w * w * rho0[labels[b]] / rho)
        pn = kt[li] * kn * near
        dd = dt * dt * (p * w + pn * w * w) * np.sign(pos[b] - pos[a])
        ma, mb = mass[a], mass[b]
        pos[b] += dd * ma / (ma + mb)
        pos[a] -= dd * mb / (ma + mb)
        xi, xj = pos
    assert x[0, 0] == pytest.approx(xi, rel=1e-13) and x[1, 0] == pytest.approx(xj, rel=1e-13)
    assert abs(x[0, 0] - x0[0, 0]) > 3.0 * abs(x[1, 0] - x0[1, 0])  # the lighter i moved more
    assert mass @ x[:, 0] == pytest.approx(mass @ x0[:, 0], abs=1e-15)


# ----------------------------------------------------------------------- kernels: equal masses
def _cloud(seed, d, n=500, sort=False, extent=4.0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, extent, size=(n, d))
    x[:30] = x[30:60] + rng.normal(0.0, 0.05, (30, d))
    x[5] = x[6]  # a coincident pair
    v = rng.normal(0.0, 0.3, size=(n, d))
    labels = rng.integers(0, 3, n).astype(np.int32)
    nb = (SortedNeighbourList if sort else NeighbourList)(1.0, 0.3)
    if sort:
        perm = nb.refresh(x)
        v, labels = v[perm].copy(), labels[perm].copy()
    else:
        nb.build(x)
    return x, v, labels, nb


F = dict(
    rho0=np.array([4.0, 2.5, 1.0]),
    kt=np.array([1.0, 0.7, 1.3]),
    kint=np.array([[0.3, 0.2, 0.1], [0.2, 0.5, 0.4], [0.1, 0.4, 0.2]]),
    alpha=np.array([0.2, 0.4, 0.1]),
    beta=np.array([0.1, 0.3, 0.0]),
)


def _impulses(P, labels, mass, h):
    """(unit kernel, its args), (mass kernel, its args) before the lists."""
    return [
        (
            (P.interface_impulses, (labels, F["kint"], h, 0.05)),
            (P.interface_impulses_mass, (labels, mass, F["kint"], h, 0.05)),
        ),
        (
            (P.viscosity_impulses, (labels, F["alpha"], F["beta"], h, 0.05)),
            (P.viscosity_impulses_mass, (labels, mass, F["alpha"], F["beta"], h, 0.05)),
        ),
    ]


@pytest.mark.parametrize("d,P", [(2, K), (3, K), (3, K3)], ids=["2d", "3d-generic", "3d"])
@pytest.mark.parametrize("h", [1.0, 0.7])
def test_equal_masses_give_the_unit_kernels_bit_for_bit(d, P, h):
    x, v, labels, nb = _cloud(d + int(10 * h), d)
    mass = np.full(len(x), 2.7)  # any equal value: each share is exactly 1/2
    lists = (nb.offsets, nb.indices, nb.upper, 0, len(x))
    for (fu, au), (fm, am) in _impulses(P, labels, mass, h):
        a, b = v.copy(), v.copy()
        fu(x, a, *au, *lists)
        fm(x, b, *am, *lists)
        assert np.abs(a - v).max() > 1e-3, fm.__name__  # the pass did something
        np.testing.assert_array_equal(a, b, err_msg=fm.__name__)
    a, b = x.copy(), x.copy()
    P.relax_multi(
        a, labels, F["rho0"], F["kt"], 0.3, 0.6, h, 0.2, nb.offsets, nb.indices, 0, len(x)
    )
    P.relax_multi_mass(
        b, labels, mass, F["rho0"], F["kt"], 0.3, 0.6, h, 0.2, nb.offsets, nb.indices, 0, len(x)
    )
    assert np.abs(a - x).max() > 1e-3
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("d,P", [(2, K), (3, K3)], ids=["2d", "3d"])
def test_equal_masses_through_the_slab_drivers(d, P):
    x, v, labels, nb = _cloud(7, d, n=900, sort=True, extent=(12.0,) + (3.0,) * (d - 1))
    assert nb.slabs.shape[0] > 3
    mass = np.full(len(x), 0.3)
    nb.cut_near(x)
    rows = (nb.near_ends, nb.near_indices, nb.upper, nb.slabs, nb.tasks)
    for (fu, au), (fm, am) in _impulses(P, labels, mass, 1.0):
        a, b = v.copy(), v.copy()
        getattr(P, fu.__name__ + "_slabs")(x, a, *au, *rows)
        getattr(P, fm.__name__ + "_slabs")(x, b, *am, *rows)
        assert np.abs(a - v).max() > 1e-3
        np.testing.assert_array_equal(a, b, err_msg=fm.__name__)
    a, b = x.copy(), x.copy()
    P.relax_multi_slabs(
        a,
        labels,
        F["rho0"],
        F["kt"],
        0.3,
        0.6,
        1.0,
        0.2,
        nb.offsets,
        nb.indices,
        nb.slabs,
        nb.tasks,
    )
    P.relax_multi_mass_slabs(
        b,
        labels,
        mass,
        F["rho0"],
        F["kt"],
        0.3,
        0.6,
        1.0,
        0.2,
        nb.offsets,
        nb.indices,
        nb.slabs,
        nb.tasks,
    )
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("seed", [0, 1])
def test_3d_mass_kernels_equal_the_generic_ones(seed):
    x, v, labels, nb = _cloud(seed, 3, n=600)
    mass = np.random.default_rng(seed).choice([1.0, 7.0, 0.01], size=len(x))
    lists = (nb.offsets, nb.indices, nb.upper, 0, len(x))
    for (_, _), (fm, am) in _impulses(K, labels, mass, 1.0):
        a, b = v.copy(), v.copy()
        fm(x, a, *am, *lists)
        getattr(K3, fm.__name__)(x, b, *am, *lists)
        assert np.abs(a - v).max() > 1e-3
        np.testing.assert_array_equal(a, b, err_msg=fm.__name__)
    a, b = x.copy(), x.copy()
    args = (
        labels,
        mass,
        F["rho0"],
        F["kt"],
        0.3,
        0.6,
        1.0,
        0.2,
        nb.offsets,
        nb.indices,
        0,
        len(x),
    )
    K.relax_multi_mass(a, *args)
    K3.relax_multi_mass(b, *args)
    assert np.abs(a - x).max() > 1e-3
    np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------- solver scenes
def _drop(d, order, density=(5.0, 1.0), steps=30, gravity=0.0):
    """A drop of fluid a around a bubble of b, moving, far from the walls."""
    lo, hi = [-30.0] * d, [30.0] * d
    c = [0.0] * d
    return {
        "simulation": {
            "dimensions": d,
            "dt": 0.2,
            "steps": steps,
            "order": order,
            "seed": 3,
            "gravity": [0.0] * (d - 1) + [-gravity] if d == 2 else [0.0, -gravity, 0.0],
        },
        "ddr": {
            "stiffness": 1.0,
            "near_stiffness": 2.5,
            "interface_strength": 0.3,
            "particle_mass": "density",
        },
        "domain": {"min": lo, "max": hi},
        "fluids": [
            {
                "name": "a",
                "rest_density": 3.0,
                "density": density[0],
                "viscosity": 0.3,
                "quadratic_viscosity": 0.1,
            },
            {
                "name": "b",
                "rest_density": 2.0,
                "density": density[1],
                "viscosity": 0.1,
                "quadratic_viscosity": 0.1,
            },
        ],
        "blocks": [
            {
                "fluid": "a",
                "shape": "sphere",
                "center": c,
                "radius": 3.0 if d == 2 else 1.9,
                "spacing": 0.4259 if d == 2 else 0.5,
                "jitter": 0.15,
                "velocity": [0.05] + [0.0] * (d - 1),
            },
            {
                "fluid": "b",
                "shape": "sphere",
                "center": [0.6] + [0.0] * (d - 1),
                "radius": 1.2 if d == 2 else 0.9,
                "spacing": 0.52 if d == 2 else 0.6,
                "velocity": [-0.2] + [0.1] * (d - 1),
            },
        ],
        "output": {"every": 5, "precision": "float64"},
    }


def _momentum(solver, mass):
    x, v, _ = solver.frame_arrays()
    return mass @ v, np.abs(mass[:, None] * v).sum()


@pytest.mark.parametrize("order", ["sequential", "parallel"])
@pytest.mark.parametrize("d", [2, 3])
def test_momentum_is_conserved_with_unequal_masses(d, order):
    data = _drop(d, order)
    a = build_arrays(scene_from_dict(data))
    assert len(np.unique(a.mass)) == 2
    s = make_solver(a)
    assert "split by mass" in s.describe()
    p0, _ = _momentum(s, a.mass)
    moved = 0.0
    for _ in range(30):
        s.step()
        moved = max(moved, float(np.abs(s.frame_arrays()[1] - a.velocities).max()))
    p1, scale = _momentum(s, a.mass)
    assert moved > 0.05  # the pair passes did work: velocities changed a lot
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-13 * scale)
    # the unit model's halves do not conserve this momentum: the test can tell
    unit = copy.deepcopy(data)
    unit["ddr"]["particle_mass"] = "unit"
    unit["ddr"]["gravity_scaling"] = "uniform"
    su = make_solver(build_arrays(scene_from_dict(unit)))
    for _ in range(30):
        su.step()
    pu, _ = _momentum(su, a.mass)
    assert np.abs(pu - p0).max() > 1e3 * 1e-13 * scale


def _frames_of(data, tmp_path, name):
    out = tmp_path / f"{name}.h5"
    run_scene(scene_from_dict(data), out, progress=False)
    with h5py.File(out, "r") as f:
        return f["frames/positions"][()], f["frames/velocities"][()]


@pytest.mark.parametrize("force", [False, True], ids=["plan", "mass-kernels"])
@pytest.mark.parametrize("d,order", [(2, "sequential"), (2, "parallel"), (3, "parallel")])
def test_equal_masses_give_frames_of_the_unit_model(d, order, force, tmp_path, monkeypatch):
    """Two fluids of one density and spacing: the mass model's frames are the unit model's
    with uniform gravity, bit for bit, whether the plan picks the unit-mass kernels (as it
    does for equal masses) or is made to run the mass-split ones."""
    data = _drop(d, order, density=(2.0, 2.0), steps=12, gravity=0.05)
    data["blocks"][1]["spacing"] = data["blocks"][0]["spacing"]
    unit = copy.deepcopy(data)
    unit["ddr"].update(particle_mass="unit", gravity_scaling="uniform")
    ref = _frames_of(unit, tmp_path, "unit")
    if force:
        monkeypatch.setattr(ddr_module, "masses_differ", lambda m: m is not None)
        s = make_solver(build_arrays(scene_from_dict(data)))
        assert "split by mass" in s.describe()
    got = _frames_of(data, tmp_path, "mass")
    assert np.abs(ref[0][-1] - ref[0][0]).max() > 0.1
    for r, g in zip(ref, got):
        np.testing.assert_array_equal(r, g)


def test_masses_follow_the_particles_and_resume_exactly(tmp_path):
    """Parallel order re-sorts, particles leave through an open side: mass[i] stays the mass
    of seeded particle ids[i]; a run resumed from a checkpoint gives the same frames."""
    data = _drop(2, "parallel", steps=40, gravity=0.05)
    data["domain"] = {"min": [-4.0, -4.0], "max": [4.0, 4.0], "open": ["y_min"]}
    data["output"]["checkpoint_every"] = 9
    a = build_arrays(scene_from_dict(data))
    s = make_solver(a)
    resorted = False
    for _ in range(40):
        s.step()
        resorted |= not np.array_equal(s.ids, np.arange(a.n))
        np.testing.assert_array_equal(s.mass, a.mass[s.ids])
    assert resorted and s.n_active < a.n
    sc = scene_from_dict(data)
    ref, cut = tmp_path / "ref.h5", tmp_path / "cut.h5"
    run_scene(sc, ref, progress=False)

    class Die(Exception):
        pass

    def die(step):
        if step == 31:
            raise Die

    with pytest.raises(Die):
        run_scene(sc, cut, progress=False, after_step=die)
    assert resume_run(cut, progress=False).resumed_from == 27
    with h5py.File(ref, "r") as f, h5py.File(cut, "r") as g:
        for key in ("positions", "velocities", "active"):
            np.testing.assert_array_equal(f[f"frames/{key}"][()], g[f"frames/{key}"][()])


# ----------------------------------------------------------------------- free fall
def test_bubble_stays_at_the_centre_of_a_falling_drop():
    res = C.free_fall(reference=False)
    paper, mass = res.rows
    assert "paper" in paper.quantity and "mass model" in mass.quantity
    print(
        f"\npaper model: bubble offset {paper.measured:.2f} h after 300 steps ({paper.note}); "
        f"mass model: {mass.measured:.3f} h ({mass.note})"
    )
    assert mass.passed and mass.measured < 0.2
    # the paper's gravity rule pulls the light bubble less than the drop: it drifts upwards
    assert paper.measured > 1.0 and paper.measured > 10.0 * mass.measured


# ----------------------------------------------------------------------- files and keys
def test_files_record_the_mass_densities(tmp_path, base2d):
    base2d["ddr"]["particle_mass"] = "density"
    base2d["fluids"][0]["density"] = 2.5
    base2d["fluids"].append({"name": "oil", "rest_density": 3.0})
    base2d["blocks"].append({"fluid": "oil", "min": [5.0, 1.0], "max": [7.0, 3.0], "spacing": 0.4})
    run_scene(scene_from_dict(base2d), tmp_path / "ddr.h5", progress=False)
    with h5py.File(tmp_path / "ddr.h5", "r") as f:
        np.testing.assert_array_equal(f["fluids"]["density"], [2.5, 3.0])  # default: rho0
        assert f.attrs["particle_mass"] == "density"
    sph = copy.deepcopy(base2d)
    del sph["ddr"]["particle_mass"]
    sph["simulation"].update(solver="sph", dt=0.01)
    run_scene(scene_from_dict(sph), tmp_path / "sph.h5", progress=False)
    with h5py.File(tmp_path / "sph.h5", "r") as f:
        np.testing.assert_array_equal(f["fluids"]["density"], [2.5, 3.0])
        assert f.attrs["particle_mass"] == "spacing"
    r = CliRunner().invoke(main, ["info", str(tmp_path / "ddr.h5")])
    assert "particle mass: density; mass densities: water 2.5, oil 3" in r.output


def test_sph_reads_the_same_density_key(make_scene, base2d):
    base2d["simulation"]["solver"] = "sph"
    base2d["fluids"].append({"name": "oil", "rest_density": 3.0, "density": 1.5})
    a = build_arrays(make_scene(base2d))
    np.testing.assert_array_equal(a.sph.rest_density, [3.0, 1.5])
    np.testing.assert_allclose(a.sph.mass, a.sph.rest_density * a.sph.spacing**2)
    base2d["sph"] = {"rest_density": {"oil": 1.2}}  # the deprecated key still overrides
    sc = make_scene(base2d)
    np.testing.assert_array_equal(build_arrays(sc).sph.rest_density, [3.0, 1.2])
    assert [h for h in mass_hints(sc) if "sph.rest_density: deprecated" in h]


def test_mass_model_defaults_and_warnings(make_scene, base2d):
    sc = make_scene(base2d)
    assert sc.ddr.particle_mass == "unit" and sc.fluids[0].density is None
    assert mass_hints(sc) == []
    base2d["fluids"][0]["density"] = 1000.0  # set, but the unit model ignores it
    hints = mass_hints(make_scene(base2d))
    assert len(hints) == 1 and hints[0].startswith("warning: fluids[0].density: ignored")
    base2d["ddr"]["particle_mass"] = "density"
    sc = make_scene(base2d)
    assert sc.ddr.gravity_scaling == "uniform" and mass_hints(sc) == []
    a = build_arrays(sc)
    np.testing.assert_array_equal(a.gravity, [[0.0, -0.05]])
    np.testing.assert_allclose(a.mass, 1000.0 * 0.4**2)
    base2d["blocks"].append(
        {"fluid": "water", "min": [6.0, 1.0], "max": [8.0, 3.0], "spacing": 0.5}
    )
    base2d["ddr"]["reference_density"] = 2.0
    hints = mass_hints(make_scene(base2d))
    assert len(hints) == 2 and "ddr.reference_density: ignored" in hints[0]
    assert "fluids[0]: blocks of 'water' have spacings 0.4, 0.5" in hints[1]


def test_unit_model_density_warning_on_the_command_line(tmp_path, base2d, toml_text):
    base2d["fluids"][0]["density"] = 1000.0
    path = tmp_path / "s.toml"
    path.write_text(toml_text(base2d))
    r = CliRunner().invoke(main, ["validate", str(path)])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.output.splitlines() if "density: ignored" in ln]
    assert len(lines) == 1 and "fluids[0].density" in lines[0]
