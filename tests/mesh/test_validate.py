"""Tests of qcfem.mesh.validate: checks, reorientation and topology of surface meshes."""

import re
from pathlib import Path

import numpy as np
import pytest

from qcfem.errors import MeshError
from qcfem.examples import shapes
from qcfem.mesh.io import merge_coincident_vertices, read_surface
from qcfem.mesh.validate import DEGENERATE_RATIO, ValidSurface, validate_surface

# ----------------------------------------------------------------------------------------
# meshes


def grid_cells(
    nx: int, ny: int, quads: bool = False, *, periodic_x: bool = False, periodic_y: bool = False
) -> np.ndarray:
    """Counterclockwise cells of an nx-by-ny grid of vertices ``i * ny + j``."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    keep = (i < nx - 1 + periodic_x) & (j < ny - 1 + periodic_y)
    i, j = i[keep], j[keep]
    a, b = i * ny + j, (i + 1) % nx * ny + j
    c, d = (i + 1) % nx * ny + (j + 1) % ny, i * ny + (j + 1) % ny
    if quads:
        return np.column_stack([a, b, c, d])
    return np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def square(nx: int = 5, ny: int = 4, quads: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A flat grid on [0, 1]^2 with nx * ny vertices."""
    x, y = np.meshgrid(np.linspace(0, 1, nx), np.linspace(0, 1, ny), indexing="ij")
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]), grid_cells(nx, ny, quads)


def torus(nu: int = 8, nv: int = 6, quads: bool = False) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(
        np.arange(nu) * 2 * np.pi / nu, np.arange(nv) * 2 * np.pi / nv, indexing="ij"
    )
    radius = 2 + np.cos(v.ravel())
    points = np.column_stack(
        [radius * np.cos(u.ravel()), radius * np.sin(u.ravel()), np.sin(v.ravel())]
    )
    return points, grid_cells(nu, nv, quads, periodic_x=True, periodic_y=True)


def cylinder(nu: int = 8, nz: int = 3) -> tuple[np.ndarray, np.ndarray]:
    u, z = np.meshgrid(np.arange(nu) * 2 * np.pi / nu, np.arange(nz), indexing="ij")
    points = np.column_stack([np.cos(u.ravel()), np.sin(u.ravel()), z.ravel()])
    return points, grid_cells(nu, nz, periodic_x=True)


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    return points, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def quad_cube() -> tuple[np.ndarray, np.ndarray]:
    points = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        dtype=float,
    )
    cells = np.array(
        [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    )
    return points, cells


def moebius(n: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """A Möbius strip: n squares (two triangles each) with a half twist."""
    t = np.arange(n) * 2 * np.pi / n
    points = np.concatenate(
        [
            np.column_stack(
                [
                    np.cos(t) * (1 + s * np.cos(t / 2) / 2),
                    np.sin(t) * (1 + s * np.cos(t / 2) / 2),
                    s * np.sin(t / 2) / 2,
                ]
            )
            for s in (-1.0, 1.0)
        ]
    )
    top, bottom = np.arange(n), n + np.arange(n)
    a, b = top, np.append(top[1:], bottom[0])  # the twist: top n-1 continues as bottom 0
    c, d = np.append(bottom[1:], top[0]), bottom
    cells = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return points, cells


def flip(cells: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Reverse the given cells, keeping their first edge on the same vertex pair."""
    out = cells.copy()
    out[which] = cells[which][:, [1, 0, 2] if cells.shape[1] == 3 else [1, 0, 3, 2]]
    return out


def directed_edges(cells: np.ndarray) -> np.ndarray:
    return np.column_stack([cells.ravel(), np.roll(cells, -1, axis=1).ravel()])


def assert_consistent(surface: ValidSurface) -> None:
    """Every interior edge is traversed once in each direction, boundary edges once."""
    half = directed_edges(surface.cells)
    assert np.unique(half, axis=0).shape[0] == half.shape[0]  # no edge twice the same way
    forward = {tuple(e) for e in half.tolist()}
    unpaired = np.array([(a, b) for a, b in half.tolist() if (b, a) not in forward])
    assert len(unpaired) == len(surface.boundary_edges)
    if len(unpaired):
        assert {tuple(e) for e in surface.boundary_edges.tolist()} == set(map(tuple, unpaired))


def numbers_in(message: str) -> set[int]:
    return {int(x) for x in re.findall(r"(?<![\d.])\d+(?![\d.])", message)}


def mesh_error(points: np.ndarray, cells: np.ndarray, **kwargs) -> str:
    with pytest.raises(MeshError) as info:
        validate_surface(points, cells, **kwargs)
    return str(info.value)


# ----------------------------------------------------------------------------------------
# good meshes and their topology


def test_square_topology() -> None:
    points, cells = square(5, 4)
    surface = validate_surface(points, cells)
    assert surface.cell_type == "triangle"
    assert surface.points.dtype == np.float64 and surface.cells.dtype == np.int64
    assert surface.num_components == 1
    assert surface.euler_characteristic == 1
    assert surface.num_boundary_loops == 1
    assert surface.genus == 0
    assert surface.boundary_edges.shape == (2 * (4 + 3), 2)
    assert surface.boundary_vertices.sum() == 14
    on_border = (points[:, 0] % 1 == 0) | (points[:, 1] % 1 == 0)
    assert np.array_equal(surface.boundary_vertices, on_border)
    assert_consistent(surface)


def test_consistent_mesh_is_returned_unchanged() -> None:
    points, cells = square(4, 4)
    surface = validate_surface(points, cells)
    assert np.array_equal(surface.cells, cells)
    assert np.array_equal(surface.points, points)
    assert not surface.flipped.any() and surface.flipped.shape == (len(cells),)
    assert surface.notes == ()
    assert surface.used.all()


@pytest.mark.parametrize(
    ("mesh", "chi", "loops", "genus", "cell_type"),
    [
        (tetrahedron(), 2, 0, 0, "triangle"),
        (quad_cube(), 2, 0, 0, "quadrilateral"),
        (torus(), 0, 0, 1, "triangle"),
        (torus(7, 5, quads=True), 0, 0, 1, "quadrilateral"),
        (cylinder(), 0, 2, 0, "triangle"),
        (square(4, 3, quads=True), 1, 1, 0, "quadrilateral"),
    ],
)
def test_topology_of_small_meshes(mesh, chi: int, loops: int, genus: int, cell_type: str) -> None:
    surface = validate_surface(*mesh)
    assert (surface.euler_characteristic, surface.num_boundary_loops) == (chi, loops)
    assert surface.genus == genus
    assert surface.cell_type == cell_type
    assert_consistent(surface)


def test_two_components_have_no_genus() -> None:
    p1, c1 = tetrahedron()
    p2, c2 = square(3, 3)
    surface = validate_surface(np.concatenate([p1, p2 + 5]), np.concatenate([c1, c2 + 4]))
    assert surface.num_components == 2
    assert surface.euler_characteristic == 3
    assert surface.num_boundary_loops == 1
    assert surface.genus is None


def test_unused_vertices_are_kept_and_ignored() -> None:
    points, cells = square(3, 3)
    points = np.concatenate([points, [[np.nan, 0, 0], [1e300, -1e300, np.inf]]])
    surface = validate_surface(points, cells)
    assert np.array_equal(surface.points, points, equal_nan=True)
    assert np.array_equal(surface.used, np.arange(11) < 9)
    assert surface.euler_characteristic == 1
    assert any("2 vertices not used" in note and "9, 10" in note for note in surface.notes)
    # both have a non-finite coordinate, copied to the output as they are: the note says so
    assert any("9, 10 with non-finite coordinates" in note for note in surface.notes)
    tame = np.concatenate([square(3, 3)[0], [[2.0, 0.0, 0.0]]])
    assert not any("non-finite" in note for note in validate_surface(tame, cells).notes)


def test_two_dimensional_points_get_zero_z() -> None:
    points, cells = square(3, 2)
    surface = validate_surface(points[:, :2], cells)
    assert surface.points.shape == (6, 3)
    assert np.array_equal(surface.points, points)


def test_thin_but_valid_cells_pass() -> None:
    points = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1e-6, 0]])  # ratio 5e-7
    validate_surface(points, np.array([[0, 1, 2]]))
    points[2, 1] = 1.9 * DEGENERATE_RATIO  # ratio 0.95 DEGENERATE_RATIO
    assert "degenerate) cell 0" in mesh_error(points, np.array([[0, 1, 2]]))


def test_needle_that_the_finite_elements_cannot_measure_is_named() -> None:
    """A cell of area / longest edge^2 = 1e-9 passed the old 1e-12 check, and UFL's
    ``sqrt(det(J^T J))`` of it was NaN in the LSQC matrix (a PETSc traceback: "Absolute
    tolerance nan"); now the cell is named."""
    import qcfem

    points, cells = square(10, 10)
    a, b, c = points[cells[55]]
    points[cells[55][2]] = (
        a
        + 0.37 * (b - a)
        + 2e-9 * np.linalg.norm(b - a) * np.cross([0, 0, 1], (b - a) / np.linalg.norm(b - a))
    )
    message = mesh_error(points, cells)
    assert "needle-thin (degenerate) cell" in message and "55" in message
    with pytest.raises(MeshError, match="needle-thin"):
        qcfem.lsqc_map(points, cells, constraint="normal")


@pytest.mark.parametrize("scale", [1e-100, 1e100])
def test_sizes_beyond_double_precision_are_named(scale: float) -> None:
    """Cells whose fourth powers of lengths leave the normal doubles: a size error (at
    1e-100 the area check underflowed and called every cell zero-area, at 1e100 the
    matrix overflowed to NaN); 1e-75 and 1e75 pass."""
    points, cells = square(4, 4)
    message = mesh_error(points * scale, cells)
    assert "of size" in message and "scale the mesh" in message and "cells 0, 1" in message
    for ok in (1e-75, 1e75):
        validate_surface(points * ok, cells)


# ----------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize(
    ("points", "cells", "message"),
    [
        (np.zeros((3, 4)), np.array([[0, 1, 2]]), "points must be"),
        (np.zeros((3, 3), dtype=complex), np.array([[0, 1, 2]]), "points must be"),
        (np.zeros(9), np.array([[0, 1, 2]]), "points must be"),
        (np.eye(3), np.array([[0, 1, 2, 0, 1]]), "cells must be"),
        (np.eye(3), np.array([[0.0, 1.0, 2.0]]), "integer"),
        (np.eye(3), np.zeros((0, 3), dtype=np.int64), "no cells"),
    ],
)
def test_bad_shapes(points: np.ndarray, cells: np.ndarray, message: str) -> None:
    assert message in mesh_error(points, cells, name="shapes.off")


def test_error_messages_start_with_the_name() -> None:
    assert mesh_error(np.eye(3), np.array([[0, 1, 5]]), name="bad.off").startswith("bad.off: ")


def test_cell_type_must_match() -> None:
    points, cells = quad_cube()
    assert "'triangle'" in mesh_error(points, cells, cell_type="triangle")
    assert validate_surface(points, cells, cell_type="quadrilateral").cell_type == "quadrilateral"


def test_out_of_range_indices_name_the_cells() -> None:
    points, cells = square(4, 4)
    cells[3, 1] = 16
    cells[11, 2] = -1
    message = mesh_error(points, cells)
    assert "outside [0, 16)" in message
    assert "cells 3, 11" in message


def test_long_lists_are_cut_after_ten() -> None:
    points, cells = square(5, 5)
    bad = np.arange(2, 32, 2)  # 15 cells
    cells[bad, 0] = 99
    message = mesh_error(points, cells)
    assert "cells 2, 4, 6, 8, 10, 12, 14, 16, 18, 20 ... and 5 more" in message
    assert "22" not in message


def test_nan_vertex_is_named() -> None:
    points, cells = square(4, 4)
    points[5, 1] = np.nan
    points[10, 2] = np.inf
    message = mesh_error(points, cells)
    assert "vertices 5, 10" in message and "NaN" in message


def test_out_of_range_is_reported_before_nan() -> None:
    points, cells = square(3, 3)
    points[0] = np.nan
    cells[2, 0] = 40
    assert "outside" in mesh_error(points, cells)


def test_cell_repeating_a_vertex_is_named() -> None:
    points, cells = square(4, 4)
    cells[7] = [3, 4, 3]
    message = mesh_error(points, cells)
    assert "a vertex occurs twice in cell 7" in message


def test_degenerate_triangle_is_named() -> None:
    points, cells = square(4, 4)
    cells = np.concatenate([cells, [[0, 4, 8]]])  # (0, 0), (1/3, 0), (2/3, 0): collinear
    message = mesh_error(points, cells)
    assert f"zero-area or needle-thin (degenerate) cell {len(cells) - 1}:" in message


def test_degenerate_quadrilateral_half_is_named() -> None:
    points, cells = square(3, 3, quads=True)
    points[3] = 0.5 * (points[0] + points[4])  # cell 0 = (0, 3, 4, 1): half (0, 3, 4) flat
    points[5] = 0.5 * (points[4] + points[8])  # cell 3 = (4, 7, 8, 5): half (4, 8, 5) flat
    message = mesh_error(points, cells)
    assert "zero-area or needle-thin (degenerate) cells 0, 3:" in message


def test_duplicate_cells_name_both_cells() -> None:
    points, cells = square(4, 4)
    cells = np.concatenate([cells, cells[[5]][:, [2, 0, 1]], cells[[9]][:, ::-1]])
    message = mesh_error(points, cells)
    assert "cells 5 and 18, 9 and 19" in message


def test_edge_with_three_cells_names_edge_and_cells() -> None:
    points = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]], float)
    cells = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    message = mesh_error(points, cells)
    assert "more than two cells: edge (0, 1) by cells 0, 1, 2" in message


def test_bow_tie_vertex_is_named() -> None:
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], float)
    message = mesh_error(points, np.array([[0, 1, 2], [0, 3, 4]]))
    assert "non-manifold vertex 0:" in message
    assert "vertex 0 has 2 fans of cells 0, 1" in message


def test_two_cones_touching_at_a_vertex() -> None:
    p, c = tetrahedron()
    points = np.concatenate([p, -p[1:]])  # point reflection of the tetrahedron through vertex 0
    mirrored = np.array([0, 4, 5, 6])[c][:, ::-1]  # reflection reverses orientation
    message = mesh_error(points, np.concatenate([c, mirrored]))
    assert "non-manifold vertex 0:" in message
    assert "vertex 0 has 2 fans of cells 0, 1, 2, 4, 5, 6" in message


def test_moebius_strip_is_not_orientable() -> None:
    points, cells = moebius(9)
    message = mesh_error(points, cells, name="strip")
    assert "not orientable" in message and "18 cells" in message
    assert "cells 0, 1, 2, 3, 4, 5, 6, 7, 8, 9 ... and 8 more" in message


def test_moebius_strip_is_otherwise_a_good_mesh() -> None:
    points, cells = moebius(9)  # cut the strip open: an orientable band
    surface = validate_surface(points, np.delete(cells, [8, 17], axis=0))
    assert (surface.euler_characteristic, surface.num_boundary_loops, surface.genus) == (1, 1, 0)


# ----------------------------------------------------------------------------------------
# reorientation


@pytest.mark.parametrize("quads", [False, True])
def test_flipped_minority_is_reoriented(quads: bool) -> None:
    points, cells = square(7, 6, quads)
    which = np.array([0, 7, 13, 22, 29])
    surface = validate_surface(points, flip(cells, which))
    assert np.array_equal(np.flatnonzero(surface.flipped), which)
    assert np.array_equal(surface.cells, cells)
    given = flip(cells, which)
    assert np.array_equal(np.sort(surface.cells[which, :2], 1), np.sort(given[which, :2], 1))
    assert np.array_equal(surface.cells[which, :2], given[which, 1::-1])
    assert surface.notes == ("reoriented 5 cells (0, 7, 13, 22, 29)",)
    assert_consistent(surface)


def test_flipped_majority_flips_the_rest() -> None:
    points, cells = torus(8, 6)
    rng = np.random.default_rng(5)
    which = rng.random(len(cells)) < 0.7
    surface = validate_surface(points, flip(cells, which))
    assert np.array_equal(surface.flipped, ~which)
    assert np.array_equal(surface.cells, flip(cells, np.ones(len(cells), bool)))
    assert_consistent(surface)


@pytest.mark.parametrize("first_flipped", [False, True])
def test_tie_keeps_the_lowest_cell(first_flipped: bool) -> None:
    points = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0]], float)
    cells = np.array([[0, 1, 2], [0, 3, 1]])
    given = flip(cells, np.array([0 if first_flipped else 1]))
    surface = validate_surface(points, given)
    assert np.array_equal(surface.flipped, [False, True])
    assert np.array_equal(surface.cells[0], given[0])
    assert_consistent(surface)


def test_components_are_oriented_independently() -> None:
    p1, c1 = tetrahedron()
    p2, c2 = square(4, 3)
    points, cells = np.concatenate([p1, p2 + 3]), np.concatenate([c1, c2 + 4])
    which = np.zeros(len(cells), bool)
    which[[0, 1, 2]] = True  # 3 of 4 tetrahedron faces: majority, so face 3 flips
    which[[5, 9]] = True  # 2 of 12 square cells: minority
    surface = validate_surface(points, flip(cells, which))
    assert np.array_equal(np.flatnonzero(surface.flipped), [3, 5, 9])
    assert surface.num_components == 2
    assert_consistent(surface)


def test_boundary_edges_follow_the_reoriented_cells() -> None:
    points, cells = square(4, 4)
    which = np.zeros(len(cells), bool)
    which[: len(cells) // 2 + 1] = True  # majority flipped: result is clockwise
    surface = validate_surface(points, flip(cells, which))
    assert_consistent(surface)
    a, b = surface.boundary_edges[0]
    half = {tuple(e) for e in directed_edges(surface.cells).tolist()}
    assert (a, b) in half and (b, a) not in half


@pytest.mark.slow
def test_million_cells() -> None:
    """A 1M-cell mesh with 10% of its cells flipped is reoriented exactly (the timing is
    measured by benchmarks/bench_validate.py, not here)."""
    points, cells = square(709, 709)
    assert len(cells) > 1_000_000
    which = np.random.default_rng(0).random(len(cells)) < 0.1
    given = flip(cells, which)
    surface = validate_surface(points, given)
    assert np.array_equal(surface.flipped, which)
    assert np.array_equal(surface.cells, cells)
    assert (surface.euler_characteristic, surface.num_boundary_loops) == (1, 1)


# ----------------------------------------------------------------------------------------
# real meshes: topology from data/meshes/SOURCES.md

# every redistributable mesh of data/meshes: (cells, genus, boundary loops); None where
# SOURCES.md does not say.  The igl-* meshes of ../shared/meshes are not listed: a clean
# clone has no ../shared, and test_every_shared_mesh_validates reads them where it has.
SOURCES = {
    "moai.off": (20000, 0, 0),
    "kitten-femus.off": (5000, 1, 0),
    "kitten-18-holes.off": (932, 1, 18),
    "fertility-femus.off": (2668, 4, 0),
    "double-torus-femus.off": (1536, 2, 0),
    "double-torus-quads.off": (843, 2, 0),
    "torus-with-boundary-quads.off": (1154, 1, 1),
    "torus-with-boundary.off": (2308, 1, 1),
    "intersection-quads.off": (4536, 0, 6),
    "intersection.off": (9072, 0, 6),
    "cylinder-quads.off": (20, None, 2),
    "gpp-kitten.nf20k.off": (20000, 1, 0),
    "gpp-eight.off": (None, 2, 0),
    "gpp-eight.hole.off": (None, 2, 1),
    "gpp-eight.open.off": (None, 0, 4),
    "gpp-torus.off": (2400, 1, 0),
    "gpp-face.obj": (2000, 0, 1),
    "gpp-knot.obj": (2880, 1, 0),
}


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_real_mesh_topology_matches_sources(name: str, data_meshes: Path) -> None:
    data = read_surface(data_meshes / name)
    surface = validate_surface(data.points, data.cells, cell_type=data.cell_type, name=name)
    cells, genus, loops = SOURCES[name]
    if cells is not None:
        assert len(surface.cells) == cells
    assert surface.num_components == 1
    assert surface.num_boundary_loops == loops
    if genus is not None:
        assert surface.genus == genus
        assert surface.euler_characteristic == 2 - 2 * genus - loops
    assert not surface.flipped.any()  # all consistently oriented
    # gpp-eight.open is the eight cut open: its cut's vertices are duplicated
    seams = 96 if name == "gpp-eight.open.off" else 0
    expected = (f"{seams} vertices at the same position as another",) if seams else ()
    # cells turned over (normals 176-179 degrees from each neighbour's), next to
    # these meshes' own self-crossings
    turned = {"moai.off": 1, "fertility-femus.off": 1, "kitten-18-holes.off": 4}.get(name)
    if turned == 1:
        expected += ("1 cell turned over onto its neighbours",)
    elif turned:
        expected += (f"{turned} cells turned over onto their neighbours",)
    assert tuple(note.split(" (")[0] for note in surface.notes) == expected


def test_coincident_vertices_are_noted() -> None:
    """A grid cut along a line by duplicating its vertices there: valid (two boundary
    loops meet there), and a note names the duplicated vertices (a seam?)."""
    points, cells = shapes.rectangle(4, 4)
    seam = np.flatnonzero(np.isclose(points[:, 0], 0.5))
    right = points[cells].mean(axis=1)[:, 0] > 0.5
    copies = np.arange(len(points), len(points) + seam.size)
    renumber = np.arange(len(points))
    renumber[seam] = copies
    cut = cells.copy()
    cut[right] = renumber[cells[right]]
    surface = validate_surface(np.vstack([points, points[seam]]), cut)
    twins = np.sort(np.concatenate([seam, copies]))
    assert surface.notes == (
        f"{twins.size} vertices at the same position as another "
        f"({', '.join(map(str, twins))}): the mesh is cut there (duplicated seam vertices? "
        "qcfem remesh --merge-vertices, or qcfem.merge_coincident_vertices, joins them)",
    )
    assert validate_surface(points, cells).notes == ()
    # joined again: the grid itself (the copies were numbered last)
    joined, joined_cells, index = merge_coincident_vertices(np.vstack([points, points[seam]]), cut)
    assert np.array_equal(joined, points) and np.array_equal(joined_cells, cells)
    assert np.array_equal(index[copies], seam)
    # a vertex with a NaN coordinate is left alone, and -0.0 is the position 0.0
    odd = np.array([[0.0, 0.0, 0.0], [np.nan, 0, 0], [-0.0, 0.0, 0.0], [np.nan, 0, 0]])
    kept, _, index = merge_coincident_vertices(odd, np.array([[0, 1, 2]]))
    assert kept.shape == (3, 3) and index.tolist() == [0, 1, 0, 2]


def test_every_data_mesh_has_its_topology_listed(data_meshes: Path) -> None:
    """SOURCES above covers every mesh the repository ships."""
    shipped = {p.name for p in data_meshes.iterdir() if p.suffix in (".off", ".obj")}
    assert shipped == set(SOURCES)


def test_every_shared_mesh_validates(shared_meshes: Path) -> None:
    files = sorted(p for p in shared_meshes.iterdir() if p.suffix in (".off", ".obj"))
    assert len(files) >= len([name for name in SOURCES if not name.startswith("igl-")])
    for path in files:
        data = read_surface(path)
        surface = validate_surface(data.points, data.cells, name=path.name)
        assert surface.used.all(), path.name


def test_cells_turned_over_are_noted() -> None:
    """A flat grid whose centre vertex is pushed 1.5 cells sideways: the cells it drags
    across their neighbours are listed consistently oriented, but overlap (normals
    -z among +z); the remesh said "0 folds" and kept them silently.  Only the turned
    cells are named (each folds back across most of its edges), not their neighbours."""
    points, cells = square(7, 7)
    centre = 24  # (3, 3) of the 7 x 7 vertices
    points[centre, 0] += 1.5 / 6
    surface = validate_surface(points, cells)
    normals = np.cross(
        points[cells[:, 1]] - points[cells[:, 0]], points[cells[:, 2]] - points[cells[:, 0]]
    )
    turned = np.flatnonzero(normals[:, 2] < 0)
    assert turned.size >= 1
    note = [n for n in surface.notes if "turned over" in n]
    assert len(note) == 1 and note[0].startswith(f"{turned.size} cell")
    assert all(str(c) in note[0] for c in turned)
    assert not any("turned over" in n for n in validate_surface(*square(7, 7)).notes)
