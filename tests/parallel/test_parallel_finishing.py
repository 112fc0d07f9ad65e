"""Remeshing's passes on each rank's part of the input (:mod:`qcfem.remeshing.halo`).

Each rank holds its own vertices and the cells around them; every owned row must be
the row one process computes on the whole input, bit for bit (the stars' sums run in
the serial order), and no rank may hold an array of the input's length.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from qcfem.examples import shapes
from qcfem.geometry.metrics import angle_statistics, extent, folds, triangulate
from qcfem.geometry.projection import closest_points, vertex_triangles
from qcfem.mesh.surface import create_surface_mesh
from qcfem.options import RemeshOptions
from qcfem.remeshing import halo as halo_ops
from qcfem.remeshing import passes
from qcfem.remeshing.passes import RemeshInput, repair_folds, restore_fidelity
from qcfem.remeshing.polish import best_smoothing, polish_angles, tangential_smoothing

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "remeshing"))
from test_remesh import jittered_torus  # noqa: E402

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def torus():
    """The torus grid (the input) on every rank whole, and as this rank's part; and the
    same grid jittered along the torus (an image), whole."""
    image, cells = jittered_torus(seed=7)
    source, _ = shapes.torus(56, 22, major=1.0, minor=0.4)
    surface = create_surface_mesh(source, cells, WORLD)
    whole = RemeshInput.broadcast(surface, RemeshOptions())
    part = RemeshInput.distribute(surface, RemeshOptions())
    return whole, part, image


def test_the_part_is_the_input_near_this_rank(torus):
    whole, part, _ = torus
    halo = part.halo
    assert halo is not None
    assert np.array_equal(part.points, whole.points[halo.vertices])
    assert np.array_equal(halo.vertices[part.cells], whole.cells[halo.cell_ids])
    # every cell around an owned vertex is here, each cell owned by one rank
    around = np.isin(whole.cells, halo.vertices[halo.owned]).any(axis=1)
    assert np.isin(np.flatnonzero(around), halo.cell_ids).all()
    assert WORLD.allreduce(int(halo.owned.sum())) == whole.points.shape[0]
    assert WORLD.allreduce(int(halo.owned_cells.sum())) == whole.cells.shape[0]
    if WORLD.size > 1:
        assert part.points.shape[0] < whole.points.shape[0]
    # a ghost row follows its owner
    marks = np.where(halo.owned, halo.vertices, -1)
    assert np.array_equal(halo.update(marks), halo.vertices)
    # one deviation limit per vertex, of its component (here the torus's size)
    assert part.limit == pytest.approx(whole.limit[halo.vertices], rel=1e-12)
    assert np.ptp(whole.limit) == 0.0
    assert part.angles == whole.angles or part.angles.min_angle_deg == whole.angles.min_angle_deg


def test_closest_points_over_the_parts_equal_one_process(torus):
    whole, part, image = torus
    halo = part.halo
    rng = np.random.default_rng(3)
    queries = image + 0.05 * rng.normal(size=image.shape)  # off the surface, some far
    triangles = triangulate(whole.cells)
    own = halo.vertices[halo.owned]
    start = vertex_triangles(triangles, whole.points.shape[0])  # each vertex's own triangle
    local_start = vertex_triangles(triangulate(part.cells), part.points.shape[0])[halo.owned]
    for kwargs, mine in (({}, {}), ({"start": start}, {"start": local_start})):
        q, d, t = closest_points(
            queries, whole.points, triangles, tree=whole.tree, return_triangles=True, **kwargs
        )
        q_p, d_p, t_p = halo.surface.closest_points(queries[own], **mine)
        assert np.array_equal(q_p, q[own]) and np.array_equal(d_p, d[own])
        here = t_p >= 0
        assert np.array_equal(halo.triangle_ids[t_p[here]], t[own][here])
    largest = float(closest_points(queries, whole.points, triangles, tree=whole.tree)[1].max())
    assert halo.surface.largest_distance(queries[own]) == largest > 0.1  # the far ones


def test_finishing_passes_over_the_parts_equal_one_process(torus):
    whole, part, image = torus
    halo = part.halo
    cells, source, movable, tree = whole.cells, whole.points, whole.movable, whole.tree
    local = image[halo.vertices]

    def rows(split: np.ndarray, serial: np.ndarray) -> bool:
        """Every local row (owned and ghost) is the serial one, on every rank."""
        return all(WORLD.allgather(np.array_equal(split, serial[halo.vertices])))

    def rows_to_round_off(split: np.ndarray, serial: np.ndarray) -> bool:
        """:func:`rows`, but for the documented exception (qcfem.remeshing.passes): a
        point exactly as near two triangles (on an edge) may be projected through the
        other one, a difference of an ulp (seen on 3 ranks: one vertex, 1.1e-16)."""
        gap = np.abs(split - serial[halo.vertices]).max(initial=0.0)
        return WORLD.allreduce(float(gap), op=MPI.MAX) <= 1e-15 * extent(whole.points)

    swept = tangential_smoothing(image, cells, movable, 3, reference=source, tree=tree)
    split = tangential_smoothing(
        local, part.cells, part.movable, 3, reference=part.points, tree=part.tree, halo=halo
    )
    assert rows(split, swept)
    limit = whole.limit
    serial, sweeps = best_smoothing(image, source, cells, movable, limit, tree=tree)
    split, sweeps_split = best_smoothing(
        local, part.points, part.cells, part.movable, part.limit, tree=part.tree, halo=halo
    )
    assert sweeps_split == sweeps > 0 and rows(split, serial)
    polished, moved = polish_angles(serial, source, cells, movable, tree=tree, limit=limit)
    split, moved_split = polish_angles(
        split, part.points, part.cells, part.movable, tree=part.tree, limit=part.limit, halo=halo
    )
    assert moved_split == moved > 0 and rows_to_round_off(split, polished)
    # the repairs: a folded image (a vertex pushed across its star) and a far one
    bent = polished.copy()
    neighbour = cells[cells[:, 0] == 100][0, 1]
    bent[100] += 1.8 * (polished[neighbour] - polished[100])  # past its neighbour
    assert folds(source, bent, cells).size > 0
    repaired = repair_folds(bent, source, cells, movable, tree=tree)
    assert repaired[1] > 0 and folds(source, repaired[0], cells).size == 0
    split = repair_folds(
        bent[halo.vertices], part.points, part.cells, part.movable, tree=part.tree, halo=halo
    )
    assert split[1] == repaired[1] and rows(split[0], repaired[0])
    far = polished.copy()
    far[200] *= 1.2  # off the surface: the input is far from the output there
    back = restore_fidelity(far, source, cells, movable, limit)
    assert back[1] > 0
    split = restore_fidelity(
        far[halo.vertices], part.points, part.cells, part.movable, part.limit, halo
    )
    assert split[1] == back[1] and rows(split[0], back[0])
    # the figures, as one process measures them (the spread up to round-off)
    figures = angle_statistics(far, cells)
    split_figures = halo_ops.angle_statistics(halo, far[halo.vertices], part.cells)
    assert split_figures.pop("angle_std_deg") == pytest.approx(figures.pop("angle_std_deg"))
    assert split_figures == figures
    measured, expected = passes.measure(part, far[halo.vertices]), passes.measure(whole, far)
    assert measured.folds == expected.folds
    for key in ("deviation_input_to_output", "deviation_output_to_input"):  # over the size,
        assert getattr(measured, key) == pytest.approx(getattr(expected, key), rel=1e-12)  # summed
    assert measured.angles.min_angle_deg == expected.angles.min_angle_deg
    assert measured.angles.share_below_30_deg == expected.angles.share_below_30_deg
    assert extent(source) == pytest.approx(halo_ops.extent(halo, part.points), rel=1e-12)


#: numpy's functions that make arrays: patched to record any array of the input's length.
MAKERS = (
    "arange", "concatenate", "empty", "empty_like", "flatnonzero", "full", "full_like",
    "ones", "ones_like", "repeat", "stack", "tile", "unique", "where", "zeros", "zeros_like",
)  # fmt: skip


def test_no_rank_makes_an_array_of_the_input_length(monkeypatch):
    """The passes on each rank's part: building the part, projecting, repairing,
    restoring, finishing and measuring make no numpy array with as many rows as the
    input has vertices or cells (at one process the part is the input: they must).

    A jittered strip of 41 x 11 vertices and 800 cells: no rank's part has as many
    rows of anything.
    """
    points, cells = shapes.rectangle(40, 10, 4.0, 1.0, perturb=0.3, seed=2)
    surface = create_surface_mesh(points, cells, WORLD)
    n, m = points.shape[0], cells.shape[0]
    found: list[tuple[str, tuple[int, ...]]] = []

    def watch(name, make):
        def made(*args, **kwargs):
            out = make(*args, **kwargs)
            for array in out if isinstance(out, tuple) else (out,):
                if isinstance(array, np.ndarray) and array.ndim and array.shape[0] in (n, m):
                    found.append((name, array.shape))
            return out

        return made

    for name in MAKERS:
        monkeypatch.setattr(np, name, watch(name, getattr(np, name)))
    src = RemeshInput.distribute(surface, RemeshOptions())
    assert src.halo is not None
    local = src.points
    local = passes.project(src, local)
    local, _ = passes.repair(src, local)
    local, _ = passes.restore(src, local)
    done = passes.finish(src, local)
    figures = passes.measure(src, done.image)
    monkeypatch.undo()
    assert figures.folds == 0 and done.figures.finish_sweeps > 0  # the passes did work
    if WORLD.size == 1:
        assert found  # the part is the whole input: the watch sees it
    else:
        assert found == [], found[:5]


def test_ranks_without_cells_take_part():
    """A mesh of fewer cells than ranks: a rank whose part is empty still takes part in
    every exchange and search (no rank left waiting), and the passes give one process's
    figures."""
    points, cells = shapes.rectangle(1, 1, perturb=0.2, seed=1)  # 2 cells
    surface = create_surface_mesh(points, cells, WORLD)
    part = RemeshInput.distribute(surface, RemeshOptions())
    owned = WORLD.allgather(int(part.halo.owned_cells.sum()))
    assert sum(owned) == 2 and (WORLD.size < 3 or min(owned) == 0)
    whole = RemeshInput.broadcast(surface, RemeshOptions())
    local = part.points
    measured, expected = passes.measure(part, local), passes.measure(whole, whole.points)
    assert measured.angles.min_angle_deg == expected.angles.min_angle_deg
    assert measured.angles.share_below_30_deg == expected.angles.share_below_30_deg
    done = passes.finish(part, passes.restore(part, passes.repair(part, local)[0])[0])
    serial = passes.finish(whole, whole.points)
    assert done.figures == serial.figures
    assert np.array_equal(done.image, serial.image[part.halo.vertices])


def test_smooth_lift_over_the_parts_equals_one_process(torus):
    """``projection="smooth"``: the vertex normals of the Phong surface from complete
    stars, a point whose closest triangle is another rank's lifted there."""
    _, _, image = torus
    source, cells = shapes.torus(56, 22, major=1.0, minor=0.4)
    surface = create_surface_mesh(source, cells, WORLD)
    options = RemeshOptions(projection="smooth")
    whole = RemeshInput.broadcast(surface, options)
    part = RemeshInput.distribute(surface, options)
    flat = passes.repair(whole, passes.project(whole, image))[0]  # as a remesh leaves it
    lifted, count = passes.lift(whole, flat)
    split, split_count = passes.lift(part, flat[part.halo.vertices])
    assert split_count == count > 1000
    # round-off only: a point on an edge is as near two triangles, and the lift
    # through either differs in the last bit (measured: one vertex, 1.1e-16)
    gap = np.abs(split - lifted[part.halo.vertices]).max(initial=0.0)
    assert WORLD.allreduce(gap, op=MPI.MAX) <= 1e-14 * extent(source)
    assert np.abs(lifted - flat).max() > 1e-4  # the lift moved them off the triangles


def test_sliding_boundary_over_the_parts_equals_one_process():
    """``slide_boundary``: every rank holds the boundary loops whole (not the input);
    the same corners and fixed vertices, the same projections onto the loops."""
    points, cells = shapes.rectangle(12, 12, perturb=0.2, seed=3)
    points[:, 0] **= 2.0
    surface = create_surface_mesh(points, cells, WORLD)
    options = RemeshOptions(slide_boundary=True)
    whole = RemeshInput.broadcast(surface, options)
    part = RemeshInput.distribute(surface, options)
    halo = part.halo
    assert part.curves.num_sliding == int(whole.curves.sliding.sum()) == 44
    assert part.curves.num_fixed == int(whole.curves.fixed.sum())
    assert np.array_equal(part.curves.sliding, whole.curves.sliding[halo.vertices])
    assert np.array_equal(part.curves.fixed, whole.curves.fixed[halo.vertices])
    assert part.curves.vertices.size < points.shape[0] or WORLD.size == 1
    rng = np.random.default_rng(5)
    moved = points + 0.05 * rng.normal(size=points.shape)
    gap = np.abs(
        part.curves.project(moved[halo.vertices]) - whole.curves.project(moved)[halo.vertices]
    )
    assert WORLD.allreduce(gap.max(initial=0.0), op=MPI.MAX) <= 1e-14 * extent(points)


def test_crossings_and_their_undoing_over_the_parts_equal_one_process(torus):
    """A vertex pushed through the tube's far side, another rank's part on 2 or 3
    processes: the pairs found over the parts are those of one process, and so is
    what :func:`qcfem.remeshing.passes.uncross` makes of them, bit for bit."""
    from qcfem.geometry.intersections import self_intersections

    whole, part, _ = torus
    halo = part.halo
    image = whole.points.copy()
    pushed = int(np.argmax(image[:, 0]))
    image[pushed] = [0.45, image[pushed, 1], image[pushed, 2]]
    serial = self_intersections(image, whole.cells)
    assert serial.shape[0] > 0
    local = image[halo.vertices]
    found = halo_ops.crossing_pairs(halo, local, part.cells)
    every = np.unique(np.concatenate(WORLD.allgather(found)), axis=0)
    assert np.array_equal(every, serial)
    # each rank has the pairs of its own cells
    mine = serial[np.isin(serial, halo.cell_ids).any(axis=1)]
    assert np.array_equal(found, mine)
    out, moved, left = passes.uncross(whole, image)
    split, split_moved, split_left = passes.uncross(part, local)
    assert moved > 0 and (split_moved, split_left) == (moved, left)
    assert all(WORLD.allgather(np.array_equal(split, out[halo.vertices])))
    assert self_intersections(out, whole.cells).shape[0] == left == 0


def test_uncrossing_next_to_the_input_s_own_crossings_over_the_parts_equals_one_process():
    """Two grids crossing in the input, both slid within their planes (the line where
    they cross moves) and a flat vertex pushed through the standing grid far from it:
    over 2 or 3 ranks the pass leaves the line's pairs and undoes the new one exactly
    as one process does, bit for bit (the input's pairs and the cells next to them are
    found over the ranks)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
    from test_intersections import _standing_sheet

    pa, ca = shapes.rectangle(9, 8, perturb=0.3, seed=5)
    pb = _standing_sheet(0.0)
    cb = shapes.rectangle(5, 6)[1]
    source = np.concatenate([pa, pb])
    cells = np.concatenate([ca, cb + pa.shape[0]])
    surface = create_surface_mesh(source, cells, WORLD)
    whole = RemeshInput.broadcast(surface, RemeshOptions())
    part = RemeshInput.distribute(surface, RemeshOptions())
    halo = part.halo
    image = whole.points.copy()
    flat = whole.points[:, 2] == 0.0
    image[flat, 0] += 0.6 / 8
    image[~flat, 2] += 0.12
    far = int(np.argmin(np.abs(image[:, 0] - 0.17) + np.abs(image[:, 1] - 0.5) + ~flat))
    image[far] = [0.45, image[far, 1], 0.65]
    out, moved, left = passes.uncross(whole, image)
    split, split_moved, split_left = passes.uncross(part, image[halo.vertices])
    assert moved > 0 and left > 0 and (split_moved, split_left) == (moved, left)
    assert all(WORLD.allgather(np.array_equal(split, out[halo.vertices])))
