"""The 3D pair kernels give exactly what the dimension-generic reference kernels give.

:mod:`mfsim.solvers.ddr_kernels_3d` promises the same visiting order and the same arithmetic
in the same order, so the comparison is bit for bit (``assert_array_equal``), on random
clustered 3D particles with several fluids, coincident pairs, and candidates beyond h (the
skin), both over plain index ranges and through the slab drivers.
"""

import numpy as np
import pytest

from mfsim.solvers import ddr_kernels as K
from mfsim.solvers import ddr_kernels_3d as K3
from mfsim.solvers.neighbours import NeighbourList, SortedNeighbourList


def scene(seed, n=700, sorted_lists=False, extent=(4.0, 4.0, 4.0)):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, extent, size=(n, 3))
    x[:40] = x[40:80] + rng.normal(0.0, 0.05, (40, 3))  # a dense clump
    x[5] = x[6]  # one coincident pair
    v = rng.normal(0.0, 0.3, size=(n, 3))
    labels = rng.integers(0, 3, n).astype(np.int32)
    nb = (SortedNeighbourList if sorted_lists else NeighbourList)(1.0, 0.3)
    if sorted_lists:
        perm = nb.refresh(x)
        v, labels = v[perm].copy(), labels[perm].copy()
    else:
        nb.build(x)
    return x, v, labels, nb


FLUIDS = dict(
    rho0=np.array([4.0, 2.5, 1.0]),
    kt=np.array([1.0, 0.7, 1.3]),
    kint=np.array([[0.3, 0.2, 0.1], [0.2, 0.5, 0.4], [0.1, 0.4, 0.2]]),
    alpha=np.array([0.2, 0.4, 0.1]),
    beta=np.array([0.1, 0.3, 0.0]),
)


def impulse_calls(x, labels, nb, f=FLUIDS, h=1.0):
    """(name, args before the lists) of every impulse kernel."""
    return [
        ("interface_impulses", (labels, f["kint"], h, 0.05)),
        ("cohesion_impulses", (0.4, h, 0.05)),
        ("viscosity_impulses", (labels, f["alpha"], f["beta"], h, 0.05)),
        ("viscosity_impulses_single", (0.3, 0.2, h, 0.05)),
    ]


def relax_calls(labels, f=FLUIDS, h=1.0):
    return [
        ("relax_multi", (labels, f["rho0"], f["kt"], 0.3, 0.6, h, 0.2)),
        ("relax_single", (4.0, 0.3, 0.6, h, 0.2)),
    ]


# h = 0.7: not a power of two, so r * (1/h) differs from r / h in the last bit for some r:
# both forms must take the same one
@pytest.mark.parametrize("seed,h", [(0, 1.0), (1, 1.0), (2, 0.7)])
def test_impulses_equal_the_generic_kernels(seed, h):
    x, v, labels, nb = scene(seed)
    for name, args in impulse_calls(x, labels, nb, h=h):
        a, b = v.copy(), v.copy()
        getattr(K, name)(x, a, *args, nb.offsets, nb.indices, nb.upper, 0, len(x))
        getattr(K3, name)(x, b, *args, nb.offsets, nb.indices, nb.upper, 0, len(x))
        assert np.abs(a - v).max() > 1e-3, name  # the pass did something
        np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("seed,h", [(0, 1.0), (1, 1.0), (2, 0.7)])
def test_relaxation_equals_the_generic_kernels(seed, h):
    x, _, labels, nb = scene(seed)
    for name, args in relax_calls(labels, h=h):
        a, b = x.copy(), x.copy()
        getattr(K, name)(a, *args, nb.offsets, nb.indices, 0, len(x))
        getattr(K3, name)(b, *args, nb.offsets, nb.indices, 0, len(x))
        assert np.abs(a - x).max() > 1e-3, name
        np.testing.assert_array_equal(a, b, err_msg=name)


def test_slab_drivers_equal_the_generic_ones():
    x, v, labels, nb = scene(3, n=1500, sorted_lists=True, extent=(14.0, 3.0, 3.0))
    assert len(nb.slabs) - 1 >= 3
    for name, args in impulse_calls(x, labels, nb):
        a, b = v.copy(), v.copy()
        lists = (nb.offsets, nb.indices, nb.upper, nb.slabs, nb.tasks)
        getattr(K, name + "_slabs")(x, a, *args, *lists)
        getattr(K3, name + "_slabs")(x, b, *args, *lists)
        np.testing.assert_array_equal(a, b, err_msg=name)
    for name, args in relax_calls(labels):
        a, b = x.copy(), x.copy()
        getattr(K, name + "_slabs")(a, *args, nb.offsets, nb.indices, nb.slabs, nb.tasks)
        getattr(K3, name + "_slabs")(b, *args, nb.offsets, nb.indices, nb.slabs, nb.tasks)
        np.testing.assert_array_equal(a, b, err_msg=name)


def test_two_slab_viscosity_equals_one_slab_after_the_other():
    """The interleaved viscosity kernels (two slabs of one parity at once, for the two
    independent chains) give exactly the two ranges run one after the other, whichever range
    is the longer; and the slab drivers, which pair a task's slabs, equal the generic ones
    with one task (two pairs a parity), two (a pair) and three (a pair or a slab alone)."""
    from mfsim.solvers.neighbours import slab_schedule

    x, v, labels, nb = scene(4, n=2400, sorted_lists=True, extent=(24.0, 3.0, 3.0))
    s = nb.slabs
    assert len(s) - 1 == 8
    f = FLUIDS
    calls = [
        ("viscosity_impulses", (labels, f["alpha"], f["beta"], 1.0, 0.05)),
        ("viscosity_impulses_single", (0.3, 0.2, 1.0, 0.05)),
    ]
    lists = (nb.offsets, nb.indices, nb.upper)
    zero = [i for i in range(s[2], s[3]) if nb.upper[i] == nb.offsets[i + 1]]  # rows, no pair
    assert zero
    # whole slabs (either one longer), an empty range, a one-row range, a range that starts
    # on a row without pairs, and a short range against a whole slab (a long tail)
    ranges = [
        ((s[0], s[1]), (s[2], s[3])),
        ((s[2], s[3]), (s[0], s[1])),
        ((s[1], s[2]), (s[3], s[4])),
        ((s[4], s[5]), (s[2], s[3])),
        ((s[0], s[0]), (s[2], s[3])),
        ((s[0], s[1]), (s[2], s[2])),
        ((s[0], s[0] + 1), (s[2], s[3])),
        ((zero[0], s[3]), (s[4], s[4] + 5)),
        ((s[4], s[4] + 40), (s[0], s[1])),
    ]
    for name, args in calls:
        for (a0, a1), (b0, b1) in ranges:
            a, b = v.copy(), v.copy()
            getattr(K3, name)(x, a, *args, *lists, a0, a1)
            getattr(K3, name)(x, a, *args, *lists, b0, b1)
            getattr(K3, name + "_two")(x, b, *args, *lists, a0, a1, b0, b1)
            np.testing.assert_array_equal(a, b, err_msg=f"{name} {a0}:{a1} {b0}:{b1}")
            for r0, r1 in ((a0, a1), (b0, b1)):  # each range did something (if it has pairs)
                if r1 - r0 > 1:
                    near = nb.indices[nb.upper[r0] : nb.offsets[r1]]
                    moved = np.abs(b[r0:r1] - v[r0:r1]).max() + np.abs(b[near] - v[near]).max()
                    assert moved > 1e-6, f"{name} {r0}:{r1}"
        work = np.diff(nb.offsets[s])
        for tasks in (1, 2, 3):
            sched = slab_schedule(work, tasks)
            a, b = v.copy(), v.copy()
            getattr(K, name + "_slabs")(x, a, *args, *lists, s, sched)
            getattr(K3, name + "_slabs")(x, b, *args, *lists, s, sched)
            np.testing.assert_array_equal(a, b, err_msg=f"{name} tasks={tasks}")
