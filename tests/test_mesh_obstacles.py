"""[[obstacles]] shape = "mesh": the signed distance field against a brute-force oracle and the
analytic shapes, collisions in both solvers, the cache, and bad mesh files."""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import load_scene, scene_from_dict
from mfsim.driver import run_scene
from mfsim.errors import InputError
from mfsim.scene import build_arrays
from mfsim.scene import meshes as M
from mfsim.scene.sdf import signed_distance
from mfsim.scene.shapes import box_mesh, icosphere, torus_mesh, write_obj
from mfsim.solvers import DDRSolver
from mfsim.solvers.sph import SPHSolver


# ------------------------------------------------------------------ the numpy oracle
def _segment_d2(p, a, b):
    """(N, T) squared distance of points p (N, 3) to segments a-b (T, 3)."""
    ab = b - a
    t = np.einsum("ntk,tk->nt", p[:, None, :] - a[None], ab) / np.einsum("tk,tk->t", ab, ab)
    q = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return ((p[:, None, :] - q) ** 2).sum(-1)


def oracle_sdf(points, verts, tris):
    """Brute force: the distance of every point to every triangle (the plane if the projection
    falls inside, else the nearest of the three edges), signed by the generalized winding
    number (the solid angles of all triangles, Van Oosterom and Strackee 1983)."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1)[:, None]
    rel = points[:, None, :] - a[None]
    h = np.einsum("ntk,tk->nt", rel, n)
    proj = points[:, None, :] - h[..., None] * n[None]
    inside = np.ones(h.shape, dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        side = np.einsum("ntk,tk->nt", np.cross(v - u, proj - u[None]), n)
        inside &= side >= 0.0
    d2 = np.minimum.reduce([_segment_d2(points, u, v) for u, v in ((a, b), (b, c), (c, a))])
    d2 = np.where(inside, h * h, d2)
    A, B, C = a[None] - points[:, None], b[None] - points[:, None], c[None] - points[:, None]
    la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (A, B, C))
    det = np.einsum("ntk,ntk->nt", A, np.cross(B, C))
    den = (
        la * lb * lc
        + np.einsum("ntk,ntk->nt", A, B) * lc
        + np.einsum("ntk,ntk->nt", B, C) * la
        + np.einsum("ntk,ntk->nt", C, A) * lb
    )
    winding = (2.0 * np.arctan2(det, den)).sum(axis=1) / (4.0 * np.pi)
    return np.where(winding > 0.5, -1.0, 1.0) * np.sqrt(d2.min(axis=1))


def grid_points(origin, spacing, dims):
    axes = [origin[a] + spacing * np.arange(dims[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def trilinear(values, origin, spacing, p):
    """The trilinear interpolant of grid values (nx, ny, nz) at points p (N, 3) (numpy)."""
    f = (p - origin) / spacing
    i = np.clip(np.floor(f).astype(int), 0, np.array(values.shape) - 2)
    t = f - i
    out = 0.0
    for corner in range(8):
        o = [(corner >> a) & 1 for a in range(3)]
        w = np.prod([t[:, a] if o[a] else 1.0 - t[:, a] for a in range(3)], axis=0)
        out = out + w * values[i[:, 0] + o[0], i[:, 1] + o[1], i[:, 2] + o[2]]
    return out


MESHES = {
    "icosphere": icosphere([0.1, -0.2, 0.05], 1.3, 1),
    "torus": torus_mesh([0.0, 0.0, 0.0], 1.6, 0.6, n_major=8, n_minor=6),
    # vertices on grid points and faces in grid planes: ties between triangles everywhere
    "box": box_mesh([-1.0, -0.7, -0.9], [1.0, 0.7, 0.9]),
}


@pytest.mark.parametrize("name", MESHES)
def test_sdf_equals_the_brute_force_oracle(name):
    verts, tris = MESHES[name]
    spacing = 0.2
    origin = verts.min(axis=0) - 4 * spacing
    dims = tuple(int(v) for v in np.ceil((verts.max(0) - verts.min(0)) / spacing - 1e-9) + 9)
    band = 2 * spacing  # thin enough that each mesh has points inside beyond it
    phi = signed_distance(verts, tris, origin, spacing, dims, band).reshape(-1)
    ref = oracle_sdf(grid_points(origin, spacing, dims), verts, tris)
    near = np.abs(ref) <= band
    # within the band the kernel is exact: rounding of the two formulas only
    np.testing.assert_allclose(phi[near], ref[near], rtol=0, atol=1e-12)
    # beyond it: the sign everywhere, the distance of the propagated nearest triangle (an
    # upper bound, exact here up to rounding)
    assert np.array_equal(np.sign(phi[~near]), np.sign(ref[~near]))
    np.testing.assert_allclose(phi, ref, rtol=0, atol=1e-12)
    assert near.sum() > 100 and (~near).sum() > 100 and (ref < -band).any()


def test_inward_triangles_are_turned_outward(tmp_path):
    verts, tris = icosphere([0.0, 0.0, 0.0], 1.0, 1)
    write_obj(tmp_path / "out.obj", verts, tris)
    write_obj(tmp_path / "in.obj", verts, tris[:, [0, 2, 1]])
    va, ta, _ = M.read_mesh(tmp_path / "out.obj", "k")
    vb, tb, _ = M.read_mesh(tmp_path / "in.obj", "k")
    o, s, dims = np.array([-1.5] * 3), 0.3, (11, 11, 11)
    np.testing.assert_array_equal(
        signed_distance(va, ta, o, s, dims, 0.9), signed_distance(vb, tb, o, s, dims, 0.9)
    )


# ------------------------------------------------------------------ scenes with meshes
def scene3d(tmp_path: Path, obstacles, solver="ddr", steps=15) -> dict:
    data = {
        "simulation": {
            "dimensions": 3,
            "dt": 0.2 if solver == "ddr" else 0.02,
            "steps": steps,
            "kernel_radius": 1.0,
            "gravity": [0.0, -0.2 if solver == "ddr" else -1.0, 0.0],
            "order": "sequential",
            "solver": solver,
        },
        "ddr": {"stiffness": 1.0, "near_stiffness": 2.5},
        "sph": {"stiffness": 20.0, "viscosity": 0.5},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [6.0, 6.0, 6.0]},
        "fluids": [{"name": "water", "rest_density": 3.0, "viscosity": 0.3}],
        "blocks": [{"fluid": "water", "min": [1.5, 3.6, 1.5], "max": [4.5, 5.6, 4.5]}],
        "obstacles": obstacles,
        "output": {"every": 5, "path": str(tmp_path / "run.h5")},
    }
    return data


def mesh_file(tmp_path: Path, name: str, verts, tris) -> str:
    write_obj(tmp_path / name, verts, tris)
    return name


SPHERE = {"center": [3.0, 2.0, 3.0], "radius": 1.2}
# wider than the falling block: the fluid lands on the top face, where the box's field is
# linear (trilinear interpolation is exact), rather than on edges, where the field's normal
# turns smoothly and the analytic box's jumps from face to face
BOX = {"min": [0.8, 1.0, 0.8], "max": [5.2, 2.5, 5.2]}


def analytic_and_mesh(tmp_path, kind):
    """The obstacle as an analytic shape and as a mesh of it (the icosphere's vertices lie on
    the sphere; the box mesh is the box)."""
    if kind == "sphere":
        verts, tris = icosphere(SPHERE["center"], SPHERE["radius"], 3)
        exact = {"shape": "sphere", **SPHERE}
    else:
        verts, tris = box_mesh(BOX["min"], BOX["max"])
        exact = {"shape": "box", **BOX}
    return exact, {"shape": "mesh", "file": mesh_file(tmp_path, f"{kind}.obj", verts, tris)}


def analytic_sdf(kind, p):
    if kind == "sphere":
        return np.linalg.norm(p - SPHERE["center"], axis=1) - SPHERE["radius"]
    lo, hi = np.array(BOX["min"]), np.array(BOX["max"])
    q = np.abs(p - (lo + hi) / 2) - (hi - lo) / 2
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


@pytest.mark.parametrize("kind", ["sphere", "box"])
def test_mesh_field_matches_the_analytic_shape_within_a_cell(tmp_path, kind):
    _, mesh = analytic_and_mesh(tmp_path, kind)
    data = scene3d(tmp_path, [mesh])
    a = build_arrays(scene_from_dict(data, base_dir=tmp_path))
    dims, s, o = a.obstacle_sdf_dims[0], a.obstacle_radius[0], a.obstacle_a[0]
    values = a.obstacle_sdf.reshape(dims)
    pts = grid_points(o, s, dims)
    err = np.abs(values.reshape(-1) - analytic_sdf(kind, pts))
    # the grid values: the box mesh is the box (exact); the icosphere lies between the sphere
    # and the ball of its nearest face plane, so the two fields differ by at most R minus that
    # plane's distance from the centre (0.0075 for 1280 faces)
    bound = 1e-12
    if kind == "sphere":
        verts, tris, _ = M.read_mesh(tmp_path / mesh["file"], "k")  # as written: rounded
        va, vb, vc = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
        nrm = np.cross(vb - va, vc - va)
        nrm /= np.linalg.norm(nrm, axis=1)[:, None]
        bound = SPHERE["radius"] - np.einsum("ij,ij->i", va - SPHERE["center"], nrm).min()
        bound += 1e-12
    # within the band of exact distances (3 cells, less the bound itself)
    near = np.abs(analytic_sdf(kind, pts)) <= 3 * s - 0.01
    assert err[near].max() <= bound < 0.01
    # deeper inside, a propagated nearest triangle (an upper bound on the distance): still a
    # small fraction of a cell
    assert err.max() < 0.1 * s
    # sampled anywhere near the surface: within a cell (trilinear error is below s^2)
    rng = np.random.default_rng(1)
    p = rng.uniform(o + s, o + (dims - 2) * s, size=(4000, 3))
    exact = analytic_sdf(kind, p)
    p = p[np.abs(exact) < 1.0]
    assert np.abs(trilinear(values, o, s, p) - analytic_sdf(kind, p)).max() < s


@pytest.mark.parametrize("solver", ["ddr", "sph"])
@pytest.mark.parametrize("kind", ["sphere", "box"])
def test_short_run_over_a_mesh_matches_the_analytic_obstacle(tmp_path, kind, solver):
    exact, mesh = analytic_and_mesh(tmp_path, kind)
    runs = []
    for obs in (exact, mesh):
        data = scene3d(tmp_path, [{**obs, "friction": 0.2}], solver=solver)
        a = build_arrays(scene_from_dict(data, base_dir=tmp_path))
        s = DDRSolver(a) if solver == "ddr" else SPHSolver(a)
        assert "obstacles" in s.active_terms
        touched = 0
        for _ in range(25 if solver == "ddr" else 100):
            s.step()
            touched = max(touched, int((analytic_sdf(kind, s.x) < 0.05).sum()))
        assert touched > 10  # the fluid reached the solid
        runs.append(s.x.copy())
    # h/4, the mesh's grid spacing: the two fields differ by far less than that, and the
    # runs stay that close over this many steps
    assert np.abs(runs[0] - runs[1]).max() < 0.25


@pytest.mark.parametrize("solver", ["ddr", "sph"])
def test_no_particle_inside_the_mesh_after_any_step(tmp_path, solver):
    verts, tris = torus_mesh([3.0, 1.3, 3.0], 1.6, 0.6, n_major=16, n_minor=8)
    obs = {"shape": "mesh", "file": mesh_file(tmp_path, "t.obj", verts, tris), "restitution": 0.3}
    a = build_arrays(scene_from_dict(scene3d(tmp_path, [obs], solver=solver), base_dir=tmp_path))
    s = DDRSolver(a) if solver == "ddr" else SPHSolver(a)
    dims, sp, o = a.obstacle_sdf_dims[0], a.obstacle_radius[0], a.obstacle_a[0]
    values = a.obstacle_sdf.reshape(dims)
    low = []
    for _ in range(40 if solver == "ddr" else 100):
        s.step()
        inside = np.all((s.x >= o) & (s.x <= a.obstacle_b[0]), axis=1)
        if not inside.any():
            continue
        phi = trilinear(values, o, sp, s.x[inside])
        # the pass moves each particle to the zero level of the field it samples; what is
        # left is rounding
        assert phi.min() >= -1e-9
        low.append(phi.min())
    assert min(low) < 0.05  # particles did rest on the torus


def test_run_file_records_the_mesh_and_cache_gives_the_same_run(tmp_path, monkeypatch):
    monkeypatch.delenv("MFSIM_SDF_CACHE")
    verts, tris = icosphere([3.0, 2.0, 3.0], 1.0, 2)
    obs = {"shape": "mesh", "file": mesh_file(tmp_path, "ball.obj", verts, tris)}
    obs.update(scale=1.0, translate=[0.0, 0.1, 0.0])
    (tmp_path / "scene.toml").write_text(_toml(scene3d(tmp_path, [obs])))
    logs = []
    run_scene(
        load_scene(tmp_path / "scene.toml"), tmp_path / "a.h5", progress=False, log=logs.append
    )
    assert any("field computed, cached in" in line for line in logs)
    cached = list((tmp_path / ".mfsim_cache").iterdir())
    assert len(cached) == 1
    logs.clear()
    run_scene(
        load_scene(tmp_path / "scene.toml"), tmp_path / "b.h5", progress=False, log=logs.append
    )
    assert any("field read from the cache" in line for line in logs)
    with h5py.File(tmp_path / "a.h5") as fa, h5py.File(tmp_path / "b.h5") as fb:
        np.testing.assert_array_equal(fa["frames/positions"][()], fb["frames/positions"][()])
        rec = json.loads(fa.attrs["obstacle_meshes"])
    assert rec == [
        {
            "obstacle": 0,
            "file": "ball.obj",
            "sha256": M.hashlib.sha256((tmp_path / "ball.obj").read_bytes()).hexdigest(),
            "scale": 1.0,
            "translate": [0.0, 0.1, 0.0],
            "triangles": 320,
            "sdf_origin": rec[0]["sdf_origin"],
            "sdf_spacing": 0.25,
            "sdf_dims": rec[0]["sdf_dims"],
        }
    ]
    info = CliRunner().invoke(main, ["info", str(tmp_path / "a.h5")])
    assert "obstacles[0]: mesh ball.obj (sha256 " in info.output and "320 triangles" in info.output
    # the same scene, another mesh in the file: not resumed
    mesh_file(tmp_path, "ball.obj", verts * 1.01, tris)
    with pytest.raises(InputError, match=r"obstacles\[0\]\.file: .* is not the mesh"):
        run_scene(load_scene(tmp_path / "scene.toml"), tmp_path / "a.h5", resume=True)


def _toml(data: dict) -> str:
    out = []

    def val(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(e) for e in v) + "]"
        return repr(v)

    for key, table in data.items():
        rows = table if isinstance(table, list) else [table]
        for row in rows:
            out.append(f"[[{key}]]" if isinstance(table, list) else f"[{key}]")
            out += [f"{k} = {val(v)}" for k, v in row.items()]
    return "\n".join(out) + "\n"


def test_cache_is_verified_and_never_damages_other_files(tmp_path, monkeypatch):
    monkeypatch.delenv("MFSIM_SDF_CACHE")
    verts, tris = torus_mesh([3.0, 1.3, 3.0], 1.6, 0.6, n_major=12, n_minor=6)
    obs = {"shape": "mesh", "file": mesh_file(tmp_path, "t.obj", verts, tris)}
    scene = scene_from_dict(scene3d(tmp_path, [obs]), base_dir=tmp_path)
    first = M.mesh_sdf(scene, 0)
    assert first.cache.startswith("computed, cached")
    (path,) = (tmp_path / ".mfsim_cache").iterdir()
    good = path.read_bytes()
    hit = M.mesh_sdf(scene, 0)
    assert hit.cache.startswith("read from the cache")
    np.testing.assert_array_equal(hit.values, first.values)
    # damaged in its values, cut short, emptied, its header changed: recomputed, repaired
    flipped = bytearray(good)
    flipped[-5] ^= 0x40
    header_end = good.index(b"\n", len(M.MAGIC)) + 1
    for bad in (
        bytes(flipped),
        good[:-8],
        b"",
        good.replace(b'"key": "', b'"key": "0', 1),
        good[:header_end] + good[header_end:].replace(b"\x00", b"\x01"),
    ):
        path.write_bytes(bad)
        again = M.mesh_sdf(scene, 0)
        assert again.cache.startswith("computed, cached"), again.cache
        np.testing.assert_array_equal(again.values, first.values)
        assert path.read_bytes() == good
    # a file there that is not an mfsim cache file: used for nothing, left as it is
    path.write_bytes(b"someone's notes\n")
    other = M.mesh_sdf(scene, 0)
    assert "not cached" in other.cache and path.read_bytes() == b"someone's notes\n"
    np.testing.assert_array_equal(other.values, first.values)
    # no temporary files left behind
    assert [p.name for p in (tmp_path / ".mfsim_cache").iterdir()] == [path.name]
    # a changed transform or grid is another key, another file
    obs2 = {**obs, "sdf_spacing": 0.3}
    M.mesh_sdf(scene_from_dict(scene3d(tmp_path, [obs2]), base_dir=tmp_path), 0)
    assert len(list((tmp_path / ".mfsim_cache").iterdir())) == 2


def test_cache_folder_that_is_a_file_is_left_alone(tmp_path, monkeypatch):
    monkeypatch.delenv("MFSIM_SDF_CACHE")
    verts, tris = box_mesh([2.0, 1.0, 2.0], [4.0, 2.0, 4.0])
    obs = {"shape": "mesh", "file": mesh_file(tmp_path, "b.obj", verts, tris)}
    (tmp_path / ".mfsim_cache").write_text("not a folder")
    f = M.mesh_sdf(scene_from_dict(scene3d(tmp_path, [obs]), base_dir=tmp_path), 0)
    assert "not cached" in f.cache
    assert (tmp_path / ".mfsim_cache").read_text() == "not a folder"


# ------------------------------------------------------------------ bad mesh files
def _open_box(tmp_path):
    v, t = box_mesh([2.0, 1.0, 2.0], [4.0, 2.0, 4.0])
    write_obj(tmp_path / "m.obj", v, t[:-1])


def _flipped_face(tmp_path):
    v, t = box_mesh([2.0, 1.0, 2.0], [4.0, 2.0, 4.0])
    t = t.copy()
    t[0] = t[0, [0, 2, 1]]
    write_obj(tmp_path / "m.obj", v, t)


BAD_FILES = {
    "missing": (lambda d: None, "m.obj", "no such file"),
    "empty": (lambda d: (d / "m.obj").write_text(""), "m.obj", "the file is empty"),
    "not a mesh": (
        lambda d: (d / "m.obj").write_text("hello, this is text\nnot a mesh\n"),
        "m.obj",
        "holds no triangles",
    ),
    "binary junk": (
        lambda d: (d / "m.stl").write_bytes(b"\x00\x01junk" * 40),
        "m.stl",
        "m.stl: ",  # meshio reads it as an ASCII STL without facets, or fails to
    ),
    "open": (_open_box, "m.obj", "not closed"),
    "flipped face": (_flipped_face, "m.obj", "not consistently oriented"),
    "unknown suffix": (lambda d: (d / "m.xyz").write_text("v 0 0 0\n"), "m.xyz", "unknown mesh"),
    "a folder": (lambda d: (d / "m.obj").mkdir(), "m.obj", "not a file"),
}


@pytest.mark.parametrize("case", BAD_FILES)
@pytest.mark.parametrize("cmd", ["run", "validate"])
def test_bad_mesh_files_are_one_line_exit_2_nothing_written(tmp_path, monkeypatch, case, cmd):
    monkeypatch.delenv("MFSIM_SDF_CACHE")
    make, name, msg = BAD_FILES[case]
    make(tmp_path)
    data = scene3d(tmp_path, [{"shape": "mesh", "file": name}])
    data["output"]["path"] = "run.h5"
    (tmp_path / "scene.toml").write_text(_toml(data))
    before = sorted(p.name for p in tmp_path.iterdir())
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, [cmd, "scene.toml"] + (["-q"] if cmd == "run" else []))
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and "obstacles[0].file: " in lines[0] and msg in lines[0], lines
    assert "Traceback" not in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_too_fine_a_grid_names_sdf_spacing(tmp_path):
    verts, tris = box_mesh([0.5, 0.5, 0.5], [5.5, 5.5, 5.5])
    obs = {"shape": "mesh", "file": mesh_file(tmp_path, "b.obj", verts, tris), "sdf_spacing": 0.02}
    with pytest.raises(InputError, match=r"obstacles\[0\]\.sdf_spacing: the SDF grid .* points"):
        build_arrays(scene_from_dict(scene3d(tmp_path, [obs]), base_dir=tmp_path))


def test_mesh_outside_the_domain_is_refused(tmp_path):
    verts, tris = box_mesh([10.0, 1.0, 1.0], [12.0, 2.0, 2.0])
    obs = {"shape": "mesh", "file": mesh_file(tmp_path, "b.obj", verts, tris)}
    with pytest.raises(InputError, match=r"obstacles\[0\]\.file: .* outside the domain"):
        build_arrays(scene_from_dict(scene3d(tmp_path, [obs]), base_dir=tmp_path))


@pytest.mark.parametrize(
    "obs,msg",
    [
        ({"shape": "mesh"}, "obstacles[0].file: a mesh obstacle needs file"),
        ({"shape": "mesh", "file": "a.obj", "radius": 1.0}, "obstacles[0].radius: not used"),
        ({"shape": "sphere", "center": [1.0] * 3, "radius": 1.0, "file": "a.obj"}, "file: not"),
        ({"shape": "mesh", "file": "a.obj", "translate": [1.0, 2.0]}, "translate: expected 3"),
        ({"shape": "mesh", "file": "a.obj", "scale": 0.0}, "obstacles[0].scale"),
    ],
)
def test_bad_mesh_keys(tmp_path, obs, msg):
    with pytest.raises(InputError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        scene_from_dict(scene3d(tmp_path, [obs]))


def test_2d_scene_refuses_a_mesh(base2d):
    base2d = copy.deepcopy(base2d)
    base2d["obstacles"] = [{"shape": "mesh", "file": "a.obj"}]
    with pytest.raises(InputError, match=r'obstacles\[0\]\.shape: "mesh" obstacles need'):
        scene_from_dict(base2d)


def test_shipped_mesh_is_closed_and_small():
    root = Path(__file__).resolve().parents[1]
    verts, tris, _ = M.read_mesh(root / "configs" / "meshes" / "torus.obj", "k")
    assert 100 <= tris.shape[0] <= 1000
    assert os.path.getsize(root / "configs" / "meshes" / "torus.obj") < 50_000


def test_sweep_variants_find_the_mesh_beside_the_base_scene(tmp_path):
    from mfsim.sweep.spec import load_sweep

    (tmp_path / "scenes").mkdir()
    verts, tris = box_mesh([2.0, 1.0, 2.0], [4.0, 2.0, 4.0])
    obs = {"shape": "mesh", "file": mesh_file(tmp_path / "scenes", "b.obj", verts, tris)}
    (tmp_path / "scenes" / "base.toml").write_text(_toml(scene3d(tmp_path, [obs])))
    (tmp_path / "sweep.toml").write_text(
        'base = "scenes/base.toml"\n[parameters]\n"simulation.dt" = [0.1, 0.2]\n'
        '[output]\ndir = "runs"\n'
    )
    sw = load_sweep(tmp_path / "sweep.toml")
    for v in sw.variants:
        assert Path(v.data["obstacles"][0]["file"]) == (tmp_path / "scenes" / "b.obj").resolve()
        assert "12 triangles" in M.check_meshes(v.scene)[0]
