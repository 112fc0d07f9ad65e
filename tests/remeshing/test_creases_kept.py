"""A remesh keeps the input's sharp creases (RemeshOptions.crease_angle): a jittered
box's 12 edges stay where they are, bit for bit, while its faces get better cells;
a box whose edges are graded has its edge vertices slid along them, never off; with
the creases let go (180 degrees) the map moves the edge vertices off them.  The
pieces of crease a vertex slides on, and its neighbours along them."""

import sys
from pathlib import Path

import numpy as np
import pytest

import qcfem
from qcfem.errors import InputError
from qcfem.options import RemeshOptions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
from test_creases import box_edge_vertices, jittered_box  # noqa: E402

from qcfem.examples import shapes  # noqa: E402
from qcfem.geometry.metrics import interior_angles  # noqa: E402
from qcfem.remeshing.crease_sliding import crease_neighbours  # noqa: E402
from qcfem.remeshing.sliding import BoundaryCurves  # noqa: E402


def graded_box(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """:func:`qcfem.examples.shapes.box` under ``t -> t + 0.4 sin(2 pi t) / (2 pi)`` in
    each coordinate: faces flat, edges straight, spacing graded 2.3 : 1 (every cell's
    smallest angle at least 23 degrees, above the crease test's 20)."""
    points, cells = shapes.box(n)
    return points + 0.4 * np.sin(2 * np.pi * points) / (2 * np.pi), cells


def test_a_graded_box_slides_its_edge_vertices_along_its_edges():
    """Its worst cells are at its edges, whose spacing the map keeps: sliding the edge
    vertices along the edges takes the smallest angle of the cells at the edges from
    30.08 degrees (fixed there, measured) to 37.70; every edge vertex stays on its
    edge (two coordinates exactly 0 or 1) and the corners where they are."""
    points, cells = graded_box()
    result = qcfem.remesh(points, cells)
    edges = box_edge_vertices(points)
    out = result.points[edges]
    assert np.all(((out == 0.0) | (out == 1.0)).sum(axis=1) >= 2)  # on the edges
    corners = np.flatnonzero(((points == 0.0) | (points == 1.0)).sum(axis=1) == 3)
    assert corners.size == 8 and np.array_equal(result.points[corners], points[corners])
    slid = np.any(result.points[edges] != points[edges], axis=1)
    report = result.report
    assert report["crease_vertices"] == 92 and report["crease_vertices_slid"] == slid.sum()
    assert slid.sum() > 40  # measured: 72
    at_edges = np.isin(cells, edges).sum(axis=1) >= 2
    low = np.degrees(interior_angles(result.points, cells[at_edges])).min()
    assert low > 35.0  # measured 37.70; the edge vertices fixed: 30.08
    assert report["folds"] == 0 and report["output_min_angle_deg"] > 35.0
    line = report.summary("box.off", "out.vtu")
    assert f"92 vertices on creases kept on them ({slid.sum()} slid along)" in line


def test_a_crease_vertex_slides_on_its_own_piece():
    """A T of creases: a vertex of the left arm moved past the branch vertex goes to the
    branch vertex, the end of its own piece, not onto the stem, though the stem is
    nearer; as one loop (``pieces`` off) it would go onto the stem."""
    arm = np.stack([np.arange(5.0), np.zeros(5), np.zeros(5)], axis=1)  # 0..4 along x
    stem = np.array([[2.0, 1.0, 0.0], [2.0, 2.0, 0.0], [2.0, 3.0, 0.0]])
    points = np.vstack([arm, stem])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [2, 5], [5, 6], [6, 7]])
    image = points.copy()
    image[1] = [2.2, 0.5, 0.0]  # the left arm's vertex, near the stem
    for pieces, expected in ((True, [2.0, 0.0, 0.0]), (False, [2.0, 0.5, 0.0])):
        curves = BoundaryCurves(points, edges, pieces=pieces)
        assert curves.fixed[2] and curves.sliding[1]  # the branch vertex is fixed
        assert np.allclose(curves.project(image)[1], expected, rtol=0, atol=1e-15)
    assert crease_neighbours(edges, points.shape[0])[[1, 6, 4]].tolist() == [[0, 2], [5, 7], [3, 4]]


@pytest.fixture(scope="module")
def box():
    points, cells = jittered_box(8, seed=5)
    return points, cells, qcfem.remesh(points, cells)


def test_the_edges_of_a_box_stay_where_they_are(box):
    points, cells, result = box
    edges = box_edge_vertices(points)
    assert result.report["crease_vertices"] == edges.size == 92
    assert np.array_equal(result.points[edges], points[edges])  # bit for bit
    moved = np.linalg.norm(result.points - points, axis=1) > 0
    assert moved.sum() > 0.5 * (points.shape[0] - edges.size)  # the faces did move
    report = result.report
    assert report["folds"] == 0
    assert report["output_min_angle_deg"] > report["input_min_angle_deg"] + 2.0
    assert report["output_share_below_30_deg"] < report["input_share_below_30_deg"]
    # the faces stay flat: every vertex of a face keeps its face's coordinate
    on_side = (points == 0.0) | (points == 1.0)
    assert np.array_equal(result.points[on_side], points[on_side])
    line = report.summary("box.off", "out.vtu")
    assert "92 vertices on creases kept" in line


def test_without_creases_the_edge_vertices_move_off_them(box):
    points, cells, kept = box
    free = qcfem.remesh(points, cells, crease_angle=180.0)
    edges = box_edge_vertices(points)
    assert free.report["crease_vertices"] == 0
    off = np.abs(free.points[edges] - points[edges]).max(axis=1) > 1e-3
    assert off.sum() > 10  # the edges were cut
    assert "creases kept" not in free.report.summary("box.off", "out.vtu")


@pytest.mark.parametrize("angle", [0.0, -5.0, 200.0, float("nan")])
def test_a_crease_angle_out_of_range_is_named(angle):
    with pytest.raises(InputError, match="crease_angle"):
        RemeshOptions(crease_angle=angle)


def test_the_cli_flag_reaches_the_remesh(tmp_path):
    import json

    import meshio

    from qcfem.cli import main

    points, cells = jittered_box(6, seed=2)
    src = tmp_path / "box.off"
    meshio.write(src, meshio.Mesh(points, [("triangle", cells)]))
    for angle, expected in (("60", 12 * 5 + 8), ("180", 0)):
        out = tmp_path / f"out{angle}.vtu"
        report = tmp_path / f"r{angle}.json"
        args = ["remesh", str(src), "-o", str(out), "--crease-angle", angle]
        assert main([*args, "--report", str(report)]) == 0
        assert json.loads(report.read_text())["crease_vertices"] == expected


def test_a_quad_box_slides_its_jittered_edge_vertices_along_its_edges():
    """A box of quadrilaterals whose edge vertices are moved along the edges by up to 0.3
    of the spacing: the corner angles at the edges go back towards 90 degrees, the edge
    vertices sliding (64.33 -> 85.31 degrees, measured; with them fixed 81.99), every one
    exactly on its edge."""
    points, cells = shapes.box(8, quads=True)
    on = (points == 0.0) | (points == 1.0)
    edge = on.sum(axis=1) == 2
    rng = np.random.default_rng(3)
    step = 0.3 / 8 * rng.uniform(-1, 1, (edge.sum(), 3))
    points[edge] += np.where(on[edge], 0.0, step)
    result = qcfem.remesh(points, cells)
    report = result.report
    edges = box_edge_vertices(points)
    out = result.points[edges]
    assert np.all(((out == 0.0) | (out == 1.0)).sum(axis=1) >= 2)
    assert report["crease_vertices"] == 92 and report["crease_vertices_slid"] > 30  # 51
    assert report["input_min_angle_deg"] < 65.0 and report["output_min_angle_deg"] > 84.0
    assert report["folds"] == 0
