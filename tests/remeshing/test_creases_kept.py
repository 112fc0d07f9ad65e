"""A remesh keeps the input's sharp creases (RemeshOptions.crease_angle): a jittered
box's 12 edges stay where they are, bit for bit, while its faces get better cells;
with the creases let go (180 degrees) the map moves the edge vertices off them."""

import sys
from pathlib import Path

import numpy as np
import pytest

import qcfem
from qcfem.errors import InputError
from qcfem.options import RemeshOptions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
from test_creases import box_edge_vertices, jittered_box  # noqa: E402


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
