"""``qcfem.remeshing.driver`` under MPI takes the serial decisions and gives the serial mesh."""

import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from qcfem.options import REMESH_ITERATION, RemeshOptions
from qcfem.remeshing.driver import remesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "remeshing"))
from test_remesh import diagonal_grid, far_apart_tori, jittered_torus  # noqa: E402

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


@pytest.mark.parametrize("projection", ["flat", "smooth"])
def test_remesh_equals_serial(projection):
    points, cells = jittered_torus(seed=4)
    par = remesh(points, cells, comm=WORLD, projection=projection)
    ser = remesh(points, cells, comm=MPI.COMM_SELF, projection=projection)
    for key in ("structure", "weight", "iterations", "stop_reason", "best_iteration", "folds"):
        assert par.report[key] == ser.report[key], key
    assert par.report["processes"] == WORLD.size
    if WORLD.rank == 0:
        err = np.abs(par.points - ser.points).max() / np.abs(ser.points).max()
        assert err < 1e-8
        assert par.report["output_min_angle_deg"] == pytest.approx(
            ser.report["output_min_angle_deg"], rel=1e-8
        )


def test_remesh_with_a_vertex_of_no_cell_equals_serial():
    """An unused vertex far off the surface is ignored in serial as under MPI (in serial
    the deviation check once measured it and put every vertex back)."""
    points, cells = jittered_torus(seed=4)
    points = np.vstack([points, 3.0 * np.ptp(points, axis=0)])
    options = RemeshOptions(iteration=REMESH_ITERATION.replace(max_iter=5))
    par = remesh(points, cells, options=options, comm=WORLD)
    ser = remesh(points, cells, options=options, comm=MPI.COMM_SELF)
    for key in ("structure", "iterations", "vertices_put_back", "folds"):
        assert par.report[key] == ser.report[key], key
    assert ser.report["output_min_angle_deg"] > ser.report["input_min_angle_deg"]
    if WORLD.rank == 0:
        assert np.array_equal(par.points[-1], points[-1])
        assert np.abs(par.points - ser.points).max() < 1e-8 * np.abs(ser.points).max()


def test_remesh_of_two_components_equals_serial():
    """Each component's deviation limit is relative to its own size: its labels are
    merged through the ghosts, and the result is the serial one."""
    points, cells, _ = far_apart_tori()
    options = RemeshOptions(iteration=REMESH_ITERATION.replace(max_iter=5))
    par = remesh(points, cells, comm=WORLD, options=options)
    ser = remesh(points, cells, comm=MPI.COMM_SELF, options=options)
    for key in ("structure", "iterations", "vertices_put_back", "folds", "components"):
        assert par.report[key] == ser.report[key], key
    assert par.report["deviation_input_to_output"] == pytest.approx(
        ser.report["deviation_input_to_output"], rel=1e-8
    )
    if WORLD.rank == 0:
        assert np.abs(par.points - ser.points).max() < 1e-8 * np.abs(ser.points).max()


def test_sliding_remesh_equals_serial():
    """The sliding boundary's curves are built on every rank; the map fixes rank 0's."""
    from qcfem.examples import shapes

    points, cells = shapes.rectangle(12, 12)
    points[:, 0] **= 2.0
    points[:, 1] **= 1.6
    options = RemeshOptions(iteration=REMESH_ITERATION.replace(max_iter=60), slide_boundary=True)
    par = remesh(points, cells, options=options, comm=WORLD)
    ser = remesh(points, cells, options=options, comm=MPI.COMM_SELF)
    for key in ("weight", "iterations", "folds", "boundary_vertices_fixed"):
        assert par.report[key] == ser.report[key], key
    assert par.report["boundary_vertices_sliding"] == 44
    assert par.report["output_min_angle_deg"] > 30.0  # measured: 33.1 (3.3 when fixed)
    if WORLD.rank == 0:
        assert np.abs(par.points - ser.points).max() < 1e-8
    else:
        assert par.points is None and par.mu is None


def test_straight_sides_slide_by_default_as_in_one_process():
    """The default slides the boundary vertices of straight sides only: a square graded
    towards a corner (its worst cell has three boundary vertices), from arrays and from
    a distributed dolfinx mesh, equal to the serial remesh, every boundary vertex on
    its side and the corners where they were."""
    from qcfem.mesh.surface import create_surface_mesh

    points, cells = diagonal_grid(20)
    points[:, :2] **= 3.0
    ser = remesh(points, cells, comm=MPI.COMM_SELF)
    assert ser.report["slide_boundary"] == "straight"
    assert ser.report["boundary_vertices_sliding"] == 4 * 19
    assert ser.report["output_min_angle_deg"] > 30.0  # the input's 0.0078 (measured 43.74)
    out = ser.points
    side = np.min(np.abs(np.stack([out[:, 0], out[:, 0] - 1, out[:, 1], out[:, 1] - 1])), axis=0)
    on_boundary = np.isin(points[:, :2], (0.0, 1.0)).any(axis=1)
    assert side[on_boundary].max() == 0.0  # on the sides exactly (they are x or y = 0, 1)
    corners = np.isin(points[:, :2], (0.0, 1.0)).all(axis=1)
    assert np.array_equal(out[corners], points[corners])
    par = remesh(points, cells, comm=WORLD)
    dist = remesh(create_surface_mesh(points, cells, WORLD).mesh, gather=True)
    for result in (par, dist):
        for key in ("weight", "iterations", "folds", "boundary_vertices_sliding"):
            assert result.report[key] == ser.report[key], key
        if WORLD.rank == 0:
            assert np.abs(result.points - out).max() < 1e-8


def test_sliding_remesh_of_a_distributed_mesh():
    """A dolfinx mesh (no rank holds its vertex order): the fixed boundary vertices go
    to the map by position (FunctionBoundary), and the remesh is the numpy one's."""
    from qcfem.examples import shapes
    from qcfem.mesh.surface import create_surface_mesh

    points, cells = shapes.rectangle(12, 12)
    points[:, 0] **= 2.0
    points[:, 1] **= 1.6
    options = RemeshOptions(iteration=REMESH_ITERATION.replace(max_iter=60), slide_boundary=True)
    ser = remesh(points, cells, options=options, comm=MPI.COMM_SELF)
    mesh = create_surface_mesh(points, cells, WORLD).mesh
    par = remesh(mesh, options=options)
    assert par.points is None  # a distributed input is not gathered unless asked
    for key in ("weight", "iterations", "folds", "boundary_vertices_fixed"):
        assert par.report[key] == ser.report[key], key
    assert par.report["boundary_vertices_sliding"] == 44
    assert par.report["output_min_angle_deg"] == pytest.approx(
        ser.report["output_min_angle_deg"], rel=1e-8
    )  # measured: 32.84 (3.3 with the boundary fixed)


def test_sliding_kept_fixed_equals_serial():
    """``gpp-eight.open.off`` with --slide-boundary: no sliding run of weight 1 is
    acceptable, so it runs again with the boundary fixed, on the distributed mesh as
    in one process (the second problem keeps every boundary vertex where it is).  A
    dolfinx mesh of it, numbered as its arrays (``input_global_indices``), remeshes
    as they do: before, its moves were ordered by dolfinx's global numbering, which
    depends on the partition (24.21 and 23.67 degrees on 1 and 2 ranks), and its
    fixed vertices carried round-off that parted its cut-open seams (21.42 degrees,
    the input, with the boundary fixed)."""
    from qcfem.examples import data_mesh
    from qcfem.mesh.surface import create_surface_mesh

    path = data_mesh("gpp-eight.open.off")
    ser = remesh(path, comm=MPI.COMM_SELF, slide_boundary=True)
    par = remesh(path, comm=WORLD, slide_boundary=True)
    data = qcfem_read(path)
    mesh = create_surface_mesh(data.points, data.cells, WORLD).mesh
    distributed = remesh(mesh, slide_boundary=True)
    for r in (par.report, distributed.report):
        assert [t["boundary"] for t in r["tried"]] == ["sliding", "fixed"]
        assert r["boundary"] == "fixed" and r["folds"] == 0
        assert r["output_min_angle_deg"] == pytest.approx(
            ser.report["output_min_angle_deg"], rel=1e-8
        )  # measured: 24.26 (21.42 at weight 0.5 before)
    if WORLD.rank == 0:
        assert np.abs(par.points - ser.points).max() < 1e-9 * np.ptp(ser.points, axis=0).max()


def qcfem_read(path):
    """The mesh file ``path`` (:func:`qcfem.read_surface`)."""
    from qcfem.mesh.io import read_surface

    return read_surface(path)


def bohemian_dome(n: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """VTK's Bohemian dome (``x = a cos u``, ``y = b cos v + a sin u``, ``z = c sin v``,
    a 0.5, b 1.5, c 1), an ``n`` by ``n`` periodic grid: a closed surface that crosses
    itself along a curve."""
    u, v = np.meshgrid(np.arange(n) * 2 * np.pi / n, np.arange(n) * 2 * np.pi / n, indexing="ij")
    points = np.stack(
        [0.5 * np.cos(u), 1.5 * np.cos(v) + 0.5 * np.sin(u), np.sin(v)], axis=-1
    ).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a, b = i * n + j, ((i + 1) % n) * n + j
    c, d = ((i + 1) % n) * n + (j + 1) % n, i * n + (j + 1) % n
    cells = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    return points, cells


def test_a_surface_that_crosses_itself_remeshes_as_in_one_process():
    """Pyvista's Bohemian dome crosses itself along a curve; near another sheet a walk
    over neighbouring triangles settles points differently on each partition (2 vertices
    3e-4 of the size apart before the walks left the cells next to the crossings to the
    exact search).  Now 2 and 3 processes give the serial mesh, and the crossing pass
    leaves the moving line of crossings alone."""
    from qcfem.geometry.intersections import self_intersections

    points, cells = bohemian_dome(50)
    assert self_intersections(points, cells).shape[0] > 100
    par = remesh(points, cells, comm=WORLD)
    ser = remesh(points, cells, comm=MPI.COMM_SELF)
    for key in ("structure", "iterations", "folds", "finish_vertices_uncrossed"):
        assert par.report[key] == ser.report[key], key
    assert ser.report["finish_vertices_uncrossed"] == 0
    assert ser.report["output_min_angle_deg"] > ser.report["input_min_angle_deg"]
    if WORLD.rank == 0:
        err = np.abs(par.points - ser.points).max() / np.abs(ser.points).max()
        assert err < 1e-8


def test_a_surface_with_creases_remeshes_as_in_one_process(data_meshes):
    """``intersection.off`` (a CSG solid, its creases symmetric): a smoothed crease vertex
    is as near to both sheets to round-off, and the search takes the lower-numbered
    triangle on every partition (before, round-off chose, and 197 vertices ended up to
    2.5e-4 of the size from the serial mesh under ``mpiexec -n 2``)."""
    path = data_meshes / "intersection.off"
    par = remesh(path, comm=WORLD)
    ser = remesh(path, comm=MPI.COMM_SELF)
    for key in ("structure", "finish_sweeps", "finish_vertices_polished"):
        assert par.report[key] == ser.report[key], key
    assert ser.report["finish_vertices_polished"] > 0  # the passes that depended on it ran
    if WORLD.rank == 0:
        err = np.abs(par.points - ser.points).max() / np.abs(ser.points).max()
        assert err < 1e-10


def test_a_box_keeps_its_creases_as_in_one_process():
    """The jittered box's 92 edge vertices are found on the ranks' parts and fixed in
    the map: from arrays (rank 0's prescribed vertices) and from a distributed dolfinx
    mesh (by position, FunctionBoundary ``also``) the remesh is the serial one."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
    from test_creases import box_edge_vertices, jittered_box

    from qcfem.mesh.surface import create_surface_mesh

    points, cells = jittered_box(8, seed=5)
    ser = remesh(points, cells, comm=MPI.COMM_SELF)
    par = remesh(points, cells, comm=WORLD)
    mesh = create_surface_mesh(points, cells, WORLD).mesh
    dist = remesh(mesh, gather=True)
    for other in (par, dist):
        for key in ("structure", "iterations", "folds", "crease_vertices"):
            assert other.report[key] == ser.report[key], key
    assert ser.report["crease_vertices"] == 92
    if WORLD.rank == 0:
        edges = box_edge_vertices(points)
        for other in (par, dist):
            err = np.abs(other.points - ser.points).max() / np.abs(ser.points).max()
            assert err < 1e-8
            assert np.array_equal(other.points[edges], points[edges])


def test_the_fixed_cells_smallest_angle_is_the_serial_one():
    """The graded grid's smallest angle is that of a corner cell of three fixed boundary
    vertices: on the ranks' parts (a distributed dolfinx mesh) as in one process, and
    the summary says so."""
    from qcfem.mesh.surface import create_surface_mesh

    points, cells = diagonal_grid(20)
    points[:, :2] **= 3.0
    ser = remesh(points, cells, comm=MPI.COMM_SELF, slide_boundary="none").report
    dist = remesh(
        create_surface_mesh(points, cells, WORLD).mesh, gather=True, slide_boundary="none"
    ).report
    assert ser["fixed_min_angle_deg"] == pytest.approx(ser["input_min_angle_deg"], rel=1e-12)
    assert dist["fixed_min_angle_deg"] == pytest.approx(ser["fixed_min_angle_deg"], rel=1e-12)
    assert "no vertex free to move" in dist.summary("graded", "out")


def test_a_graded_box_slides_along_its_creases_as_in_one_process():
    """The crease vertices slide along the box's edges on the ranks' parts
    (:class:`qcfem.remeshing.sliding.PartCurves` of the creases) as in one process:
    from arrays and from a distributed dolfinx mesh."""
    from qcfem.mesh.surface import create_surface_mesh

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
    from test_creases import box_edge_vertices
    from test_creases_kept import graded_box

    points, cells = graded_box()
    ser = remesh(points, cells, comm=MPI.COMM_SELF)
    par = remesh(points, cells, comm=WORLD)
    dist = remesh(create_surface_mesh(points, cells, WORLD).mesh, gather=True)
    assert ser.report["crease_vertices_slid"] > 40
    for other in (par, dist):
        for key in ("structure", "iterations", "crease_vertices", "crease_vertices_slid"):
            assert other.report[key] == ser.report[key], key
    if WORLD.rank == 0:
        edges = box_edge_vertices(points)
        for other in (par, dist):
            err = np.abs(other.points - ser.points).max() / np.abs(ser.points).max()
            assert err < 1e-8
            out = other.points[edges]
            assert np.all(((out == 0.0) | (out == 1.0)).sum(axis=1) >= 2)


def test_a_mesh_no_remesh_can_better_comes_back_at_once_in_parallel():
    """The grid of right isosceles triangles (smallest angle at its fixed corner cells,
    none below 30 degrees): no map on the ranks' parts either."""
    from qcfem.mesh.surface import create_surface_mesh

    points, cells = diagonal_grid(12)
    for result in (
        remesh(points, cells, comm=WORLD, slide_boundary="none"),
        remesh(create_surface_mesh(points, cells, WORLD).mesh, gather=True, slide_boundary="none"),
    ):
        assert [t.run.stop_reason for t in result.report.tried] == ["native"]
        assert result.report.output_equals_input
        if WORLD.rank == 0:
            assert np.array_equal(result.points, points)


def test_an_open_graded_box_polishes_as_in_one_process():
    """A box without its top, graded along its edges: the polishing around the crease
    vertices after they slid once took a proposal's walk point within 1e-3 of the limit
    for its closest, which depended on the walk's start, and so on the partition: 28
    vertices 6.5e-6 of the size from the serial mesh on 2 and 3 ranks.  Now within
    round-off."""
    from qcfem.examples import shapes

    points, cells = shapes.box(8)
    cells = cells[~np.all(points[cells][:, :, 2] == 1.0, axis=1)]  # no top
    used = np.unique(cells)
    points, cells = points[used], np.searchsorted(used, cells)
    points = points + 0.4 * np.sin(2 * np.pi * points) / (2 * np.pi)
    ser = remesh(points, cells, comm=MPI.COMM_SELF)
    par = remesh(points, cells, comm=WORLD)
    assert ser.report["crease_vertices_slid"] > 0
    assert par.report["finish_vertices_polished"] == ser.report["finish_vertices_polished"]
    if WORLD.rank == 0:
        assert np.abs(par.points - ser.points).max() < 1e-12 * np.ptp(points)
