"""Neighbour search: a uniform cell grid by counting sort, and Verlet lists with a skin.

The list stores, for each particle i, every j != i with ``|x_j - x_i| < cutoff`` at build time,
``cutoff = h + skin``, in CSR form (``offsets`` (n+1,), ``indices``), each row sorted by
ascending j. Passes test ``r < h`` themselves on the current positions, so a list stays exact
until some particle has moved more than ``skin / 2`` since the build
(:func:`displacements_sq`); the solver rebuilds it then, or, before the impulse passes of the
parallel order, patches it (:meth:`SortedNeighbourList.refresh` with ``patch``).

Rows sorted by j make the sequential pass order a property of particle indices alone
("pairs (i, j) with i ascending, then j ascending"), which is what the brute-force oracle
:func:`brute_force_pairs` and the tests' Clavet oracle iterate over.

The modules, by concern (every public name is importable from this package too):

- :mod:`~mfsim.solvers.neighbours.grid`: the cell grid (:func:`grid_for`, :func:`bounds`)
  and the counting sort into its cells (:func:`cell_sort`);
- :mod:`~mfsim.solvers.neighbours.lists`: :class:`NeighbourList` (plain build,
  :func:`build_verlet_lists`), :class:`SortedNeighbourList` (re-sorted by cell at each
  build) and the oracle :func:`brute_force_pairs`;
- :mod:`~mfsim.solvers.neighbours.sweeps`: the sorted lists' one-sweep build (upper halves
  by cell runs, :func:`run_reach`; full rows by :func:`assemble_lists`);
- :mod:`~mfsim.solvers.neighbours.cut`: the upper halves cut to the pairs within h for the
  impulse passes (:func:`near_upper`);
- :mod:`~mfsim.solvers.neighbours.patching`: displacements since the build and the pairs a
  kept list lacks (:func:`patch_pairs`);
- :mod:`~mfsim.solvers.neighbours.slabs`: slabs of the slowest axis and their schedule on
  threads (:func:`slab_edges`, :func:`slab_schedule`);
- :mod:`~mfsim.solvers.neighbours.permutations`: particle arrays into cell order at a
  re-sort (:func:`permute_state`) and back into seeding order (:func:`seeding_order`).

:class:`SortedNeighbourList` calls the kernels through the names of
:mod:`~mfsim.solvers.neighbours.lists`: code that swaps a kernel for a variant (a benchmark, a
test) replaces it there.
"""

from mfsim.solvers.neighbours.cut import near_upper
from mfsim.solvers.neighbours.grid import bounds, cell_sort, grid_for
from mfsim.solvers.neighbours.lists import (
    NeighbourList,
    SortedNeighbourList,
    brute_force_pairs,
    build_verlet_lists,
)
from mfsim.solvers.neighbours.patching import (
    displacements_sq,
    fill_offsets,
    gather_pairs,
    patch_pairs,
)
from mfsim.solvers.neighbours.permutations import (
    permute_ints,
    permute_rows,
    permute_rows_ref,
    permute_state,
    seeding_order,
    unpermute_state,
)
from mfsim.solvers.neighbours.slabs import slab_edges, slab_schedule
from mfsim.solvers.neighbours.sweeps import (
    assemble_lists,
    run_reach,
    sorted_upper_2d,
    sorted_upper_3d,
)

__all__ = [
    "NeighbourList",
    "SortedNeighbourList",
    "assemble_lists",
    "bounds",
    "brute_force_pairs",
    "build_verlet_lists",
    "cell_sort",
    "displacements_sq",
    "fill_offsets",
    "gather_pairs",
    "grid_for",
    "near_upper",
    "patch_pairs",
    "permute_ints",
    "permute_rows",
    "permute_rows_ref",
    "permute_state",
    "run_reach",
    "seeding_order",
    "slab_edges",
    "slab_schedule",
    "sorted_upper_2d",
    "sorted_upper_3d",
    "unpermute_state",
]
