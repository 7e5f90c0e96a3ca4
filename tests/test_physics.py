"""Outcomes the method must produce: layering by density, demixing, rising bubbles.

Test-sized 2D versions of the shipped scenes (same parameters as configs/, fewer particles).
Blocks are seeded near their rest density (2D lattice sums: spacing 0.35 -> 3.45,
0.37 -> 3.0, 0.5 -> 1.34), as a user should seed them.
"""

import numpy as np
import pytest

from mfsim.scene import build_arrays
from mfsim.solvers import DDRSolver
from mfsim.solvers.guards import Guard
from mfsim.solvers.neighbours import NeighbourList

DDR = {"stiffness": 1.0, "near_stiffness": 2.5, "interface_strength": 0.3}


def unlike_fraction(x, labels, h):
    """Fraction of neighbour pairs (r < h) whose particles belong to different fluids."""
    nb = NeighbourList(h, 0.0)
    nb.build(x)
    i = np.repeat(np.arange(len(x)), np.diff(nb.offsets))
    return float(np.mean(labels[i] != labels[nb.indices]))


def run(solver, steps):
    a = solver.arrays
    guard = Guard(
        solver.x, solver.v, solver.labels, a.gravity, a.domain_min, a.domain_max, a.h, a.dt
    )
    for s in range(1, steps + 1):
        solver.step()
        guard.check(solver.x, solver.v, s)


@pytest.mark.slow
def test_three_fluids_layer_by_density_and_demix(make_scene):
    """A fine checkerboard of three fluids (about 60 % unlike neighbour pairs at the start)
    settles within 400 steps into layers ordered by rest density, far less mixed."""
    names, rho = ["heavy", "mid", "light"], [3.0, 2.5, 2.0]
    blocks = []
    nb, w, ht = 15, 18.0 / 15, 15.0 / 15
    for a in range(nb):
        for b in range(nb):
            blocks.append(
                {
                    "fluid": names[(a + b) % 3],
                    "min": [1 + a * w, 0.5 + b * ht],
                    "max": [1 + (a + 1) * w, 0.5 + (b + 1) * ht],
                    "spacing": 0.35,
                    "jitter": 0.1,
                }
            )
    sc = make_scene(
        {
            "simulation": {"dimensions": 2, "dt": 0.2, "gravity": [0.0, -0.05]},
            "ddr": DDR,
            "domain": {"min": [0.0, 0.0], "max": [20.0, 30.0]},
            "fluids": [
                {"name": n, "rest_density": r, "viscosity": 1.0, "quadratic_viscosity": 0.1}
                for n, r in zip(names, rho)
            ],
            "blocks": blocks,
        }
    )
    solver = DDRSolver(build_arrays(sc))
    mixed0 = unlike_fraction(solver.x, solver.labels, 1.0)
    assert mixed0 > 0.5
    run(solver, 400)
    heights = [solver.x[solver.labels == k, 1].mean() for k in range(3)]
    assert heights[0] < heights[1] < heights[2], heights
    mixed = unlike_fraction(solver.x, solver.labels, 1.0)
    assert mixed < 0.5 * mixed0, (mixed0, mixed)


@pytest.mark.slow
def test_bubbles_rise_above_the_water(make_scene):
    sc = make_scene(
        {
            "simulation": {"dimensions": 2, "dt": 0.2, "gravity": [0.0, -0.05]},
            "ddr": DDR,
            "domain": {"min": [0.0, 0.0], "max": [12.0, 16.0]},
            "fluids": [
                {
                    "name": "water",
                    "rest_density": 3.0,
                    "viscosity": 0.5,
                    "quadratic_viscosity": 0.1,
                },
                {"name": "gas", "rest_density": 1.2, "viscosity": 0.1, "quadratic_viscosity": 0.1},
            ],
            "blocks": [
                {
                    "fluid": "water",
                    "min": [0.0, 0.0],
                    "max": [12.0, 10.0],
                    "spacing": 0.37,
                    "jitter": 0.05,
                },
                {
                    "fluid": "gas",
                    "shape": "sphere",
                    "center": [3.0, 2.5],
                    "radius": 1.5,
                    "spacing": 0.5,
                },
                {
                    "fluid": "gas",
                    "shape": "sphere",
                    "center": [8.0, 3.5],
                    "radius": 1.5,
                    "spacing": 0.5,
                },
            ],
        }
    )
    solver = DDRSolver(build_arrays(sc))
    gas = solver.labels == 1
    y0 = solver.x[gas, 1].mean()
    run(solver, 400)
    gas = solver.labels == 1  # the parallel order re-sorts particles: take labels afresh
    y_gas, y_water = solver.x[gas, 1].mean(), solver.x[~gas, 1].mean()
    assert y_gas > y0 + 3.0 and y_gas > y_water, (y0, y_gas, y_water)
    # the gas stays in bubbles instead of dispersing: most neighbours of gas are gas (a
    # dispersed gas, as when blocks are seeded far from rest density, gives about 0.2)
    nb = NeighbourList(1.0, 0.0)
    nb.build(solver.x)
    i = np.repeat(np.arange(len(gas)), np.diff(nb.offsets))
    sel = gas[i]
    assert np.mean(gas[nb.indices[sel]]) > 0.55
