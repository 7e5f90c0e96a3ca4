"""The cell-grid neighbour lists against a brute-force O(n^2) oracle."""

import numpy as np
import pytest

from mfsim.solvers.neighbours import NeighbourList, brute_force_pairs, build_verlet_lists, grid_for


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("n", [1, 2, 57, 400])
def test_lists_match_brute_force(d, n):
    rng = np.random.default_rng(n + d)
    x = rng.uniform(0.0, 4.0, size=(n, d))
    cutoff = 0.9
    lo, cell, dims = grid_for(x, cutoff)
    offsets, indices, upper = build_verlet_lists(x, cutoff, lo, cell, dims)
    oracle = brute_force_pairs(x, cutoff)
    for i in range(n):
        row = list(indices[offsets[i] : offsets[i + 1]])
        assert row == oracle[i], f"row {i}"
        assert all(j > i for j in indices[upper[i] : offsets[i + 1]])
        assert all(j < i for j in indices[offsets[i] : upper[i]])


def test_coarse_grid_for_scattered_points_is_still_exact():
    # two clusters far apart: the grid coarsens its cells instead of allocating 1e12 cells
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(0, 1, (50, 3)), rng.uniform(0, 1, (50, 3)) + 1e4])
    lo, cell, dims = grid_for(x, 0.3)
    assert np.prod(dims) <= 4096 and cell >= 0.3
    offsets, indices, _ = build_verlet_lists(x, 0.3, lo, cell, dims)
    oracle = brute_force_pairs(x, 0.3)
    assert [list(indices[offsets[i] : offsets[i + 1]]) for i in range(100)] == oracle


def test_skin_rebuilds_only_past_half_the_skin():
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 3, (100, 2))
    nb = NeighbourList(h=1.0, skin=0.4)
    assert nb.refresh(x) and nb.builds == 1
    x[7, 0] += 0.19  # under skin / 2
    assert not nb.refresh(x)
    x[7, 0] += 0.02  # now over
    assert nb.refresh(x) and nb.builds == 2
    # every pair within h is in the (rebuilt) candidate lists
    oracle = brute_force_pairs(x, 1.0)
    for i in range(100):
        assert set(oracle[i]) <= set(nb.indices[nb.offsets[i] : nb.offsets[i + 1]])


@pytest.mark.parametrize("d", [2, 3])
def test_sorted_lists_match_brute_force_and_slabs_are_race_free(d):
    from mfsim.solvers.neighbours import SortedNeighbourList

    rng = np.random.default_rng(40 + d)
    x = rng.uniform(0.0, [9.0, 5.0, 3.0][:d], size=(600, d))
    x0 = x.copy()
    nb = SortedNeighbourList(h=0.8, skin=0.2)
    perm = nb.refresh(x)
    np.testing.assert_array_equal(x, x0[perm])  # particles were re-sorted in place
    oracle = brute_force_pairs(x, 1.0)
    for i in range(len(x)):
        row = list(nb.indices[nb.offsets[i] : nb.offsets[i + 1]])
        assert row == oracle[i], f"row {i}"
        assert all(j > i for j in nb.indices[nb.upper[i] : nb.offsets[i + 1]])
        assert all(j < i for j in nb.indices[nb.offsets[i] : nb.upper[i]])
    # slabs cover all particles in order, and particles of two same-parity slabs never share
    # a neighbour (nor are neighbours): the condition for running them at once
    slabs = nb.slabs
    assert slabs[0] == 0 and slabs[-1] == len(x) and np.all(np.diff(slabs) >= 0)
    assert len(slabs) - 1 >= 3  # the longest axis (9) gives several slabs
    touched = []
    for s in range(len(slabs) - 1):
        t = set(range(slabs[s], slabs[s + 1]))
        for i in range(slabs[s], slabs[s + 1]):
            t.update(nb.indices[nb.offsets[i] : nb.offsets[i + 1]].tolist())
        touched.append(t)
    for s in range(len(touched)):
        for r in range(s + 2, len(touched), 2):
            assert not touched[s] & touched[r], (s, r)
    # no rebuild (and no re-sort) while within half the skin
    assert nb.refresh(x) is None


@pytest.mark.parametrize("d", [2, 3])
def test_sorted_build_redoes_a_sweep_that_ran_out_of_room(d):
    """The one-sweep build writes each chunk into room guessed from the last build; a chunk
    that does not fit must not corrupt its neighbours, and the redone sweep must be exact."""
    from mfsim.solvers.neighbours import SortedNeighbourList

    rng = np.random.default_rng(7 + d)
    x = rng.uniform(0.0, 2.0, size=(900, d))
    nb = SortedNeighbourList(h=0.5, skin=0.1)
    nb.chunk = 64
    nb._cap = 1  # far too little room: every chunk overflows
    nb.refresh(x)
    assert nb.overflows == 1
    oracle = brute_force_pairs(x, 0.6)
    assert [list(nb.indices[nb.offsets[i] : nb.offsets[i + 1]]) for i in range(len(x))] == oracle
    assert all(
        nb.indices[nb.upper[i]] > i for i in range(len(x)) if nb.upper[i] < nb.offsets[i + 1]
    )
    x += rng.normal(0.0, 0.2, x.shape)  # move past the skin: the next build fits at once
    nb.refresh(x)
    assert nb.overflows == 1 and nb.builds == 2
    oracle = brute_force_pairs(x, 0.6)
    assert [list(nb.indices[nb.offsets[i] : nb.offsets[i + 1]]) for i in range(len(x))] == oracle


@pytest.mark.parametrize("r", [1, 2, 3])
@pytest.mark.parametrize("d", [2, 3])
def test_trimmed_stencil_keeps_pairs_on_cell_boundaries(d, r):
    """Runs reach only as far as the cutoff sphere can touch from the cell; points on a lattice
    of the cell size (every point on a cell boundary, many pairs a hair inside the cutoff along
    diagonals) are where a wrong trim would drop a pair. Cells of the cutoff (the 3D default),
    a half (the 2D default) and a third of it."""
    from mfsim.solvers.neighbours import SortedNeighbourList

    cutoff = 1.2
    g = np.arange(0, 3 * r + 1) * (cutoff / r)
    x = np.stack(np.meshgrid(*([g] * d), indexing="ij"), -1).reshape(-1, d)
    rng = np.random.default_rng(3)
    x = x + rng.choice([-1e-13, 0.0, 1e-13], size=x.shape)
    nb = SortedNeighbourList(h=1.0, skin=0.2)
    nb.cells_per_cutoff = r
    nb.refresh(x)
    assert nb.cell == pytest.approx(cutoff / r)
    # many lattice distances are the cutoff itself (up to rounding): those may go either way
    must = brute_force_pairs(x, cutoff - 1e-9)
    may = brute_force_pairs(x, cutoff + 1e-9)
    for i in range(len(x)):
        row = list(nb.indices[nb.offsets[i] : nb.offsets[i + 1]])
        assert row == sorted(row) and set(must[i]) <= set(row) <= set(may[i]), f"row {i}"
    assert sum(len(m) for m in may) > sum(len(m) for m in must)  # the ambiguous pairs exist


@pytest.mark.parametrize("d", [2, 3])
def test_sorted_lists_on_a_coarsened_grid_are_exact(d):
    """Two clusters far apart: the grid coarsens its cells (r drops below cells_per_cutoff,
    runs reach all of the stencil) and the sorted lists stay exact; single-particle and
    all-in-one-cell too."""
    from mfsim.solvers.neighbours import SortedNeighbourList

    rng = np.random.default_rng(11 + d)
    x = np.concatenate([rng.uniform(0, 1, (60, d)), rng.uniform(0, 1, (60, d)) + 1e4])
    nb = SortedNeighbourList(h=0.25, skin=0.05)
    nb.refresh(x)
    assert nb.cell > nb.cutoff / nb.cells_per(d)  # coarsened
    assert [
        list(nb.indices[nb.offsets[i] : nb.offsets[i + 1]]) for i in range(len(x))
    ] == brute_force_pairs(x, 0.3)
    for y in (np.zeros((1, d)), np.full((5, d), 0.5) + 1e-3 * np.arange(5)[:, None]):
        nb = SortedNeighbourList(h=0.25, skin=0.05)
        nb.refresh(y)
        assert [
            list(nb.indices[nb.offsets[i] : nb.offsets[i + 1]]) for i in range(len(y))
        ] == brute_force_pairs(y, 0.3)


def _pairs_within(x, h, nb, with_extra):
    """The (i, j > i) pairs a patched impulse pass visits with r < h: listed ones, then extras."""
    listed = [
        (i, int(nb.indices[p]))
        for i in range(len(x))
        for p in range(nb.upper[i], nb.offsets[i + 1])
        if np.sum((x[nb.indices[p]] - x[i]) ** 2) < h * h
    ]
    extra = (
        [
            (i, int(nb.extra_indices[p]))
            for i in range(len(x))
            for p in range(nb.extra_offsets[i], nb.extra_offsets[i + 1])
        ]
        if with_extra
        else []
    )
    return listed, extra


@pytest.mark.parametrize("d", [2, 3])
def test_patched_lists_give_every_pair_once(d):
    """A few particles move past half the skin (the rest a little): refresh(patch=True) keeps
    the lists and adds exactly the pairs now within h that they lack, each once, j > i, rows
    sorted; the listed pairs plus the extras are the brute-force pairs. Without the patch
    those pairs would be missed (they exist), and a plain refresh rebuilds instead."""
    from mfsim.solvers.neighbours import SortedNeighbourList

    rng = np.random.default_rng(20 + d)
    n = 2500 if d == 3 else 1200
    x = rng.uniform(0.0, 7.0 if d == 3 else 18.0, (n, d))
    nb = SortedNeighbourList(h=1.0, skin=0.2)
    nb.refresh(x)
    y = x + rng.normal(0.0, 0.01, x.shape)
    movers = rng.choice(n, 30, replace=False)
    y[movers] += rng.uniform(-0.3, 0.3, (30, d))
    # pairs just beyond the cutoff whose ends both move 0.17 towards each other (a pair of
    # movers: reported once, by the end that moved further)
    r = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    far, used = [], set()  # 15 such pairs with no particle in two (each move is its own)
    for i, j in zip(*np.nonzero((r > 1.2) & (r < 1.3))):
        if i < j and i not in used and j not in used and len(far) < 15:
            far.append((i, j))
            used.update((i, j))
    assert len(far) == 15
    for i, j in far:
        u = (x[j] - x[i]) / r[i, j]
        y[i], y[j] = x[i] + 0.17 * u, x[j] - 0.17 * u
    assert nb.refresh(y, patch=True) is None and nb.patches == 1 and nb.builds == 1
    listed, extra = _pairs_within(y, 1.0, nb, True)
    want = brute_force_pairs(y, 1.0)
    want = sorted((i, j) for i in range(n) for j in want[i] if j > i)
    assert nb.n_extra == len(extra) and len({(int(i), int(j)) for i, j in far} & set(extra)) >= 10
    assert all(j > i for i, j in extra) and extra == sorted(extra)
    assert sorted(listed + extra) == want  # no pair missed, none twice
    assert not set(listed) & set(extra)
    z = y.copy()
    assert nb.refresh(z) is not None and nb.builds == 2 and nb.n_extra == 0  # plain: rebuild


def test_patch_gives_way_to_a_build():
    """Too many movers, or one that moved too far, or a still-valid list: no patch."""
    from mfsim.solvers.neighbours import SortedNeighbourList

    rng = np.random.default_rng(5)
    x = rng.uniform(0.0, 7.0, (2000, 3))
    nb = SortedNeighbourList(h=1.0, skin=0.2)
    nb.refresh(x)
    assert nb.refresh(x + 0.05, patch=True) is None and nb.builds == 1 and nb.patches == 0
    y = x.copy()
    y[:600] += 0.15  # 30 % of the particles are movers (over patch_max_fraction)
    assert nb.refresh(y, patch=True) is not None and nb.builds == 2
    y = nb._x_ref.copy()
    y[7, 0] += 1.1 * nb.patch_max_move  # beyond patch_max_move h
    assert nb.refresh(y, patch=True) is not None and nb.builds == 3 and nb.patches == 0
    y = nb._x_ref.copy()
    y[7, 0] += 0.9 * nb.patch_max_move  # within it: one far mover is patched
    assert nb.refresh(y, patch=True) is None and nb.builds == 3 and nb.patches == 1
    listed, extra = _pairs_within(y, 1.0, nb, True)
    want = brute_force_pairs(y, 1.0)
    assert (
        sorted(listed + extra) == sorted((i, j) for i in range(len(y)) for j in want[i] if j > i)
        and len(extra) > 10
    )


@pytest.mark.parametrize("d", [2, 3])
def test_patch_scans_as_far_as_the_movers_reach(d):
    """Two movers 1.85 apart at the build (cells 0 and 4 of 0.6: not listed) move 0.3 and
    0.6 towards each other: now 0.95 apart. The one that moved further reports the pair: its
    scan (around where it is now) must reach the other's build position 1.25 away, beyond
    h + skin/2 = 1.1 (what a non-mover needs) and within h + d = 1.6. From the other end
    (h + 0.3) it is out of reach, so a wrong choice of end misses it too. Mutation checked:
    a scan of h + skin/2, or reporting from the end that moved less, fails here."""
    from mfsim.solvers.neighbours import SortedNeighbourList

    filler = np.stack([np.linspace(0.0, 9.0, 40)] + [np.full(40, 6.0)] * (d - 1), -1)
    pair = np.zeros((2, d))
    pair[:, 0] = 0.59, 2.44
    x = np.concatenate([pair, filler])
    nb = SortedNeighbourList(h=1.0, skin=0.2)
    nb.cells_per_cutoff = 2  # the geometry above is laid out on cells of half the cutoff
    nb.refresh(x)
    assert nb.cell == pytest.approx(0.6)
    y = nb._x_ref.copy()
    a, b = (
        int(np.nonzero((np.abs(y[:, 0] - c) < 1e-12) & (y[:, -1] < 1.0))[0][0])
        for c in (0.59, 2.44)
    )
    y[a, 0] += 0.3
    y[b, 0] -= 0.6
    assert nb.refresh(y, patch=True) is None and nb.patches == 1
    listed, extra = _pairs_within(y, 1.0, nb, True)
    assert extra == [(min(a, b), max(a, b))]


def test_slab_edges_are_thick_balanced_and_count_only_layers():
    """Slabs of at least `thick` layers, covering all layers in order; their number depends
    on the layer count alone (4 up to 7 possible slabs, then multiples of 8); with uneven
    work the cuts follow the work (each slab within one layer's work of the ideal share)."""
    from mfsim.solvers.neighbours import slab_edges

    rng = np.random.default_rng(3)
    for n_layers in range(0, 70):
        for thick in (2, 4):
            work = rng.integers(0, 50, n_layers)
            work[rng.random(n_layers) < 0.2] = 0  # empty layers
            e = slab_edges(work, thick)
            assert e[0] == 0 and e[-1] == n_layers and np.all(np.diff(e) >= 0)
            if n_layers >= thick:
                assert np.diff(e).min() >= thick
            p_max = max(n_layers // thick, 1)
            p = len(e) - 1
            assert p == (p_max if p_max < 4 else 4 if p_max < 8 else p)
            if p_max >= 8:
                assert p % 8 == 0 and 8 <= p <= max(8, 3 * p_max // 4)
            assert np.array_equal(e, slab_edges(work.copy(), thick))  # no state
    # uneven work: one dense half; equal shares, not equal thickness
    work = np.r_[np.full(40, 10), np.full(40, 1)]
    e = slab_edges(work, 4)
    shares = np.add.reduceat(work, e[:-1])
    assert len(e) - 1 == 8 and shares.max() - shares.min() <= 10
    assert np.diff(e)[0] < np.diff(e)[-1]


def test_slab_schedule_runs_every_slab_once_balanced_by_work():
    """LPT by work: each parity's slabs exactly once, spread over the tasks so the fullest
    task carries at most the ideal share plus one slab; one task runs them all in order."""
    from mfsim.solvers.neighbours import slab_schedule

    work = np.array([163, 179, 229, 177, 181, 178, 224, 184, 178, 180, 179, 226, 183, 178, 29])
    for tasks in (1, 2, 3, 8, 20):
        sch = slab_schedule(work, tasks)
        assert sch.shape[:2] == (2, tasks)
        for parity in range(2):
            lanes = [[int(s) for s in row if s >= 0] for row in sch[parity]]
            assert sorted(s for lane in lanes for s in lane) == list(range(parity, 15, 2))
            assert all(lane == sorted(lane) for lane in lanes)
            load = [int(work[lane].sum()) for lane in lanes]
            mine = work[parity::2]
            assert max(load) <= mine.sum() / tasks + mine.max()
    even = slab_schedule(work, 2)[0]
    assert max(int(work[[s for s in row if s >= 0]].sum()) for row in even) <= 760  # by count: 797
    np.testing.assert_array_equal(slab_schedule(work, 1)[1, 0, :7], np.arange(1, 15, 2))


@pytest.mark.parametrize("d", [2, 3])
def test_warm_up_takes_the_patch_path(d, monkeypatch):
    """warm_up compiles the patch kernels (a run may need its first patch late, in its timed
    part) by taking that path once on a throwaway list; the list itself is untouched."""
    from mfsim.solvers.neighbours import lists

    called = []
    real = lists.patch_pairs
    monkeypatch.setattr(lists, "patch_pairs", lambda *a: called.append(1) or real(*a))
    nb = lists.SortedNeighbourList(h=1.0, skin=0.1)
    nb.warm_up(d)
    assert called and nb.builds == 0 and nb.patches == 0


@pytest.mark.parametrize("sorted_lists", [False, True])
@pytest.mark.parametrize("d", [2, 3])
def test_rows_cut_to_h_are_the_listed_pairs_within_h_in_order(d, sorted_lists):
    """cut_near keeps, for each i and in row order, exactly the listed j > i now closer than
    h (brute force at the moved positions), in the rows' own slots; the impulse kernels then
    give bit for bit what they give on the full rows."""
    from mfsim.solvers import ddr_kernels as K
    from mfsim.solvers import ddr_kernels_3d as K3
    from mfsim.solvers.neighbours import SortedNeighbourList

    rng = np.random.default_rng(70 + d)
    n = 1500 if d == 3 else 800
    x = rng.uniform(0.0, 6.0 if d == 3 else 14.0, (n, d))
    nb = SortedNeighbourList(1.0, 0.3) if sorted_lists else NeighbourList(1.0, 0.3)
    nb.refresh(x)
    y = x + rng.uniform(-0.07, 0.07, x.shape)  # within half the skin: the lists still hold
    assert nb.refresh(y) in (None, False)
    nb.cut_near(y)
    want = brute_force_pairs(y, 1.0)
    kept = 0
    for i in range(n):
        row = list(nb.near_indices[nb.upper[i] : nb.near_ends[i + 1]])
        assert row == [j for j in want[i] if j > i], f"row {i}"
        kept += len(row)
    listed = int(sum(nb.offsets[i + 1] - nb.upper[i] for i in range(n)))
    assert 0 < kept < 0.9 * listed  # the skin's entries were there, and were cut

    labels = rng.integers(0, 2, n).astype(np.int32)
    v = rng.normal(0.0, 0.3, (n, d))
    alpha, beta = np.array([0.5, 0.2]), np.array([0.1, 0.3])
    kint = np.array([[0.3, 0.2], [0.2, 0.4]])
    kern = K3 if d == 3 else K
    for name, args in (
        ("viscosity_impulses", (labels, alpha, beta)),
        ("interface_impulses", (labels, kint)),
    ):
        f = getattr(kern, name)
        full, cut = v.copy(), v.copy()
        f(y, full, *args, 1.0, 0.2, nb.offsets, nb.indices, nb.upper, 0, n)
        f(y, cut, *args, 1.0, 0.2, nb.near_ends, nb.near_indices, nb.upper, 0, n)
        assert np.array_equal(full, cut), name
        assert not np.array_equal(full, v)


def test_permute_state_permutes_every_array_like_fancy_indexing():
    from mfsim.solvers.neighbours import permute_state

    rng = np.random.default_rng(5)
    n = 1000
    perm = rng.permutation(n)
    v, xp = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    labels, ids = rng.integers(0, 3, n).astype(np.int32), np.arange(n, dtype=np.int64)
    want = [a[perm].copy() for a in (v, xp, labels, ids)]
    v0 = v.copy()
    permute_state(
        perm,
        v,
        xp,
        labels,
        ids,
        np.empty_like(v),
        np.empty_like(xp),
        np.empty_like(labels),
        np.empty_like(ids),
        True,
    )
    for got, w in zip((v, xp, labels, ids), want):
        np.testing.assert_array_equal(got, w)
    # with_v False: v (dead before relaxation) stays as it is, the rest is permuted again
    want = [a[perm].copy() for a in (xp, labels, ids)]
    v1 = v0.copy()
    permute_state(
        perm,
        v0,
        xp,
        labels,
        ids,
        np.empty_like(v),
        np.empty_like(xp),
        np.empty_like(labels),
        np.empty_like(ids),
        False,
    )
    np.testing.assert_array_equal(v0, v1)
    for got, w in zip((xp, labels, ids), want):
        np.testing.assert_array_equal(got, w)


def test_seeding_order_inverts_the_permutation_and_rounds_like_astype():
    """Frames go out in seeding order: row ids[i] of the result is row i of the state, with
    float32 frames rounded as numpy's astype rounds (one pass, no inverse permutation)."""
    from mfsim.solvers.neighbours import seeding_order

    rng = np.random.default_rng(8)
    n = 1000
    ids = rng.permutation(n)
    x, v = rng.normal(size=(n, 3)) * 1e3, rng.normal(size=(n, 3))
    labels = rng.integers(0, 3, n).astype(np.int32)
    inv = np.empty(n, dtype=np.int64)
    inv[ids] = np.arange(n)
    for dt in (None, np.float32):
        got = seeding_order(ids, x, v, labels, dt)
        want = [x[inv], v[inv], labels[inv]]
        if dt is not None:
            want = [want[0].astype(dt), want[1].astype(dt), want[2]]
        for g, w in zip(got, want):
            assert g.dtype == w.dtype
            np.testing.assert_array_equal(g, w)


def test_displacements_and_movers_match_numpy():
    from mfsim.solvers.neighbours import displacements_sq

    rng = np.random.default_rng(6)
    for n in (0, 5, 1000):
        x_ref = rng.normal(size=(n, 3))
        x = x_ref + rng.normal(0.0, 0.05, (n, 3))
        out, movers = np.empty(n), np.full(n, -7, dtype=np.int64)
        lo, hi = np.full(3, 9.0), np.full(3, 9.0)
        m, k = displacements_sq(x, x_ref, out, 0.08**2, movers, lo, hi)
        if n:  # the bounds, as bounds() gives them
            np.testing.assert_array_equal(lo, x.min(axis=0))
            np.testing.assert_array_equal(hi, x.max(axis=0))
        else:
            assert np.all(lo == 9.0) and np.all(hi == 9.0)
        d2 = ((x - x_ref) ** 2).sum(axis=1)
        np.testing.assert_allclose(out, d2, rtol=1e-15)
        assert m == (d2.max() if n else 0.0)
        want = np.nonzero(out > 0.08**2)[0]
        assert k == len(want) and (n == 0 or k > 0)
        np.testing.assert_array_equal(movers[:k], want)


def test_sweep_regions_never_write_past_their_sink():
    """A sweep with too little room per particle (cap 1) overflows every chunk: it must report
    them all and write nothing past the last region's SINK slots (hits8 stores 8 at once)."""
    from mfsim.solvers import neighbours as N
    from mfsim.solvers.neighbours.sweeps import SINK

    rng = np.random.default_rng(10)
    x = rng.uniform(0.0, 3.0, (700, 3))
    nb = N.SortedNeighbourList(1.0, 0.1)
    nb.refresh(x)  # sorts x in place; the grid of that build
    start, sdims, lo, axes = nb._grid
    n, chunk, cap = len(x), 64, 1
    nch = (n + chunk - 1) // chunk
    r = nb.cells_per(3)
    reach = N.run_reach(3, r, nb.cell, nb.cutoff)
    key = np.empty(n, dtype=np.int64)
    N.cell_sort(
        x,
        lo,
        nb.cell,
        sdims[np.argsort(axes)],
        axes,
        np.empty(n, np.int64),
        key,
        np.empty_like(start),
        np.empty(n, np.int64),
    )
    size = nch * (chunk * cap + SINK)
    buf = np.full(size + 64, -5, dtype=np.int32)
    counts, rstart, need = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(nch, np.int64)
    bad = N.sorted_upper_3d(
        x, nb.cutoff, key, start, sdims, r, reach, chunk, cap, buf, counts, rstart, need
    )
    assert bad == nch and np.all(need > chunk * cap)
    assert np.all(buf[size:] == -5)
