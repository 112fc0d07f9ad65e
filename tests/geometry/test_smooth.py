"""The Phong surface that ``qcfem remesh`` (``--projection auto``, the default, or
``smooth``) puts moved vertices on."""

import numpy as np
import pytest

from qcfem.examples import shapes
from qcfem.geometry.smooth import PhongSurface
from qcfem.remeshing.driver import remesh


def _midpoints(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    return points[triangles].mean(axis=1)


def test_the_lift_keeps_a_plane_and_the_vertices():
    points, cells = shapes.rectangle(6, 5, perturb=0.3, seed=2)
    surface = PhongSurface(points, cells)
    centres = _midpoints(points, cells)
    assert np.allclose(surface.lift(centres, np.arange(len(cells))), centres, rtol=0, atol=1e-15)
    corners = points[cells[:, 1]]
    assert np.allclose(surface.lift(corners, np.arange(len(cells))), corners, atol=1e-15)


def test_the_lift_comes_closer_to_the_sphere():
    points, cells = shapes.icosphere(2)  # 320 triangles, vertices on the unit sphere
    centres = _midpoints(points, cells)
    lifted = PhongSurface(points, cells).lift(centres, np.arange(len(cells)))
    flat = np.abs(np.linalg.norm(centres, axis=1) - 1)
    smooth = np.abs(np.linalg.norm(lifted, axis=1) - 1)
    # measured: the centroids' distance to the sphere falls by 2.15x (mean), 2.33x (max)
    assert smooth.mean() < 0.6 * flat.mean() and smooth.max() < 0.6 * flat.max()


def test_creases_stay_flat():
    # a cube of two triangles per face: every vertex normal is 55 degrees off its faces
    points = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    cells = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    surface = PhongSurface(points, cells)
    assert np.all(surface.alpha == 0.0)
    centres = _midpoints(points, cells)
    assert np.array_equal(surface.lift(centres, np.arange(len(cells))), centres)


def test_the_surface_is_continuous_across_edges():
    """A sphere with a spike (a feature vertex, whose triangles used to stay flat next to
    curved ones): the midpoint of every edge lifts alike through its two triangles, so
    the lift does not depend on which one a closest-point search returns."""
    points, cells = shapes.icosphere(2)
    points[0] *= 1.6  # a spike: its vertex normal is far from its triangles'
    surface = PhongSurface(points, cells)
    assert np.count_nonzero(surface.alpha == 0.0) >= 1
    edges = np.sort(np.stack([cells, np.roll(cells, -1, axis=1)], axis=2), axis=2).reshape(-1, 2)
    order = np.lexsort(edges.T[::-1])
    pairs = order.reshape(-1, 2)  # a closed surface: each edge twice, adjacently sorted
    assert np.array_equal(edges[pairs[:, 0]], edges[pairs[:, 1]])
    mid = points[edges[pairs[:, 0]]].mean(axis=1)
    first, second = (surface.lift(mid, pairs[:, i] // 3) for i in (0, 1))
    assert np.abs(first - second).max() < 1e-12
    assert np.abs(first - mid).max() > 1e-3  # and the lift does move them


@pytest.mark.parametrize("projection", ["auto", "smooth"])
def test_the_lift_keeps_the_output_within_the_deviation_limit(projection):
    """A coarse jittered sphere (320 triangles): the Phong offset of its triangles,
    ``h^2 kappa / 8``, exceeds 0.5% of the size, and a vertex the lift would take that
    far stays on the triangles (before: the output 1.1% of the size from the input)."""
    points, cells = shapes.icosphere(2)
    rng = np.random.default_rng(0)
    points = points + 0.08 * rng.normal(size=points.shape)
    points /= np.linalg.norm(points, axis=1)[:, None]
    report = remesh(points, cells, projection=projection).report
    assert report["finish_vertices_lifted"] > 50  # 85 of the moved vertices
    assert report["deviation_output_to_input"] <= 5e-3
    assert report["deviation_input_to_output"] <= 5e-3


@pytest.mark.parametrize("scale", [1.0, 1e3])
def test_remesh_on_the_smooth_surface_stays_near_the_sphere(scale):
    points, cells = shapes.icosphere(3)
    rng = np.random.default_rng(4)
    step = 0.3 * 2 * np.pi / (5 * 2**3)  # 30% of the edge length, tangentially
    points = points + step * rng.normal(size=points.shape)
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    runs = {s: remesh(scale * points, cells, projection=s) for s in ("flat", "smooth")}
    moved = np.any(runs["flat"].points != scale * points, axis=1)
    assert moved.sum() > 0.5 * len(points)
    off = {s: np.abs(np.linalg.norm(r.points[moved] / scale, axis=1) - 1) for s, r in runs.items()}
    # measured: the moved vertices' mean distance to the sphere falls by 3.0x
    assert off["smooth"].mean() < 0.5 * off["flat"].mean()
    report = runs["smooth"].report
    assert report["folds"] == 0
    assert report["deviation_input_to_output"] <= report["max_deviation"]


def test_the_lift_keeps_the_finish_where_the_deviation_limit_binds(data_meshes):
    # kitten-femus: the flat finish ends with the input 0.49997% of its size from the
    # output, against the 0.5% limit; lifting every moved vertex took it to 0.509%, and
    # the remesh then dropped the finish with the lift (smallest angle 1.33 degrees, the
    # map's own, instead of 5.96)
    runs = {s: remesh(data_meshes / "kitten-femus.off", projection=s) for s in ("flat", "smooth")}
    flat, smooth = runs["flat"].report, runs["smooth"].report
    assert smooth["deviation_input_to_output"] <= smooth["max_deviation"]
    assert smooth["finish_vertices_polished"] > 0
    assert smooth["output_min_angle_deg"] > 4 * smooth["map_min_angle_deg"]
    assert smooth["output_min_angle_deg"] >= 0.99 * flat["output_min_angle_deg"]
    # and most moved vertices are lifted off the input's triangles (beyond the maps'
    # round-off, which differs run to run)
    source = runs["flat"].source
    size = np.ptp(source, axis=0).max()
    moved = np.any(runs["flat"].points != source, axis=1)
    shift = np.linalg.norm(runs["smooth"].points - runs["flat"].points, axis=1)
    lifted = shift > 1e-9 * size
    assert lifted.sum() > 0.5 * moved.sum()
    assert smooth["finish_vertices_lifted"] == lifted.sum()  # the report counts them
    assert "finish_vertices_lifted" not in flat.as_dict()
    line = runs["smooth"].report.summary("kitten-femus.off", "out.vtu")
    assert f"{lifted.sum()} vertices on the smooth surface" in line


def test_the_lift_makes_neither_figure_worse(data_meshes):
    # gpp-knot: the remesh takes the native run (the input, polished); lifting all of its
    # moved vertices raised the share of angles below 30 degrees 13.76% -> 15.07%, now
    # the vertices of the cells it makes worse stay on the triangles, ring by ring
    runs = {s: remesh(data_meshes / "gpp-knot.obj", projection=s) for s in ("flat", "smooth")}
    flat, smooth = runs["flat"].report, runs["smooth"].report
    assert smooth["structure"] == flat["structure"]
    assert smooth["finish_vertices_lifted"] > 0
    assert smooth["output_min_angle_deg"] >= flat["output_min_angle_deg"]
    assert smooth["output_share_below_30_deg"] <= flat["output_share_below_30_deg"]
    assert smooth["folds"] == 0
    assert smooth["deviation_input_to_output"] <= smooth["max_deviation"]
