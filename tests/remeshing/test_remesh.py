"""Quasiconformal remeshing (paper Section 6.2): ``qcfem.remeshing.driver`` and ``qcfem remesh``.

Two generated meshes of the kinds users bring: an irregular genus-1 surface
(a torus with jittered vertices, pushed back onto the exact torus) and a
marching-cubes isosurface full of slivers (pyvista's contour of an implicit
torus; min angle 0.04 deg, 10% of the angles below 30 deg).  The remesher
must return no folds, a smallest angle not below the input's and far fewer
angles below 30 degrees, with every vertex on the input surface and the
input within 0.5% of the output (measured: 0.46% and 0.48%, the chords of
these coarse meshes).
"""

import json

import numpy as np
import pytest

import qcfem
from qcfem.cli import main
from qcfem.examples import shapes
from qcfem.geometry import metrics
from qcfem.geometry.metrics import angle_statistics
from qcfem.options import REMESH_ITERATION, RemeshOptions
from qcfem.remeshing import passes
from qcfem.remeshing.driver import remesh
from qcfem.remeshing.passes import repair_folds


def jittered_torus(seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Torus (R = 1, r = 0.4) with its grid jittered along the surface."""
    n, m = 56, 22
    points, cells = shapes.torus(n, m, major=1.0, minor=0.4)
    rng = np.random.default_rng(seed)
    u = np.arctan2(points[:, 1], points[:, 0]) + 0.35 * (2 * np.pi / n) * rng.uniform(
        -1, 1, len(points)
    )
    rho = np.hypot(points[:, 0], points[:, 1]) - 1.0
    v = np.arctan2(points[:, 2], rho) + 0.35 * (2 * np.pi / m) * rng.uniform(-1, 1, len(points))
    out = np.column_stack(
        [(1 + 0.4 * np.cos(v)) * np.cos(u), (1 + 0.4 * np.cos(v)) * np.sin(u), 0.4 * np.sin(v)]
    )
    return out, cells


def sliver_torus() -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes isosurface of a torus: the slivers of a contouring."""
    pv = pytest.importorskip("pyvista")
    grid = pv.ImageData(dimensions=(24, 24, 24), spacing=(0.1,) * 3, origin=(-1.15,) * 3)
    x, y, z = grid.points.T
    grid["v"] = (np.sqrt(x**2 + y**2) - 0.7) ** 2 + z**2 - 0.35**2
    surf = grid.contour([0.0], scalars="v").triangulate().clean()
    return np.asarray(surf.points, dtype=np.float64), surf.faces.reshape(-1, 4)[:, 1:].copy()


@pytest.mark.parametrize("make", [jittered_torus, sliver_torus], ids=["jittered", "slivers"])
def test_remesh_improves_without_folds_and_stays_on_the_surface(make):
    points, cells = make()
    before = angle_statistics(points, cells)
    result = remesh(points, cells)
    report = result.report
    after = angle_statistics(result.points, cells)
    print(
        f"\n{make.__name__}: {report['structure']} min angle {before['min_angle_deg']:.2f} -> "
        f"{after['min_angle_deg']:.2f}, below 30 {before['share_below_30_deg']:.3f} -> "
        f"{after['share_below_30_deg']:.3f}, deviation {report['deviation_output_to_input']:.1e}"
        f" / {report['deviation_input_to_output']:.1e}, |mu| {report['mu_abs_mean']:.3f}/"
        f"{report['mu_abs_max']:.3f}, {report['seconds']:.1f} s"
    )
    assert metrics.folds(points, result.points, cells).size == 0 == report["folds"]
    assert after["min_angle_deg"] > 5 * before["min_angle_deg"]  # 3.1 -> 31, 0.04 -> 27
    assert after["share_below_30_deg"] < 0.05 * before["share_below_30_deg"]
    size = metrics.extent(points)
    # the default projection puts the moved vertices on the smooth surface: within the
    # deviation limit of the input both ways, nearer the torus than the triangles are
    assert metrics.distance_to_surface(result.points, points, cells).max() < 5e-3 * size
    assert metrics.distance_to_surface(points, result.points, cells).max() < 5e-3 * size
    assert report["finish_vertices_lifted"] > 0
    assert report["output_min_angle_deg"] == pytest.approx(after["min_angle_deg"])
    assert np.abs(result.mu).max() < 1
    flat = remesh(points, cells, projection="flat")  # on the input's triangles
    assert metrics.distance_to_surface(flat.points, points, cells).max() < 1e-9 * size
    assert metrics.distance_to_surface(points, flat.points, cells).max() < 5e-3 * size
    assert "finish_vertices_lifted" not in flat.report


def test_repair_folds_puts_back_only_what_is_needed():
    """One folded cell: its vertices (and only as many rings as needed) go back."""
    points, cells = shapes.rectangle(20, 20, perturb=0.2, seed=2)
    boundary = qcfem.create_surface_mesh(points, cells).boundary_vertices
    image = points.copy()
    image[~boundary] += 0.02  # a harmless shift ...
    v = np.flatnonzero(~boundary)[150]
    image[v] += [0.15, 0.15, 0.0]  # ... and one vertex pushed across its neighbours
    assert metrics.folds(points, image, cells).size > 0
    repaired, back = repair_folds(image, points, cells, ~boundary)
    assert metrics.folds(points, repaired, cells).size == 0
    assert 1 <= back < 0.15 * (~boundary).sum()  # a neighbourhood, not the mesh
    moved = np.any(repaired != points, axis=1)
    assert moved.sum() > 0.5 * (~boundary).sum()  # the harmless shift stays


def test_repair_folds_stops_when_stuck(monkeypatch):
    """A fold made by a vertex the repair may not move (a sliding boundary vertex
    pushed inwards): the repair stops once the region no longer grows (before: one
    pass per vertex of the mesh, 62 s of a 5000-cell remesh with sliding), and with
    ``keep_stuck`` leaves the interior away from the fold as it was."""
    points, cells = shapes.rectangle(20, 20, perturb=0.2, seed=2)
    boundary = qcfem.create_surface_mesh(points, cells).boundary_vertices
    image = points.copy()
    image[~boundary] += [0.01, 0.0, 0.0]  # a harmless shift ...
    b = np.flatnonzero(boundary & (points[:, 1] == points[:, 1].min()))[5]
    image[b] += [0.0, 0.3, 0.0]  # ... and a bottom boundary vertex pushed far inwards
    assert metrics.folds(points, image, cells).size > 0
    calls = []
    real = passes.folds
    monkeypatch.setattr(passes, "folds", lambda *a: calls.append(1) or real(*a))
    kept, back = repair_folds(image, points, cells, ~boundary, keep_stuck=True)
    assert 0 < len(calls) < 30  # relax passes and a few rings, not one per vertex
    assert metrics.folds(points, kept, cells).size > 0  # left for unslide_folds
    assert 1 <= back < 0.5 * (~boundary).sum()
    far = ~boundary & (np.linalg.norm(points - points[b], axis=1) > 0.6)
    assert np.array_equal(kept[far], image[far])
    calls.clear()
    reverted, back = repair_folds(image, points, cells, ~boundary)
    assert 0 < len(calls) < 30
    assert np.array_equal(reverted[~boundary], points[~boundary])  # everything movable back
    assert back == (~boundary).sum()


def test_remesh_cli_report_and_pictures(tmp_path):
    points, cells = jittered_torus(seed=3)
    qcfem.write_surface(tmp_path / "in.vtu", points, cells)
    args = ["remesh", str(tmp_path / "in.vtu"), "-o", str(tmp_path / "out.vtu"), "--quiet"]
    args += ["--report", str(tmp_path / "r.json"), "--picture", str(tmp_path / "p.png")]
    args += ["--histogram", str(tmp_path / "h.png")]
    assert main(args) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    for key in (
        "input_min_angle_deg",
        "output_min_angle_deg",
        "input_share_below_30_deg",
        "output_share_below_30_deg",
        "output_angle_std_deg",
        "deviation_output_to_input",
        "deviation_input_to_output",
        "folds",
        "structure",
        "weight",
        "stop_reason",
        "best_iteration",
        "mu_abs_mean",
        "mu_abs_max",
        "input_mu_abs_max",
        "tried",
        "map_min_angle_deg",
        "map_share_below_30_deg",
        "finish_sweeps",
        "finish_vertices_polished",
    ):
        assert key in report, key
    out = qcfem.read_surface(tmp_path / "out.vtu")
    assert np.array_equal(out.cells, cells)
    meshio = pytest.importorskip("meshio")
    vtu = meshio.read(tmp_path / "out.vtu")  # the same ParaView fields as qcfem map
    assert {"source", "displacement"} <= set(vtu.point_data)
    assert {"mu_re", "mu_im", "mu_abs", "K", "stretch"} <= set(vtu.cell_data)
    assert np.allclose(vtu.point_data["displacement"], out.points - points, atol=1e-12)
    assert report["output_share_below_30_deg"] < report["input_share_below_30_deg"]
    assert report["output_min_angle_deg"] >= report["input_min_angle_deg"]
    # where the time went: the maps and the finishing passes, within the whole
    assert 0 < report["seconds_map"] and 0 < report["seconds_finish"]
    assert report["seconds_map"] + report["seconds_finish"] < report["seconds"]
    image = pytest.importorskip("matplotlib.image")
    for name in ("p.png", "h.png"):
        pixels = image.imread(tmp_path / name)
        assert pixels.std() > 0.05  # not blank
    assert image.imread(tmp_path / "h.png").shape[1] == 1200  # |mu| and angle panels
    assert (
        main(
            [
                "remesh",
                str(tmp_path / "in.vtu"),
                "-o",
                str(tmp_path / "x.vtu"),
                "--max-iter",
                "0",
                "--quiet",
            ]
        )
        == 2
    )


def test_remesh_cli_off_output_has_its_sidecar(tmp_path):
    """-o x.off holds no cell data: the arrays go to x.npz, as for qcfem map."""
    points, cells = jittered_torus(seed=5)
    qcfem.write_surface(tmp_path / "in.off", points, cells)
    assert main(["remesh", str(tmp_path / "in.off"), "-o", str(tmp_path / "x.off"), "--quiet"]) == 0
    sidecar = np.load(tmp_path / "x.npz")
    out = qcfem.read_surface(tmp_path / "x.off")
    assert np.allclose(sidecar["displacement"], out.points - points, atol=1e-9)
    assert sidecar["mu"].shape == (len(cells),) and np.abs(sidecar["mu"]).max() < 1


def test_remesh_cli_merges_a_triangle_soup(tmp_path):
    """A .vtu soup (every cell its own three vertices) cannot move a vertex: the output is
    the input.  With --merge-vertices it is the jittered torus again, remeshed: the
    distinct positions in first-index order, fewer angles below 30 degrees, the count
    in the report."""
    points, cells = jittered_torus(seed=3)
    soup = points[cells].reshape(-1, 3)
    qcfem.write_surface(tmp_path / "soup.vtu", soup, np.arange(soup.shape[0]).reshape(-1, 3))
    plain, joined = tmp_path / "plain.vtu", tmp_path / "joined.vtu"
    args = ["remesh", str(tmp_path / "soup.vtu"), "--quiet", "--report"]
    assert main([*args, str(tmp_path / "p.json"), "-o", str(plain)]) == 0
    assert main([*args, str(tmp_path / "j.json"), "-o", str(joined), "--merge-vertices"]) == 0
    assert json.loads((tmp_path / "p.json").read_text())["output_equals_input"]
    report = json.loads((tmp_path / "j.json").read_text())
    out = qcfem.read_surface(joined)
    first = np.unique(cells.ravel(), return_index=True)[1]  # where each vertex first appears
    order = cells.ravel()[np.sort(first)]
    assert out.points.shape == points.shape and report["merged_vertices"] == len(soup) - len(points)
    renumber = np.empty(len(points), dtype=np.int64)
    renumber[order] = np.arange(len(points))
    assert np.array_equal(out.cells, renumber[cells])
    assert report["folds"] == 0
    assert report["output_share_below_30_deg"] < report["input_share_below_30_deg"]


def test_remesh_of_a_dolfinx_mesh_with_a_seam_cut_open():
    """``gpp-eight.open.off`` has 48 seams cut open (two vertices at one position).  On a
    dolfinx mesh the map's fixed boundary values came back with 1e-16 of round-off,
    which parted the copies: the crossing check saw the cells that meet there as 61
    crossing pairs and put all 718 moved vertices back (output = input, 21.42 degrees).
    Fixed vertices are now the input's bit for bit."""
    from mpi4py import MPI

    from qcfem.examples import data_mesh
    from qcfem.mesh.surface import create_surface_mesh

    data = qcfem.read_surface(data_mesh("gpp-eight.open.off"))
    mesh = create_surface_mesh(data.points, data.cells, MPI.COMM_SELF).mesh
    r = remesh(mesh).report
    assert r["finish_vertices_uncrossed"] == 0 and r["output_crossing_pairs"] == 0
    assert not r["output_equals_input"] and r["folds"] == 0
    assert r["output_min_angle_deg"] > 24.0  # measured: 24.21 (the input's order: 24.26)


def test_two_components():
    """Two separate tori: remeshed together under the normal constraint; the area
    constraint cannot share the area between them and says so."""
    p1, c1 = jittered_torus(seed=1)
    p2, c2 = jittered_torus(seed=2)
    points = np.vstack([p1, 0.5 * p2 + [3.0, 0.0, 0.0]])
    cells = np.vstack([c1, c2 + len(p1)])
    result = remesh(points, cells, iteration=REMESH_ITERATION.replace(max_iter=30))
    r = result.report
    assert r["components"] == 2 and r["boundary_loops"] == 0
    assert r["folds"] == 0 and r["output_min_angle_deg"] > r["input_min_angle_deg"]
    assert r["deviation_input_to_output"] <= 5e-3 and r["deviation_output_to_input"] <= 5e-3
    with pytest.raises(qcfem.InputError, match="2 separate components"):
        remesh(points, cells, constraint="area", iteration=REMESH_ITERATION.replace(max_iter=5))


def far_apart_tori() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A torus and one 10x smaller, 20 of its sizes away: points, cells and the
    component of each vertex."""
    p1, c1 = jittered_torus(seed=1)
    p2, c2 = jittered_torus(seed=2)
    points = np.vstack([p1, 0.1 * p2 + [40.0, 0.0, 0.0]])
    cells = np.vstack([c1, c2 + len(p1)])
    return points, cells, np.repeat([0, 1], [len(p1), len(p2)])


def test_each_component_stays_within_the_limit_of_its_own_size():
    """The deviation limit is relative to each component's size: with the size of the
    whole (15x the large torus's) as the limit's, the input ended 0.54% and 0.53% of
    their own sizes from the output."""
    points, cells, part = far_apart_tori()
    result = remesh(points, cells, iteration=REMESH_ITERATION.replace(max_iter=10))
    r = result.report
    assert r["components"] == 2 and r["folds"] == 0
    assert r["output_min_angle_deg"] > r["input_min_angle_deg"]
    ratios = []
    for k in (0, 1):
        mine = part == k
        size = metrics.extent(points[mine])
        local = cells[mine[cells[:, 0]]]
        d = metrics.distance_to_surface(points[mine], result.points, local)
        ratios.append(d.max() / size)
        moved = np.linalg.norm(result.points[mine] - points[mine], axis=1).max() / size
        assert moved > 1e-3  # both were remeshed
    assert max(ratios) <= r["max_deviation"] * (1 + 1e-9)
    assert r["deviation_input_to_output"] == pytest.approx(max(ratios), rel=1e-9)
    assert "of its component's size" in r.summary("two.off", "out.vtu")


@pytest.mark.parametrize("where", [0, -1])
def test_a_vertex_of_no_cell_changes_nothing(where):
    """An unused vertex off the surface (first or last) is kept and ignored: the
    remesh moves the others as without it (before, the deviation check measured it
    against the output, found it far, and put every vertex back)."""
    points, cells = jittered_torus()
    without = remesh(points, cells, iteration=REMESH_ITERATION.replace(max_iter=5))
    extra = 3.0 * np.ptp(points, axis=0)  # far off the torus
    if where == 0:
        points2, cells2 = np.vstack([extra, points]), cells + 1
    else:
        points2, cells2 = np.vstack([points, extra]), cells
    result = remesh(points2, cells2, iteration=REMESH_ITERATION.replace(max_iter=5))
    kept = np.arange(len(points2)) != (where % len(points2))
    assert np.array_equal(result.points[~kept], extra[None, :])
    size = np.ptp(points, axis=0).max()
    assert np.abs(result.points[kept] - without.points).max() < 1e-9 * size
    assert result.report["vertices_put_back"] == without.report["vertices_put_back"]
    assert result.report["output_min_angle_deg"] > result.report["input_min_angle_deg"]


def test_slide_boundary():
    """A square whose grid lines crowd towards two sides: fixed boundary vertices keep
    their slivers (3.1 -> 3.3 deg); sliding along the sides evens them out (-> 33.1 deg),
    with every boundary vertex on its side and the four corners where they were.  The
    sides are straight, so the default slides them too, to the same mesh."""
    from qcfem.mesh.validate import validate_surface
    from qcfem.remeshing.sliding import BoundaryCurves

    points, cells = shapes.rectangle(12, 12)
    points[:, 0] **= 2.0
    points[:, 1] **= 1.6
    options = RemeshOptions(iteration=REMESH_ITERATION.replace(max_iter=60))
    fixed = remesh(points, cells, options=options, slide_boundary="none").report
    assert fixed["slide_boundary"] == "none" and fixed["boundary_vertices_sliding"] is None
    result = remesh(points, cells, options=options, slide_boundary=True)
    default = remesh(points, cells, options=options)
    assert default.report["slide_boundary"] == "straight"
    assert default.report["output_min_angle_deg"] > 30.0
    assert default.report["boundary_vertices_sliding"] == 44
    r, out = result.report, result.points
    assert r["folds"] == 0 and r["slide_boundary"] == "all"
    assert r["output_min_angle_deg"] > 30.0 > fixed["output_min_angle_deg"]
    assert r["boundary_vertices_fixed"] == 4 and r["boundary_vertices_sliding"] == 44
    side = np.min(np.abs(np.stack([out[:, 0], out[:, 0] - 1, out[:, 1], out[:, 1] - 1])), axis=0)
    curves = BoundaryCurves(points, validate_surface(points, cells).boundary_edges)
    boundary = curves.fixed | curves.sliding
    assert side[boundary].max() < 1e-12
    assert np.array_equal(out[curves.fixed], points[curves.fixed])
    assert np.abs(out[curves.sliding] - points[curves.sliding]).max() > 0.02  # they did slide


def test_slide_boundary_of_a_strongly_graded_square():
    """``bench_downstream``'s square under ``(x, y) -> (x^3, y^3)``, smaller: the nearest
    edge midpoints of a vertex sliding near a corner are all on the other side there
    (they took it across, 476 folds, 2502 of 2601 vertices put back), and the map's
    free boundary bulged; with the exact closest point and the slide penalty the map
    comes near the uniform grid: 0.01 -> 37.6 degrees (before: 1422 vertices put back
    and 0.01; bench_downstream's grid, the other diagonals: 40.9, before 18.6 at weight
    0.5)."""
    points, cells = shapes.rectangle(50, 50)
    points[:, :2] **= 3.0
    result = remesh(points, cells, slide_boundary=True)
    r, out = result.report, result.points
    assert r["input_min_angle_deg"] < 0.1
    assert r["weight"] == 1.0 and r["vertices_put_back"] == 0 and r["folds"] == 0
    assert r["output_min_angle_deg"] > 35.0  # measured: 37.6
    side = np.min(np.abs(np.stack([out[:, 0], out[:, 0] - 1, out[:, 1], out[:, 1] - 1])), axis=0)
    boundary = qcfem.create_surface_mesh(points, cells).boundary_vertices
    assert side[boundary].max() < 1e-12


def test_slide_boundary_keeps_vertices_of_one_cell():
    """A boundary vertex of a single cell has that cell's two edges as its boundary:
    sliding either way flattens the cell, so it stays (it turns by less than a
    corner's 30 degrees on ``gpp-face.obj``).  The face's valence map with sliding:
    smallest angle 0.59 degrees before, 2.9 now; below the input's 4.6, so the run
    taken keeps the boundary fixed."""
    from qcfem.examples import data_mesh
    from qcfem.mesh.validate import validate_surface
    from qcfem.remeshing.sliding import BoundaryCurves, single_cell_vertices

    data = qcfem.read_surface(data_mesh("gpp-face.obj"))
    points, cells = data.points, data.cells
    valid = validate_surface(points, cells)
    edges = valid.boundary_edges
    ears = single_cell_vertices(cells, points.shape[0]) & valid.boundary_vertices
    assert ears.sum() >= 1
    assert np.all(BoundaryCurves(points, edges).sliding[ears].any())  # they would slide
    curves = BoundaryCurves(points, edges, pinned=ears)
    assert curves.fixed[ears].all() and not curves.sliding[ears].any()
    result = remesh(points, cells, structure="valence", finish=False, slide_boundary=True)
    sliding = result.report["tried"][0]
    assert sliding["boundary"] == "sliding" and sliding["output_min_angle_deg"] > 2.0  # 2.94
    assert result.report["boundary"] == "fixed"
    assert result.report["output_min_angle_deg"] >= result.report["input_min_angle_deg"]
    assert np.array_equal(result.points[ears], points[ears])


def test_sliding_copies_of_fixed_vertices_are_fixed():
    """``gpp-eight.open.off`` is cut open along seams (two vertices at one position).
    Its four loops are smooth, so each gets two fixed vertices; their copies on the
    other side of a seam are fixed too (16 fixed, 80 sliding; before 8 and 88).  The
    map of a distributed mesh marks fixed vertices by position, and fixed them
    already: its sliding run differed from the arrays' (18.89 against 19.34 degrees)."""
    from qcfem.examples import data_mesh
    from qcfem.mesh.validate import validate_surface
    from qcfem.remeshing.sliding import BoundaryCurves

    data = qcfem.read_surface(data_mesh("gpp-eight.open.off"))
    valid = validate_surface(data.points, data.cells)
    curves = BoundaryCurves(data.points, valid.boundary_edges)
    assert (curves.num_fixed, curves.num_sliding) == (16, 80)
    rows = np.ascontiguousarray(data.points).view([("", float)] * 3).ravel()
    at_fixed = np.isin(rows, rows[curves.fixed]) & (curves.fixed | curves.sliding)
    assert np.array_equal(at_fixed, curves.fixed)
    assert np.array_equal(curves.marker()(data.points.T), curves.fixed)


def test_slide_boundary_never_worse_than_fixed():
    """``gpp-eight.open.off``: sliding at weight 1 lowers the smallest angle below the
    input's (18.89 against 21.42 degrees), which before sent ``auto`` to weight 0.5
    (21.42 degrees, 2.65% below 30).  Now the same weight runs with the boundary kept
    fixed, and the result is the remesh without --slide-boundary (24.26 degrees), which
    the summary says."""
    from qcfem.examples import data_mesh

    path = data_mesh("gpp-eight.open.off")
    fixed = remesh(path)
    result = remesh(path, slide_boundary=True)
    r = result.report
    assert [(t["weight"], t["boundary"]) for t in r["tried"]] == [(1.0, "sliding"), (1.0, "fixed")]
    assert r["tried"][0]["stop_reason"] == "probe"
    assert r["tried"][0]["output_min_angle_deg"] < r["input_min_angle_deg"]
    assert r["boundary"] == "fixed" and "boundary" not in fixed.report
    size = np.ptp(fixed.points, axis=0).max()
    assert np.abs(result.points - fixed.points).max() < 1e-9 * size
    assert r["output_min_angle_deg"] == pytest.approx(fixed.report["output_min_angle_deg"])
    assert "boundary kept fixed" in r.summary("in.off", "out.vtu")


def test_sliding_projection_is_the_closest_point_on_the_loop():
    """Against every edge of the loop, brute force: points near a strongly graded
    boundary (edges 1e-5 to 0.06 long) and far from it."""
    from qcfem.mesh.validate import validate_surface
    from qcfem.remeshing.sliding import BoundaryCurves

    points, cells = shapes.rectangle(30, 30)
    points[:, :2] **= 3.0
    edges = validate_surface(points, cells).boundary_edges
    curves = BoundaryCurves(points, edges)
    rng = np.random.default_rng(4)
    image = points.copy()
    v = np.flatnonzero(curves.sliding)
    image[v, :2] += rng.normal(scale=0.05, size=(v.size, 2))
    out = curves.project(image)
    a, b = points[edges[:, 0]], points[edges[:, 1]]
    ab = b - a
    q = image[v][:, None, :]
    t = np.clip(((q - a) * ab).sum(axis=2) / (ab * ab).sum(axis=1), 0, 1)
    best = np.sqrt((((a + t[..., None] * ab) - q) ** 2).sum(axis=2)).min(axis=1)
    got = np.linalg.norm(out[v] - image[v], axis=1)
    assert np.abs(got - best).max() < 1e-12
    assert np.array_equal(out[~curves.sliding], image[~curves.sliding])


def test_smooth_boundary_loop_keeps_two_vertices():
    """A circle has no corner: two of its vertices stay, so it cannot turn."""
    from qcfem.remeshing.sliding import BoundaryCurves

    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    points = np.c_[np.cos(t), np.sin(t), np.zeros_like(t)]
    edges = np.c_[np.arange(40), (np.arange(40) + 1) % 40]
    curves = BoundaryCurves(points, edges)
    assert np.flatnonzero(curves.fixed).tolist() == [0, 20]
    moved = points + 0.05 * np.c_[-np.sin(t), np.cos(t), np.zeros_like(t)]  # along the loop
    back = curves.project(moved)
    radius = np.linalg.norm(back[:, :2], axis=1)[curves.sliding]  # on the polygon's chords
    assert radius.min() >= np.cos(np.pi / 40) - 1e-12 and radius.max() <= 1 + 1e-12
    turned = np.angle(np.exp(1j * (np.arctan2(back[:, 1], back[:, 0]) - t)))[curves.sliding]
    assert np.abs(turned - 0.05).max() < 5e-3  # each went 0.05 along the loop
    assert np.array_equal(back[curves.fixed], moved[curves.fixed])  # fixed ones untouched


def test_remesh_report_is_typed_and_gives_the_report_dict():
    """RemeshReport: as_dict() in the report's key order (a map's run before the
    output figures, the native run's after the |mu| ones), read-only item access, the
    CLI's summary line; an unknown keyword names itself."""
    import dataclasses

    points, cells = jittered_torus(seed=6)
    report = remesh(points, cells, iteration=REMESH_ITERATION.replace(max_iter=3)).report
    figures = report.as_dict()
    json.dumps(figures)
    head = ["vertices", "cells", "constraint", "components", "slide_boundary"]
    head += ["boundary_vertices_fixed", "boundary_vertices_sliding", "boundary_loops"]
    head += ["structure", "weight", "input_min_angle_deg", "input_max_angle_deg"]
    head += ["input_angle_std_deg", "input_share_below_30_deg"]
    run = ["start", "iterations", "stop_reason", "best_iteration", "solver", "vertices_put_back"]
    run += ["map_min_angle_deg", "map_share_below_30_deg", "finish_sweeps"]
    run += ["finish_vertices_polished", "finish_vertices_put_back"]
    run += ["finish_vertices_lifted"]  # the default projection: smooth
    run += ["finish_vertices_uncrossed", "output_crossing_pairs"]  # of the run taken
    output = ["output_min_angle_deg", "output_max_angle_deg", "output_angle_std_deg"]
    output += ["output_share_below_30_deg", "folds", "deviation_output_to_input"]
    output += ["deviation_input_to_output"]
    mu = ["mu_abs_mean", "mu_abs_max", "mu_abs_min", "mu_abs_std"]
    mu += [f"input_{k}" for k in mu]
    tail = ["tried", "processes", "seconds", "seconds_map", "seconds_finish"]
    counts = ["output_cells_below_10_deg", "output_cells_below_30_deg"]  # added later: last
    tail += ["input_cells_below_10_deg", "input_cells_below_30_deg", *counts]
    tail += ["max_deviation", "output_equals_input", "worse_than_input", "movable_vertices"]
    tail += ["crease_vertices", "fixed_min_angle_deg", "crease_vertices_slid"]
    assert list(figures) == head + run + output + mu + tail
    assert list(figures["tried"][0]) == ["weight", *run, *output, *counts]
    assert report["folds"] == report.accepted.output.folds == figures["folds"]
    assert "tried" in report and "nothing" not in report and report.get("nothing", 7) == 7
    assert report.keys() == list(figures)
    with pytest.raises(KeyError):
        report["nothing"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        report.weight = 0.0  # type: ignore[misc]
    native = dataclasses.replace(
        report, accepted=dataclasses.replace(report.accepted, stop_reason="native", solver=None)
    )
    native_run = run[:4] + ["vertices_put_back", "solver"] + run[6:]
    assert list(native.as_dict()) == head + output + mu + native_run + tail
    line = report.summary("in.off", "out.off")
    assert line.startswith(f"remesh of in.off ({report['structure']}): min angle ")
    assert line.endswith(f"{report['seconds']:.1f} s -> out.off") and "% -> " in line
    with pytest.raises(qcfem.InputError, match="max_iter"):
        remesh(points, cells, max_iter=3)


def diagonal_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The unit square's ``n x n`` grid with every diagonal from lower left to upper
    right, as ``bench_downstream``'s: two corners' triangles have three boundary
    vertices."""
    t = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(t, t, indexing="xy")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    v0 = (j * (n + 1) + i).ravel()
    cells = np.concatenate(
        [np.stack([v0, v0 + 1, v0 + n + 2], 1), np.stack([v0, v0 + n + 2, v0 + n + 1], 1)]
    )
    return points, cells


def test_a_graded_square_gives_the_input_back_and_says_so():
    """A grid graded towards a corner (``(x, y) -> (x^3, y^3)``): its smallest angle is a
    cell of three boundary vertices and every map raises the share below 30 degrees,
    so nothing can improve.  The finishing passes then take no polish that betters
    neither figure (before, 77 vertices moved, the largest angle 90 -> 149 degrees,
    the same two figures), and the output is the input bit for bit.  The grid's
    diagonals run as ``bench_downstream``'s, not as ``shapes.rectangle``'s: graded that
    way, the polishing lowers the share below 30 degrees (25.2% -> 24.9%)."""
    points, cells = diagonal_grid(20)
    points[:, :2] **= 3.0
    result = remesh(points, cells, slide_boundary="none")
    report = result.report
    assert np.array_equal(result.points, points)
    assert report.unchanged and report.output_equals_input
    assert report.accepted.finish.finish_vertices_polished == 0
    line = report.summary("graded.off", "out.vtu")
    assert "no improvement: output = input (" in line and "smooth surface" not in line
    # and why the smallest angle cannot rise: its cell has three fixed boundary vertices
    on_boundary = np.isin(points[:, :2], (0.0, 1.0)).any(axis=1)
    fixed = on_boundary[cells].all(axis=1)
    expected = np.degrees(metrics.interior_angles(points, cells[fixed])).min()
    assert report["fixed_min_angle_deg"] == pytest.approx(expected, rel=1e-12)
    assert report["fixed_min_angle_deg"] == pytest.approx(report["input_min_angle_deg"])
    hint = "the smallest angle is in a cell with no vertex free to move (--slide-boundary"
    assert hint in line
    # sliding, the corner cell's other boundary vertices move: no such cell is left;
    # the sides are straight, so they slide by default
    for slide in ("all", "straight"):
        sliding = remesh(points, cells, slide_boundary=slide).report
        assert sliding["fixed_min_angle_deg"] is None
        assert "no vertex free to move" not in sliding.summary("graded.off", "out.vtu")
        assert sliding["output_min_angle_deg"] > 100 * report["input_min_angle_deg"]


def test_a_mesh_no_remesh_can_better_comes_back_at_once():
    """A grid of right isosceles triangles: no angle below 30 degrees, and its smallest
    (45) is at the corner cells, whose vertices are all fixed boundary vertices; no map
    is run (before, the three blends were probed and rejected, 0.36 s).  In any position,
    orientation and size.  With a sliding boundary the corner cells have free vertices
    and the maps run."""
    points, cells = diagonal_grid(12)
    rng = np.random.default_rng(2)
    turn, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    for p in (points, 1e3 * points @ turn.T + [5e4, -2e4, 1e4]):
        result = remesh(p, cells, slide_boundary="none")
        report = result.report
        assert np.array_equal(result.points, p) and report.output_equals_input
        assert [t.run.stop_reason for t in report.tried] == ["native"]
        line = report.summary("grid.off", "out.vtu")
        assert "no angle is below 30 deg and the smallest is in a cell with no vertex" in line
    for slide in ("all", "straight"):
        sliding = remesh(points, cells, slide_boundary=slide).report
        assert any(t.run.mapped for t in sliding.tried)


def test_no_fixed_cell_hint_where_the_smallest_angle_can_rise():
    """A closed surface has no fixed cell (``fixed_min_angle_deg`` is ``None``); a square
    whose worst cell has an interior vertex has fixed cells (its corners' triangles) but
    the summary does not blame them."""
    closed = remesh(*jittered_torus()).report
    assert closed["fixed_min_angle_deg"] is None
    assert "no vertex free to move" not in closed.summary("torus.off", "out.vtu")
    points, cells = diagonal_grid(12)
    rng = np.random.default_rng(4)
    inner = ~np.isin(points[:, :2], (0.0, 1.0)).any(axis=1)
    points[inner, :2] += rng.uniform(-0.3, 0.3, (inner.sum(), 2)) / 12
    report = remesh(points, cells, slide_boundary="none").report
    assert report["fixed_min_angle_deg"] == pytest.approx(45.0, rel=1e-12)  # the corners'
    assert report["fixed_min_angle_deg"] > report["input_min_angle_deg"]
    assert "no vertex free to move" not in report.summary("square.off", "out.vtu")


def test_polishing_is_not_held_by_input_positions_near_the_output_elsewhere(data_meshes):
    """``fertility-femus``: the polishing's fidelity test sets no bound for an input
    position farther than the limit from a moved star's cells but within it of the
    output (it is near the output at cells the move leaves alone).  Before, such
    positions were held no farther than they were: the smallest angle ended at 14.61
    degrees and the share below 30 degrees at 5.33%; now 14.91 and 5.26%, with every
    input vertex still within 0.5% of the output."""
    result = remesh(data_meshes / "fertility-femus.off")
    out = result.report.accepted.output
    assert out.angles.min_angle_deg > 14.8 and out.angles.share_below_30_deg < 0.053
    assert out.folds == 0 and out.deviation_input_to_output <= 0.005
