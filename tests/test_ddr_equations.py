"""Hand-computed two- and three-particle cases for Sakamoto eqs. (1)-(8), kernel by kernel.

Numbers in comments are worked by hand from the equations in docs/method.md; the tests compare the
numba kernels against them.
"""

import math

import numpy as np
import pytest

from mfsim.solvers import ddr_kernels as K
from mfsim.solvers.neighbours import NeighbourList


def lists(x, h=1.0, skin=0.5):
    """CSR lists with a skin, so pairs that come within h during a pass are candidates."""
    nb = NeighbourList(h, skin)
    nb.build(np.ascontiguousarray(x, dtype=np.float64))
    return nb.offsets, nb.indices, nb.upper


# ---------------------------------------------------------------- relaxation, eqs. (1)-(4)
def test_two_particles_mixture_pressure_by_hand():
    """Two particles of different fluids, 0.5 apart: eq. (3) uses the *neighbours'* rest density.

    h = 1, k = 0.1, k_near = 0.2, dt = 0.5, rho0 = [4, 2], k_tension = [1, 2].
    Particle 0 (fluid 0) first: q = 0.5, (1-q)^2 = 0.25 = rho_0 (all of fluid 1),
    rho_near_0 = 0.125; sum_L rho^L rho0^L / rho = 0.25 * 2 / 0.25 = 2;
    P_0 = 1 * 0.1 * (0.25 - 2) = -0.175; P_near_0 = 1 * 0.2 * 0.125 = 0.025;
    D = 0.25 * (-0.175 * 0.5 + 0.025 * 0.25) = -0.0203125 along +x, so
    x_1 = 0.5 - 0.01015625 = 0.48984375 and x_0 = +0.01015625.
    Particle 1 (fluid 1) next, at r = 0.4796875: w = 0.5203125, rho_1 = w^2, mixture rest
    density = rho0[fluid 0] = 4, P_1 = 2 * 0.1 * (w^2 - 4), P_near_1 = 2 * 0.2 * w^3,
    D' = 0.25 (P_1 w + P_near_1 w^2) along n_10 = -x: x_0 moves by D'/2, x_1 by -D'/2.
    """
    x = np.array([[0.0, 0.0], [0.5, 0.0]])
    labels = np.array([0, 1], dtype=np.int32)
    off, idx, _ = lists(x)
    rho0 = np.array([4.0, 2.0])
    kt = np.array([1.0, 2.0])
    K.relax_multi(x, labels, rho0, kt, 0.1, 0.2, 1.0, 0.5, off, idx, 0, len(x))

    x0, x1 = 0.01015625, 0.48984375  # after particle 0
    w = 1.0 - (x1 - x0)
    p1 = 2 * 0.1 * (w * w - 4.0)
    pn1 = 2 * 0.2 * w**3
    d = 0.25 * (p1 * w + pn1 * w * w)  # along n_10 = -x
    x0 -= 0.5 * d  # neighbour j = 0 moves by +D/2 along -x
    x1 += 0.5 * d
    assert x[0, 0] == pytest.approx(x0, abs=1e-15)
    assert x[1, 0] == pytest.approx(x1, abs=1e-15)
    assert x[0, 1] == 0.0 and x[1, 1] == 0.0
    # both pressures negative (under-dense pair): the particles pulled together
    assert x[1, 0] - x[0, 0] < 0.5


def test_three_particles_per_label_sums(relax_oracle):
    """Eq. (1)-(3) with three labels: rho_i^L summed per label, then the weighted rest density.

    Particle 0 at the origin, 1 (fluid 1) at (0.5, 0), 2 (fluid 2) at (0, 0.6); 1 and 2 are
    0.781 apart (neighbours too). For particle 0 (processed first):
    rho^1 = 0.5^2 = 0.25, rho^2 = 0.4^2 = 0.16, rho = 0.41, rho_near = 0.125 + 0.064 = 0.189,
    sum_L rho^L rho0^L / rho = (0.25 * 6 + 0.16 * 1) / 0.41 = 1.66 / 0.41 = 4.04878...
    P_0 = 1 * k (0.41 - 4.04878) = -0.363878 (k = 0.1), P_near_0 = 0.2 * 0.189 = 0.0378.
    Particle 1 then moves by D/2 = dt^2/2 (P w + Pn w^2) along +x with w = 0.5, dt = 1:
    0.5 * (-0.181939 + 0.00945) = -0.0862446; particle 2 by 0.5 (P 0.4 + Pn 0.16) along +y.
    """
    x = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.6]])
    labels = np.array([0, 1, 2], dtype=np.int32)
    rho0 = np.array([3.0, 6.0, 1.0])
    kt = np.ones(3)
    k, kn = 0.1, 0.2
    p0 = k * (0.41 - 1.66 / 0.41)
    pn0 = kn * 0.189
    assert p0 == pytest.approx(-0.36387804878, rel=1e-10)
    d1 = 0.5 * (p0 * 0.5 + pn0 * 0.25)
    d2 = 0.5 * (p0 * 0.4 + pn0 * 0.16)
    assert d1 == pytest.approx(-0.0862445122, rel=1e-9)

    off, idx, _ = lists(x)
    xs = x.copy()
    K.relax_multi(xs, labels, rho0, kt, k, kn, 1.0, 1.0, off, idx, 0, len(x))
    ref = relax_oracle(x.copy(), labels, rho0, kt, k, kn, 1.0, 1.0)
    np.testing.assert_allclose(xs, ref, rtol=0, atol=1e-14)

    # the first particle's pushes alone, from the oracle run stopped after i = 0
    first = relax_oracle(x.copy(), labels, rho0, kt, k, kn, 1.0, 1.0, stop_after=1)
    assert first[1, 0] == pytest.approx(0.5 + d1, abs=1e-14)
    assert first[2, 1] == pytest.approx(0.6 + d2, abs=1e-14)
    assert first[0, 0] == pytest.approx(-d1, abs=1e-14)
    assert first[0, 1] == pytest.approx(-d2, abs=1e-14)


@pytest.mark.parametrize("d", [2, 3])
def test_multi_fluid_relaxation_matches_oracle(d, relax_oracle):
    rng = np.random.default_rng(10 + d)
    n = 70
    x = rng.uniform(0, 2.2, size=(n, d))
    labels = rng.integers(0, 3, n).astype(np.int32)
    rho0 = np.array([5.0, 3.0, 1.5])
    kt = np.array([1.0, 0.7, 1.3])
    off, idx, _ = lists(x)
    got = x.copy()
    K.relax_multi(got, labels, rho0, kt, 0.3, 0.6, 1.0, 0.2, off, idx, 0, n)
    ref = relax_oracle(x.copy(), labels, rho0, kt, 0.3, 0.6, 1.0, 0.2)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert np.abs(got - x).max() > 1e-4  # the case does move particles


def test_one_label_multi_kernel_equals_clavet_kernel():
    """Eq. (3) with one fluid is Clavet's P = k (rho - rho0): the two kernels agree."""
    rng = np.random.default_rng(5)
    x = rng.uniform(0, 2.0, size=(60, 3))
    off, idx, _ = lists(x)
    a, b = x.copy(), x.copy()
    K.relax_multi(
        a,
        np.zeros(60, np.int32),
        np.array([4.0]),
        np.array([1.0]),
        0.3,
        0.6,
        1.0,
        0.2,
        off,
        idx,
        0,
        len(x),
    )
    K.relax_single(b, 4.0, 0.3, 0.6, 1.0, 0.2, off, idx, 0, len(x))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13)


# ---------------------------------------------------------------- interface, eqs. (5)-(6)
@pytest.mark.parametrize("same", [True, False])
def test_interface_impulse_sign(same):
    """Two particles 0.5 apart, k_interface = 0.3, dt = 0.5: |I| = 0.3 * 0.5 * 0.5 = 0.075,
    split in halves; like labels attract (v_0 towards 1), unlike repel."""
    x = np.array([[0.0, 0.0], [0.5, 0.0]])
    v = np.zeros((2, 2))
    labels = np.array([0, 0 if same else 1], dtype=np.int32)
    kint = np.full((2, 2), 0.3)
    off, idx, up = lists(x)
    K.interface_impulses(x, v, labels, kint, 1.0, 0.5, off, idx, up, 0, len(x))
    s = 1.0 if same else -1.0
    np.testing.assert_allclose(v, [[s * 0.0375, 0.0], [-s * 0.0375, 0.0]], atol=1e-16)


def test_interface_per_pair_table_and_cohesion_kernel():
    x = np.array([[0.0, 0.0], [0.4, 0.0], [0.0, 0.7]])
    labels = np.array([0, 1, 1], dtype=np.int32)
    kint = np.array([[0.0, 0.2], [0.2, 0.5]])
    v = np.zeros((3, 2))
    off, idx, up = lists(x)
    K.interface_impulses(x, v, labels, kint, 1.0, 1.0, off, idx, up, 0, len(x))
    # pair (0,1): unlike, 0.2 * 0.6 = 0.12 repulsion; pair (0,2): unlike, 0.2 * 0.3 = 0.06;
    # pair (1,2): like, 0.5 * (1 - 0.80623) = 0.096885 attraction along (-0.4, 0.7)/0.80623
    r12 = math.hypot(0.4, 0.7)
    a12 = 0.5 * 0.5 * (1 - r12) / r12
    np.testing.assert_allclose(v[0], [-0.06, -0.03], atol=1e-15)
    np.testing.assert_allclose(v[1], [0.06 + a12 * -0.4, a12 * 0.7], atol=1e-15)
    np.testing.assert_allclose(v[2], [-a12 * -0.4, 0.03 - a12 * 0.7], atol=1e-15)

    v1 = np.zeros((3, 2))
    K.cohesion_impulses(x, v1, 0.5, 1.0, 1.0, off, idx, up, 0, len(x))
    v2 = np.zeros((3, 2))
    K.interface_impulses(
        x, v2, np.zeros(3, np.int32), np.full((1, 1), 0.5), 1.0, 1.0, off, idx, up, 0, 3
    )
    np.testing.assert_allclose(v1, v2, rtol=0, atol=1e-16)


# ---------------------------------------------------------------- viscosity, eqs. (7)-(8)
def test_viscosity_acts_only_when_approaching():
    """alpha = [0.2, 0.4], beta = [0.1, 0.3], q = 0.5, dt = 0.5, v_0 = (0.1, 0) towards 1:
    u = 0.1, I = (0.3 * 0.1 + 0.2 * 0.01) * 0.5 * 0.5 = 0.008; v_0 -= 0.004, v_1 += 0.004."""
    x = np.array([[0.0, 0.0], [0.5, 0.0]])
    labels = np.array([0, 1], dtype=np.int32)
    alpha, beta = np.array([0.2, 0.4]), np.array([0.1, 0.3])
    off, idx, up = lists(x)
    v = np.array([[0.1, 0.0], [0.0, 0.0]])
    K.viscosity_impulses(x, v, labels, alpha, beta, 1.0, 0.5, off, idx, up, 0, len(x))
    np.testing.assert_allclose(v, [[0.096, 0.0], [0.004, 0.0]], atol=1e-16)
    v = np.array([[-0.1, 0.0], [0.0, 0.0]])  # separating: u < 0, untouched
    K.viscosity_impulses(x, v, labels, alpha, beta, 1.0, 0.5, off, idx, up, 0, len(x))
    np.testing.assert_array_equal(v, [[-0.1, 0.0], [0.0, 0.0]])
    v = np.array([[0.0, 0.2], [0.0, 0.0]])  # sliding past: u = 0, untouched
    K.viscosity_impulses(x, v, labels, alpha, beta, 1.0, 0.5, off, idx, up, 0, len(x))
    np.testing.assert_array_equal(v, [[0.0, 0.2], [0.0, 0.0]])


def test_viscosity_three_particles_sequential():
    """Pairs run in sequence, each seeing earlier updates: (0,1) then (1,2) ((0,2) is at r = h).

    One fluid, alpha = 1, beta = 0, dt = 1, h = 1, x = 0, 0.5, 1.0, v = 0.1, 0, -0.1:
    pair (0,1): u = 0.1, I = 0.1 * 0.5 = 0.05: v_0 = 0.075, v_1 = 0.025;
    pair (1,2): u = 0.025 + 0.1 = 0.125, I = 0.0625: v_1 = -0.00625, v_2 = -0.06875.
    """
    x = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    v = np.array([[0.1, 0.0], [0.0, 0.0], [-0.1, 0.0]])
    off, idx, up = lists(x)
    K.viscosity_impulses_single(x, v, 1.0, 0.0, 1.0, 1.0, off, idx, up, 0, len(x))
    np.testing.assert_allclose(v[:, 0], [0.075, -0.00625, -0.06875], atol=1e-16)
    w = np.array([[0.1, 0.0], [0.0, 0.0], [-0.1, 0.0]])
    K.viscosity_impulses(
        x,
        w,
        np.zeros(3, np.int32),
        np.array([1.0]),
        np.array([0.0]),
        1.0,
        1.0,
        off,
        idx,
        up,
        0,
        len(x),
    )
    np.testing.assert_array_equal(v, w)


# ---------------------------------------------------------------- gravity and walls
def test_gravity_per_fluid_and_walls():
    v = np.zeros((2, 2))
    grav = np.array([[0.0, -1.0], [0.0, -0.25]])
    K.apply_gravity(v, np.array([0, 1], np.int32), grav, 0.5)
    np.testing.assert_array_equal(v, [[0.0, -0.5], [0.0, -0.125]])
    x = np.array([[-0.1, 0.5], [0.5, 2.3]])
    K.box_walls(x, np.zeros(2), np.array([1.0, 2.0]))
    np.testing.assert_array_equal(x, [[0.0, 0.5], [0.5, 2.0]])
