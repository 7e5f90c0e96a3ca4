"""The parallel order: slab sweeps equal a plain sweep in the same order, for any thread count."""

import math

import numba
import numpy as np
import pytest

from mfsim.scene import build_arrays
from mfsim.solvers import DDRSolver
from mfsim.solvers import ddr_kernels as K


def slab_order(slabs):
    """Particle visiting order of a slab sweep: every even slab, then every odd one."""
    m = len(slabs) - 1
    return [
        i for parity in (0, 1) for s in range(parity, m, 2) for i in range(slabs[s], slabs[s + 1])
    ]


def relax_in_order(oracle, x, labels, rho0, kt, k, kn, h, dt, order):
    """The relaxation oracle (conftest's relax_oracle), visiting particles in a given order."""
    perm = np.asarray(order)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    xs = oracle(x[perm].copy(), labels[perm], rho0, kt, k, kn, h, dt)
    return xs[inv]


def viscosity_in_order(x, v, labels, alpha, beta, h, dt, order):
    """Eqs. (7)-(8) pair by pair: i in the given order, then j > i ascending (brute force)."""
    n = len(x)
    for i in order:
        for j in range(i + 1, n):
            r = math.dist(x[i], x[j])
            if r < h:
                n_ij = (x[j] - x[i]) / r
                u = float(np.dot(v[i] - v[j], n_ij))
                if u > 0:
                    li, lj = labels[i], labels[j]
                    imp = (
                        dt
                        * (1 - r / h)
                        * ((alpha[li] + alpha[lj]) / 2 * u + (beta[li] + beta[lj]) / 2 * u * u)
                        * n_ij
                    )
                    v[i] -= imp / 2
                    v[j] += imp / 2
    return v


@pytest.mark.parametrize("d", [2, 3])
def test_slab_passes_equal_a_plain_sweep_in_slab_order(d, two_fluid_scene, relax_oracle):
    solver = DDRSolver(build_arrays(two_fluid_scene(d)))
    a = solver.arrays
    solver._refresh()  # sorts the particles and builds lists and slabs
    nb = solver.neighbours
    order = slab_order(nb.slabs)
    assert sorted(order) == list(range(a.n)) and len(nb.slabs) - 1 >= 3

    x0, v0, lab = solver.x.copy(), solver.v.copy(), solver.labels.copy()
    K.viscosity_impulses_slabs(
        solver.x,
        solver.v,
        lab,
        a.viscosity,
        a.quadratic_viscosity,
        a.h,
        a.dt,
        nb.offsets,
        nb.indices,
        nb.upper,
        nb.slabs,
        nb.tasks,
    )
    ref_v = viscosity_in_order(
        x0, v0.copy(), lab, a.viscosity, a.quadratic_viscosity, a.h, a.dt, order
    )
    np.testing.assert_allclose(solver.v, ref_v, rtol=0, atol=1e-14)

    x = x0 + 0.05 * np.sin(np.arange(x0.size)).reshape(x0.shape)  # off the lattice
    got = x.copy()
    K.relax_multi_slabs(
        got,
        lab,
        a.rest_density,
        a.tension,
        a.stiffness,
        a.near_stiffness,
        a.h,
        a.dt,
        nb.offsets,
        nb.indices,
        nb.slabs,
        nb.tasks,
    )
    ref = relax_in_order(
        relax_oracle,
        x.copy(),
        lab,
        a.rest_density,
        a.tension,
        a.stiffness,
        a.near_stiffness,
        a.h,
        a.dt,
        order,
    )
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert np.abs(got - x).max() > 1e-4


def patching_solver(make_scene, two_fluid_scene, skin=0.02):
    """The 3D scene with a thin skin and patches allowed for any number of movers: patches
    that find missing pairs happen every few steps (with the default skin and limits they are
    rare in a scene this small and calm)."""
    d = two_fluid_scene(3).model_dump(mode="json")
    d["simulation"]["neighbour_skin"] = skin
    solver = DDRSolver(build_arrays(make_scene(d)))
    solver.neighbours.patch_max_fraction = 1.0
    return solver


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
@pytest.mark.parametrize("patching", [False, True])
def test_one_and_two_threads_give_bit_identical_frames(make_scene, patching, two_fluid_scene):
    frames, solvers = {}, {}
    for threads in (1, 2):
        numba.set_num_threads(threads)
        try:
            solver = (
                patching_solver(make_scene, two_fluid_scene)
                if patching
                else DDRSolver(build_arrays(two_fluid_scene(3)))
            )
            out = []
            for _ in range(30):
                solver.step()
                out.append(np.concatenate([a.ravel() for a in solver.frame_arrays()[:2]]))
            frames[threads], solvers[threads] = out, solver
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for k, (a, b) in enumerate(zip(frames[1], frames[2])):
        assert np.array_equal(a, b), f"step {k + 1}"
    if patching:  # the pairs found by patches were part of it
        assert solvers[2].neighbours.patched_pairs > 20


def test_resume_is_bit_identical_across_patches_with_missing_pairs(make_scene, two_fluid_scene):
    """A checkpoint taken just before a step whose impulse passes take patched pairs: a fresh
    solver restored from it gives the uninterrupted run's next five steps bit for bit."""
    ref = patching_solver(make_scene, two_fluid_scene)
    states, frames, found = {}, {}, []
    for k in range(1, 31):
        states[k - 1] = ref.state()
        before = ref.neighbours.patched_pairs
        ref.step()
        frames[k] = tuple(np.array(u) for u in ref.frame_arrays()[:2])
        if ref.neighbours.patched_pairs > before:
            found.append(k)
    assert len(found) >= 3
    for k in [f for f in found if f + 4 <= 30][:3]:
        solver = patching_solver(make_scene, two_fluid_scene)
        solver.set_state(states[k - 1])
        for j in range(5):
            solver.step()
            for u, w in zip(solver.frame_arrays()[:2], frames[k + j]):
                assert np.array_equal(u, w), (k, j)


def test_patched_impulse_pass_equals_one_over_rebuilt_lists(make_scene, two_fluid_scene):
    """Before the impulse passes, a few particles past half the skin get their missing pairs
    (a patch) instead of a rebuild. The interface impulses do not depend on the order of the
    pairs, so the patched pass and the pass over freshly rebuilt lists agree to rounding; the
    pass without the extra pairs does not (they matter)."""
    d = two_fluid_scene(3).model_dump(mode="json")
    d["simulation"]["neighbour_skin"] = 0.05  # thin: pairs the lists lack are common
    sc = make_scene(d)
    ref = DDRSolver(build_arrays(sc))
    for _ in range(60):
        st = ref.state()
        patched = DDRSolver(build_arrays(sc))
        patched.set_state(st)
        patched.neighbours.patch_max_fraction = 1.0  # patch however many moved
        gravity, refresh, interface = patched.plan[:3]
        assert (refresh.name, interface.name) == ("neighbours", "interface")
        gravity.run()
        refresh.run()
        if patched.neighbours.n_extra > 0:
            break
        ref.step()
    else:
        pytest.fail("no step needed a patch")
    nb = patched.neighbours
    assert nb.builds == 1 and nb.patches == 1  # the lists of the checkpoint, kept
    v_lists = patched.v.copy()
    a = patched.arrays
    K.interface_impulses_slabs(
        patched.x,
        v_lists,
        patched.labels,
        a.interface,
        a.h,
        a.dt,  # listed
        nb.offsets,
        nb.indices,
        nb.upper,
        nb.slabs,
        nb.tasks,
    )  # pairs only
    interface.run()
    rebuilt = DDRSolver(build_arrays(sc))
    rebuilt.set_state(st)
    rebuilt.neighbours.patch_max_fraction = 0.0  # any mover: rebuild
    for p in rebuilt.plan[:3]:
        p.run()
    assert rebuilt.neighbours.builds == 2 and rebuilt.neighbours.n_extra == 0
    got, want = patched.frame_arrays()[1], rebuilt.frame_arrays()[1]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    inv = np.argsort(patched.ids)
    assert np.abs(v_lists[inv] - want).max() > 1e-6


def test_frames_are_in_seeding_order(two_fluid_scene):
    solver = DDRSolver(build_arrays(two_fluid_scene(2)))
    labels0 = solver.labels.copy()
    for _ in range(5):
        solver.step()
    assert not np.array_equal(solver.ids, np.arange(len(solver.ids)))  # re-sorted inside
    x, v, lab = solver.frame_arrays()
    np.testing.assert_array_equal(lab, labels0)
    np.testing.assert_array_equal(x[solver.ids], solver.x)


def test_steps_allocate_no_particle_sized_arrays(make_scene, monkeypatch):
    """After warm_up, stepping (list builds and patches included) compiles nothing and
    allocates nothing near the size of a per-particle array, except where a reused work array
    grows (by a quarter at least, so rarely): numpy and Python allocations are traced per step
    (tracemalloc does not see arrays numba allocates inside kernels; those are small row
    buffers), and every step without a growth peaks under n bytes, less than one (n,) bool."""
    import tracemalloc

    from mfsim.solvers import ddr_kernels_3d as K3
    from mfsim.solvers.neighbours import (
        SortedNeighbourList,
        cut,
        grid,
        lists,
        patching,
        permutations,
        slabs,
        sweeps,
    )

    def signatures():
        return {
            (m.__name__, k): len(f.signatures)
            for m in (K, K3, cut, grid, lists, patching, permutations, slabs, sweeps)
            for k, f in vars(m).items()
            if hasattr(f, "signatures")
        }

    sc = make_scene(
        {
            "simulation": {
                "dimensions": 3,
                "dt": 0.2,
                "gravity": [0.0, -0.1, 0.0],
                "order": "parallel",
                "neighbour_skin": 0.05,
            },
            "ddr": {"stiffness": 1.0, "near_stiffness": 2.5, "interface_strength": 0.1},
            "domain": {"min": [0.0] * 3, "max": [20.0, 20.0, 20.0]},
            "fluids": [
                {"name": "a", "rest_density": 3.0, "viscosity": 0.05},
                {"name": "b", "rest_density": 2.0, "viscosity": 0.05},
            ],
            "blocks": [
                {"fluid": "a", "min": [0.0, 0.0, 0.0], "max": [20.0, 7.0, 20.0], "jitter": 0.05},
                {"fluid": "b", "min": [0.0, 7.0, 0.0], "max": [20.0, 12.0, 20.0], "jitter": 0.05},
            ],
        }
    )
    grew = []
    real = SortedNeighbourList._buffer

    def buffer(self, name, size, dtype):
        old = self._buffers.get(name)
        out = real(self, name, size, dtype)
        if out is not old:
            grew.append(name)
        return out

    monkeypatch.setattr(SortedNeighbourList, "_buffer", buffer)
    solver = DDRSolver(build_arrays(sc))
    n = solver.arrays.n
    assert n > 30_000
    solver.warm_up()  # as mfsim run does: nothing may compile inside the loop either
    compiled = signatures()
    for _ in range(8):
        solver.step()
    nb = solver.neighbours
    b0, p0 = nb.builds, nb.patches
    held = ("indices", "offsets", "upper", "_tmp", "_x_ref", "extra_offsets")
    quiet, growing = [], 0
    tracemalloc.start()
    try:
        for _ in range(20):
            grew.clear()
            ids = [id(getattr(nb, a)) for a in held]
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
            solver.step()
            peak = tracemalloc.get_traced_memory()[1] - base
            if grew or ids != [id(getattr(nb, a)) for a in held]:
                growing += 1
            else:
                quiet.append(peak)
    finally:
        tracemalloc.stop()
    assert nb.builds - b0 >= 10 and nb.patches - p0 >= 5  # both paths ran
    assert signatures() == compiled  # warm_up compiled all: nothing compiled in the steps
    assert growing <= 6 and max(quiet) < n, (growing, max(quiet), n)  # not even an (n,) bool


@pytest.mark.parametrize("patching", [False, True])
def test_impulse_passes_on_cut_rows_equal_full_rows(make_scene, patching, two_fluid_scene):
    """The solver's own steps (slab drivers, patched pairs) with the impulse passes on rows cut
    to h give the frames they give on the full rows, bit for bit."""

    def run(cut):
        solver = (
            patching_solver(make_scene, two_fluid_scene)
            if patching
            else DDRSolver(build_arrays(two_fluid_scene(3)))
        )
        nb = solver.neighbours
        if not cut:  # the "cut" rows are the full rows: what the passes took before the cut

            def full_rows(x):
                nb.near_ends, nb.near_indices = nb.offsets, nb.indices

            nb.cut_near = full_rows
        out = []
        for _ in range(25):
            solver.step()
            out.append(np.concatenate([a.ravel() for a in solver.frame_arrays()[:2]]))
        return out, solver

    (cut, s_cut), (full, _) = run(True), run(False)
    for k, (a, b) in enumerate(zip(cut, full)):
        assert np.array_equal(a, b), f"step {k + 1}"
    nb = s_cut.neighbours
    assert nb.near_ends[-1] < nb.offsets[-1]  # entries were cut
    if patching:
        assert nb.patched_pairs > 10


_THREADS_SCRIPT = """
import hashlib, json, sys
import numba
import numpy as np
from mfsim.config import scene_from_dict
from mfsim.scene import build_arrays
from mfsim.solvers import DDRSolver
scene = scene_from_dict(json.loads(sys.argv[1]), "threads")
out = {}
for threads in (1, 3, 4):
    numba.set_num_threads(threads)
    solver = DDRSolver(build_arrays(scene))
    digest = hashlib.sha256()
    for _ in range(20):
        solver.step()
        for a in solver.frame_arrays()[:2]:
            digest.update(np.ascontiguousarray(a).tobytes())
    nb = solver.neighbours
    out[threads] = [digest.hexdigest(), len(nb.slabs) - 1, int(nb.tasks.shape[1])]
print(json.dumps(out))
"""


def test_one_three_and_four_threads_give_bit_identical_frames(two_fluid_scene):
    """Frames do not depend on the thread count beyond the two this machine has: a subprocess
    with NUMBA_NUM_THREADS=4 (oversubscribed is fine) steps a scene long enough for 8 slabs
    at 1, 3 and 4 threads, where the slab schedule gives 1, 3 and 4 lanes (3 leaves a lane
    short: uneven lanes)."""
    import json
    import os
    import subprocess
    import sys

    d = two_fluid_scene(3).model_dump(mode="json")
    d["domain"]["max"] = [24.0, 6.0, 3.0]
    d["blocks"][0]["max"] = [24.0, 3.0, 3.0]
    env = dict(os.environ, NUMBA_NUM_THREADS="4")  # NUMBA_CACHE_DIR: the session's, shared
    res = subprocess.run(
        [sys.executable, "-c", _THREADS_SCRIPT, json.dumps(d)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert {k: v[2] for k, v in out.items()} == {"1": 1, "3": 3, "4": 4}  # lanes per parity
    assert out["4"][1] >= 8  # slabs: each parity has 4 or more, so 4 lanes all get work
    assert out["1"][0] == out["3"][0] == out["4"][0]


@pytest.mark.parametrize("d", [2, 3])
def test_velocities_left_unsorted_before_relaxation_change_nothing(d, two_fluid_scene):
    """The refresh before relaxation does not re-sort v (dead there: the velocity pass sets it
    from x and x_prev). The same steps with v re-sorted give the same frames bit for bit, and
    the lists were rebuilt there (so the shortcut was taken)."""
    a = build_arrays(two_fluid_scene(d))
    plain, resorted = DDRSolver(a), DDRSolver(a)
    k = [i for i, p in enumerate(resorted.plan) if p.name == "neighbours"][-1]
    resorted.plan[k].run = lambda: resorted._refresh(v_live=True)
    for _ in range(12):
        plain.step()
        resorted.step()
    assert plain.neighbours.builds > 2
    for u, w in zip(plain.frame_arrays(), resorted.frame_arrays()):
        np.testing.assert_array_equal(u, w)
