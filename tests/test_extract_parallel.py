"""The parallel extraction kernels against brute-force oracles, and against themselves run in
one chunk / on one thread (their output must not depend on either)."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from mfsim.extract import mesh as mesh_mod
from mfsim.extract import tetra, writers
from mfsim.extract.density import Grid
from mfsim.extract.labels import label_vertices
from mfsim.extract.mesh import Interfaces, check_interfaces, extract_interfaces, smooth


def random_field(shape, n_labels, seed, blobs=6):
    """Labels with an empty outer layer (blobs of several labels) and random densities."""
    rng = np.random.default_rng(seed)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1)
    dens = np.zeros((*shape, n_labels), np.float32)
    for _ in range(blobs):
        c = rng.uniform(2, np.array(shape) - 3)
        r = rng.uniform(1.5, min(shape) / 3)
        f = rng.integers(0, n_labels)
        d = np.linalg.norm(idx - c, axis=-1)
        dens[..., f] += np.clip(1.0 - d / r, 0, None).astype(np.float32) * 2
    if blobs == 0:  # white noise: every label pattern of a tetrahedron occurs
        dens = rng.uniform(0, 0.5, dens.shape).astype(np.float32)
    dens += rng.uniform(0, 0.05, dens.shape).astype(np.float32)
    lab = label_vertices(dens, 0.6)
    grid = Grid(np.zeros(len(shape)), np.full(len(shape), 0.1), tuple(shape))
    return dens, lab, grid


def active_bruteforce(lab):
    """Base ids of non-uniform cubes by comparing all 8 corners (numpy)."""
    nx, ny, nz = lab.shape
    c = lab[:-1, :-1, :-1]
    diff = np.zeros(c.shape, bool)
    for b in range(1, 8):
        diff |= (
            lab[
                b & 1 : nx - 1 + (b & 1),
                b >> 1 & 1 : ny - 1 + (b >> 1 & 1),
                b >> 2 & 1 : nz - 1 + (b >> 2 & 1),
            ]
            != c
        )
    i, j, k = np.nonzero(diff)
    return (i * ny + j) * nz + k


def assert_same(a: Interfaces, b: Interfaces):
    for name in ("points", "point_labels", "point_kind", "cells", "cell_pair", "junctions"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_active_cubes_match_bruteforce(seed):
    _, lab, _ = random_field((17, 13, 21), 4, seed)
    assert np.array_equal(tetra.find_active_cubes_3d(lab), active_bruteforce(lab))


@pytest.mark.parametrize("seed", [0, 1])
def test_chunked_meshing_equals_one_chunk(monkeypatch, seed):
    dens, lab, grid = random_field((23, 19, 25), 3, seed, blobs=0)
    one = extract_interfaces(dens, lab, grid, 0.6)
    assert one.stats["active_cells"] > 500 and one.point_kind.max() == 4
    assert check_interfaces(one) == []
    monkeypatch.setattr(mesh_mod, "CUBES_PER_CHUNK", 7)  # tens of chunks, uneven
    threads = numba.get_num_threads()
    for n in sorted({1, threads}):
        numba.set_num_threads(n)
        try:
            assert_same(extract_interfaces(dens, lab, grid, 0.6), one)
        finally:
            numba.set_num_threads(threads)


def pair_mesh_reference(m: Interfaces, pair):
    """The previous pair split: np.unique over the pair's cells."""
    cells = m.cells[m.pair_keys() == pair[0] * 256 + pair[1]]
    used = np.unique(cells)
    local = np.empty(m.points.shape[0], np.int64)
    local[used] = np.arange(used.shape[0])
    return m.points[used], local[cells], used


@pytest.mark.parametrize("dims", [2, 3])
def test_pair_mesh_matches_unique(dims):
    shape = (23, 19, 25)[:dims] if dims == 3 else (61, 57)
    dens, lab, grid = random_field(shape, 4, 5, blobs=10)
    m = extract_interfaces(dens, lab, grid, 0.6)
    assert len(m.pairs()) >= 4
    for pair in m.pairs() + [(9, 10)]:  # a pair that is absent gives an empty mesh
        got = m.pair_mesh(pair)
        ref = pair_mesh_reference(m, pair)
        for x, y in zip(got, ref):
            assert np.array_equal(x, y)


def test_cells_grouped_by_pair_in_any_chunking():
    rng = np.random.default_rng(11)
    pair = rng.integers(0, 5, (5000, 2)).astype(np.uint8)
    pair[:, 1] = np.where(pair[:, 1] == 4, 255, pair[:, 1])  # keys above 1024 too
    key = pair[:, 0].astype(np.int64) * 256 + pair[:, 1]
    ref_order = np.argsort(key, kind="stable")
    ref_start = np.searchsorted(key[ref_order], np.arange(65538))
    for nch in (1, 3, 16):
        order, start = mesh_mod._group_by_pair(pair, nch, np.zeros(0, np.int32))
        assert np.array_equal(order, ref_order) and np.array_equal(start, ref_start)


@pytest.mark.parametrize("nf", [1, 3, 8])
def test_sampled_totals_equal_numpy_sum(nf):
    """The automatic threshold's parallel summed densities are numpy's float64 sums bit for
    bit (so the threshold is too)."""
    from mfsim.extract import labels as labels_mod

    rng = np.random.default_rng(nf)
    d = rng.uniform(0, 3, (30001, nf)) * (rng.uniform(0, 1, (30001, 1)) > 0.3)
    d = d.astype(np.float32)
    for step in (1, 7):
        got = labels_mod._sampled_totals(d, step)
        ref = d[::step].sum(axis=-1, dtype=np.float64)
        assert np.array_equal(got.view(np.uint64), ref.view(np.uint64))


def rows_reference(n, a, b):
    """Serial counting sort: rows of a -> b in entry order (stable argsort)."""
    order = np.argsort(a, kind="stable")
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=start[1:])
    return start, b[order]


@pytest.mark.parametrize("k", [2, 3])
def test_cell_rows_keep_entry_order(k):
    rng = np.random.default_rng(k)
    n = 50
    cells = rng.integers(0, n - 5, (301, k))  # the last points unused: empty rows
    ring_a = np.concatenate([cells[:, c] for c in range(k)])
    ring_b = np.concatenate([cells[:, (c + 1) % k] for c in range(k)])
    for nch in (1, 3, 16, 700):  # 700: more chunks than entries in some
        proto = np.zeros(0, np.int32)
        start, val, aux = mesh_mod._cell_rows(n, cells, 1, nch, proto)
        rs, rv = rows_reference(n, ring_a, ring_b)
        assert np.array_equal(start, rs) and np.array_equal(val, rv) and aux.size == 0
        start, val, aux = mesh_mod._cell_rows(n, cells, 2, nch, proto)
        ring_t = np.concatenate([np.arange(cells.shape[0])] * k)
        assert np.array_equal(start, rs) and np.array_equal(val, rv)
        assert np.array_equal(aux, rows_reference(n, ring_a, ring_t)[1])
        start, val, aux = mesh_mod._cell_rows(n, cells, 0, nch, proto)
        rs, rv = rows_reference(n, cells.ravel(), np.repeat(np.arange(cells.shape[0]), k))
        assert np.array_equal(start, rs) and np.array_equal(val, rv)
    if k == 3:  # one ring sort gives the neighbours and, sorted, the triangles of each point
        start, nbr, tri_of = mesh_mod._cell_rows(n, cells, 2, 3, proto)
        mesh_mod._sort_rows(start, tri_of)
        assert np.array_equal(nbr, rows_reference(n, ring_a, ring_b)[1])
        assert np.array_equal(
            tri_of, rows_reference(n, cells.ravel(), np.repeat(np.arange(cells.shape[0]), k))[1]
        )


def relax_reference(pts, kind, tris, junctions, lam):
    """One step of the tangential relaxation written with numpy (a different summation order:
    equal up to rounding)."""
    n = pts.shape[0]
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    tn = np.cross(pts[b] - pts[a], pts[c] - pts[a])
    vn = np.zeros((n, 3))
    for col in (a, b, c):
        np.add.at(vn, col, tn)
    nbr_sum = np.zeros((n, 3))
    deg = np.zeros(n)
    for u, v in ((a, b), (b, c), (c, a)):
        np.add.at(nbr_sum, u, pts[v])
        np.add.at(deg, u, 1)
    out = pts.copy()
    two = (kind == 2) & (deg > 0)
    d = nbr_sum[two] / deg[two, None] - pts[two]
    nv = vn[two]
    nn = np.einsum("ij,ij->i", nv, nv)
    dn = np.where(nn > 0, np.einsum("ij,ij->i", d, nv) / np.where(nn > 0, nn, 1), 0)
    out[two] = pts[two] + lam * (d - dn[:, None] * nv)
    jn = [[] for _ in range(n)]
    for u, v in junctions:
        jn[u].append(v)
        jn[v].append(u)
    for v in np.nonzero(kind == 3)[0]:
        if len(jn[v]) == 2:
            p, q = pts[jn[v][0]], pts[jn[v][1]]
            ch = q - p
            if ch @ ch > 0:
                out[v] = pts[v] + lam * ((0.5 * (p + q) - pts[v]) @ ch) / (ch @ ch) * ch
    return out


def test_parallel_relaxation_matches_numpy_reference():
    dens, lab, grid = random_field((21, 19, 23), 4, 3, blobs=9)
    m = extract_interfaces(dens, lab, grid, 0.6)
    assert (m.point_kind == 3).sum() > 20
    ref = relax_reference(m.points, m.point_kind, m.cells, m.junctions, 0.5)
    smooth(m, 1, mode="relax")
    assert np.allclose(m.points, ref, rtol=0, atol=1e-12)
    assert not np.allclose(ref, extract_interfaces(dens, lab, grid, 0.6).points)  # it moved


def test_smoothing_does_not_depend_on_threads():
    dens, lab, grid = random_field((21, 19, 23), 4, 4, blobs=9)
    threads = numba.get_num_threads()
    out = []
    for n in sorted({1, threads}):
        numba.set_num_threads(n)
        try:
            m = extract_interfaces(dens, lab, grid, 0.6)
            smooth(m, 2, mode="relax")
            smooth(m, 2, mode="taubin")
            out.append(m.points)
        finally:
            numba.set_num_threads(threads)
    assert all(np.array_equal(out[0], o) for o in out)


def parse_obj(text: str):
    v = np.array(
        [[float(x) for x in ln.split()[1:]] for ln in text.splitlines() if ln.startswith("v ")],
        np.float32,
    )
    f = np.array(
        [[int(x) - 1 for x in ln.split()[1:]] for ln in text.splitlines() if ln.startswith("f ")],
        np.int64,
    )
    return v, f


def obj_text(pts, cells, **kw) -> str:
    return b"".join(bytes(v) for v in writers._obj_text(pts, cells, 102, **kw)).decode()


def test_obj_text_reads_back_exactly_in_any_chunking(tmp_path):
    rng = np.random.default_rng(7)
    bits = rng.integers(0, 2**32, 3000, dtype=np.uint64).astype(np.uint32)
    vals = bits.view(np.float32)
    vals = vals[np.isfinite(vals)]
    special = np.array(
        [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            1e-5,
            9.99999e-6,
            123456789.0,
            1e9,
            3.4028235e38,
            1.1754944e-38,
            1e-45,
            0.5,
            2.5e-3,
        ],
        np.float32,
    )
    pts = np.concatenate([vals, special])[: 3 * 1000].reshape(-1, 3)
    cells = rng.integers(0, pts.shape[0], (777, 3))
    texts = [obj_text(pts, cells, plain=True)]
    for lines, chunks in ((1000, 1), (37, 5), (3, 64)):
        texts.append(obj_text(pts, cells, lines=lines, chunks=chunks))
    assert all(t == texts[0] for t in texts[1:])
    v, f = parse_obj(texts[0])
    nonzero = pts != 0  # -0.0 is written as 0
    assert np.array_equal(v[nonzero].view(np.uint32), pts[nonzero].view(np.uint32))
    assert np.all(v[~nonzero] == 0)
    assert np.array_equal(f, cells)
    for line in texts[0].splitlines()[:1000]:
        for word in line.split()[1:]:
            mant = word.split("e")[0].replace("-", "").replace(".", "").lstrip("0")
            assert len(mant) <= 9  # at most 9 significant digits


def float32_cases(rng) -> np.ndarray:
    """Random bit patterns (every decade, subnormals, both signs) and the float32 values
    within 40 ulps of every power of ten a float32 can be near: where the fast formatter's
    decade and the reference's log10 could part."""
    rand = rng.integers(0, 2**32, 400_000, dtype=np.uint64).astype(np.uint32).view(np.float32)
    near = []
    for k in range(-45, 39):
        c = np.float32(float(f"1e{k}"))
        if not np.isfinite(c) or c == 0:
            continue
        u = np.array([c], np.float32).view(np.int32)[0]
        near.append((u + np.arange(-40, 41)).astype(np.int32).view(np.float32))
    x = np.concatenate([rand, *near])
    x = x[np.isfinite(x)]
    return np.concatenate([x, -x])


def test_fast_float_text_equals_reference():
    """The OBJ number formatter against its plain reference (log10 and ** per number), byte
    for byte; integers likewise (the face indices)."""
    x = float32_cases(np.random.default_rng(3))
    pts = np.resize(x, (x.size // 3) * 3).reshape(-1, 3)
    assert obj_text(pts, np.zeros((0, 3), np.int64)) == obj_text(
        pts, np.zeros((0, 3), np.int64), plain=True
    )
    ints = np.concatenate(
        [
            np.arange(0, 20000),
            np.array([10**k + d for k in range(1, 19) for d in (-2, -1, 0)]),
            np.random.default_rng(4).integers(0, 2**62, 20000),
        ]
    )
    cells = np.resize(ints, (ints.size // 3) * 3).reshape(-1, 3)
    fast = obj_text(np.zeros((0, 3), np.float32), cells)
    assert fast == obj_text(np.zeros((0, 3), np.float32), cells, plain=True)
    words = [w for w in fast.split() if w != "f"]
    assert words == [str(i + 1) for i in cells.ravel()]


def test_vtu_reads_back_through_meshio(tmp_path):
    import meshio

    rng = np.random.default_rng(8)
    pts = rng.uniform(-1, 1, (50, 3))
    tris = rng.integers(0, 50, (80, 3))
    kind = rng.integers(2, 5, 50)
    writers.write_vtu(tmp_path / "t.vtu", pts, tris, (1, 0), kind)
    m = meshio.read(tmp_path / "t.vtu")
    assert np.array_equal(m.points, pts.astype(np.float32))
    assert np.array_equal(m.cells_dict["triangle"], tris)
    assert np.array_equal(m.point_data["kind"], kind)
    assert set(m.cell_data["label_a"][0]) == {1} and set(m.cell_data["label_b"][0]) == {0}
    segs = rng.integers(0, 50, (30, 2))
    writers.write_vtu(tmp_path / "s.vtu", pts[:, :2], segs, (2, 3), kind)
    m = meshio.read(tmp_path / "s.vtu")
    assert np.array_equal(m.cells_dict["line"], segs) and np.all(m.points[:, 2] == 0)


def test_write_pair_files_and_errors_with_the_helper_thread(tmp_path):
    """OBJ in the calling thread and VTU/VTK in the helper thread give the files one thread
    gives; a format that cannot be written is named in the error, the others are written."""
    from mfsim.errors import InputError
    from mfsim.extract.batch import write_pair

    dens, lab, grid = random_field((21, 19, 23), 4, 6, blobs=9)
    m = extract_interfaces(dens, lab, grid, 0.6)
    pair = m.pairs()[0]
    both = tmp_path / "both"
    alone = tmp_path / "alone"
    both.mkdir()
    alone.mkdir()
    names = write_pair(both, "0000_a-b", ["obj", "vtu", "vtk"], m, pair, "a-b", "a")
    assert names == ["0000_a-b.obj", "0000_a-b.vtu", "0000_a-b.vtk"]
    for fmt in ("obj", "vtu", "vtk"):
        write_pair(alone, "0000_a-b", [fmt], m, pair, "a-b", "a")
        assert (both / f"0000_a-b.{fmt}").read_bytes() == (alone / f"0000_a-b.{fmt}").read_bytes()
    assert not list(both.glob(".*"))  # no temporary file left
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / ".0000_a-b.vtu.part").mkdir()  # the VTU's temporary name cannot be opened
    with pytest.raises(InputError, match=r"0000_a-b\.vtu: cannot write it"):
        write_pair(bad, "0000_a-b", ["obj", "vtu"], m, pair, "a-b", "a")
    assert (bad / "0000_a-b.obj").read_bytes() == (alone / "0000_a-b.obj").read_bytes()
    with pytest.raises(InputError, match=r"0000_a-b\.obj: cannot write it"):
        write_pair(tmp_path / "missing", "0000_a-b", ["obj", "vtu"], m, pair, "a-b", "a")
