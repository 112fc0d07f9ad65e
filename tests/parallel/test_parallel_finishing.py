"""Remeshing's passes after the map under MPI (:mod:`qcfem.parallel`).

Every rank holds the same arrays and computes a block of the rows; every rank
must get the result of one process, bit for bit (each row is computed by the
serial code on one rank), also when there are fewer rows than ranks.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from qcfem.examples import shapes
from qcfem.geometry.metrics import extent, folds, largest_distance_to_surface
from qcfem.geometry.projection import centroid_tree, closest_points
from qcfem.remeshing.passes import repair_folds, restore_fidelity
from qcfem.remeshing.polish import best_smoothing, polish_angles, tangential_smoothing

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "remeshing"))
from test_remesh import jittered_torus  # noqa: E402

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def torus():
    """A torus grid (the input) and the same grid jittered along the torus (an image)."""
    image, cells = jittered_torus(seed=7)
    source, _ = shapes.torus(56, 22, major=1.0, minor=0.4)
    return source, image, cells, np.ones(source.shape[0], dtype=bool)


def same_on_every_rank(array: np.ndarray) -> bool:
    """Whether every rank holds the bits of rank 0's ``array``."""
    return all(WORLD.allgather(np.array_equal(array, WORLD.bcast(array, root=0))))


def test_closest_points_split_over_ranks_equal_one_process(torus):
    source, image, cells, _ = torus
    rng = np.random.default_rng(WORLD.size)
    queries = image + 0.05 * rng.normal(size=image.shape)  # off the surface, some far
    tree = centroid_tree(source, cells)
    start = np.arange(queries.shape[0]) % cells.shape[0]  # walks from wrong triangles
    for kwargs in ({}, {"start": start}, {"start": start, "within": 0.01}):
        serial = closest_points(queries, source, cells, tree=tree, return_triangles=True, **kwargs)
        split = closest_points(
            queries, source, cells, tree=tree, return_triangles=True, comm=WORLD, **kwargs
        )
        for a, b in zip(serial, split, strict=True):
            assert np.array_equal(a, b)
            assert same_on_every_rank(b)
    largest = largest_distance_to_surface(queries, source, cells, near=np.arange(len(queries)))
    split = largest_distance_to_surface(
        queries, source, cells, near=np.arange(len(queries)), comm=WORLD
    )
    assert split == largest and largest > 0.1  # the far ones


def test_fewer_points_than_ranks(torus):
    """Ranks whose block is empty still take part."""
    source, image, cells, _ = torus
    for n in range(WORLD.size + 1):
        serial = closest_points(image[:n], source, cells, return_triangles=True)
        split = closest_points(image[:n], source, cells, return_triangles=True, comm=WORLD)
        for a, b in zip(serial, split, strict=True):
            assert a.shape == b.shape and np.array_equal(a, b)


def test_finishing_passes_split_over_ranks_equal_one_process(torus):
    source, image, cells, movable = torus
    tree = centroid_tree(source, cells)
    limit = 5e-3 * extent(source)
    swept = tangential_smoothing(image, cells, movable, 3, reference=source, tree=tree)
    assert np.array_equal(
        swept,
        tangential_smoothing(image, cells, movable, 3, reference=source, tree=tree, comm=WORLD),
    )
    serial, sweeps = best_smoothing(image, source, cells, movable, limit, tree=tree)
    split, sweeps_split = best_smoothing(image, source, cells, movable, limit, comm=WORLD)
    assert sweeps_split == sweeps > 0 and np.array_equal(split, serial)
    polished, moved = polish_angles(serial, source, cells, movable, tree=tree)
    polished_split, moved_split = polish_angles(serial, source, cells, movable, comm=WORLD)
    assert moved_split == moved > 0 and np.array_equal(polished_split, polished)
    assert same_on_every_rank(polished_split)
    # the repairs: a folded image (a vertex pushed across its star) and a far one
    bent = polished.copy()
    neighbour = cells[cells[:, 0] == 100][0, 1]
    bent[100] += 1.8 * (polished[neighbour] - polished[100])  # past its neighbour
    assert folds(source, bent, cells).size > 0
    repaired = repair_folds(bent, source, cells, movable, tree=tree)
    assert repaired[1] > 0 and folds(source, repaired[0], cells).size == 0
    split = repair_folds(bent, source, cells, movable, tree=tree, comm=WORLD)
    assert split[1] == repaired[1] and np.array_equal(split[0], repaired[0])
    far = polished.copy()
    far[200] *= 1.2  # off the surface: the input is far from the output there
    back = restore_fidelity(far, source, cells, movable, limit)
    assert back[1] > 0
    split = restore_fidelity(far, source, cells, movable, limit, comm=WORLD)
    assert split[1] == back[1] and np.array_equal(split[0], back[0])
