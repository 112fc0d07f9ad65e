"""Tests of qcfem.mesh.io: reading and writing surface meshes."""

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np
import pytest

import qcfem.mesh.io
from qcfem.errors import InputError, MeshError
from qcfem.mesh.io import SUPPORTED_SUFFIXES, SurfaceData, mesh_suffix, read_surface, write_surface
from qcfem.mesh.validate import validate_surface

# ----------------------------------------------------------------------------------------
# meshes


def triangulated_square(nx: int = 3, ny: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A structured triangulation of [0, 1]^2 with awkward coordinates."""
    x, y = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1) / 3, indexing="ij")
    points = np.column_stack([x.ravel(), y.ravel(), np.sin(x.ravel() + 0.1) * 1e-7])
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    v = (i * (ny + 1) + j).ravel()
    a, b, c, d = v, v + ny + 1, v + ny + 2, v + 1
    cells = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return points, cells


def quad_cube() -> tuple[np.ndarray, np.ndarray]:
    """The surface of the unit cube as six outward quadrilaterals."""
    points = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        dtype=float,
    )
    cells = np.array(
        [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    )
    return points * np.pi, cells


def with_unused_vertices(points: np.ndarray) -> np.ndarray:
    """Append vertices no cell uses, with values that text formats get wrong easily."""
    extra = np.array([[0.1, -0.0, 1e-300], [1 / 3, 2.5e17, -7.0]])
    return np.concatenate([points, extra])


TRIANGLES = with_unused_vertices(triangulated_square()[0]), triangulated_square()[1]
QUADS = with_unused_vertices(quad_cube()[0]), quad_cube()[1]
QUAD_SUFFIXES = tuple(s for s in SUPPORTED_SUFFIXES if s != ".stl")
DATA_SUFFIXES = (".vtu", ".vtk", ".xdmf", ".msh")


def bitwise_equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def read_xdmf_attributes(path: Path) -> dict[str, np.ndarray]:
    """Attribute arrays of an XML-data XDMF file, parsed independently of qcfem."""
    out = {}
    for attribute in ET.parse(path).getroot().iter("Attribute"):
        item = attribute.find("DataItem")
        shape = tuple(int(d) for d in item.get("Dimensions").split())
        out[attribute.get("Name")] = np.array(item.text.split(), dtype=float).reshape(shape)
    return out


# ----------------------------------------------------------------------------------------
# suffixes


def test_mesh_suffix_normalises_case() -> None:
    assert mesh_suffix("A/B/Mesh.OBJ") == ".obj"
    assert mesh_suffix(Path("x.tar.XdMf")) == ".xdmf"


@pytest.mark.parametrize("name", ["mesh.stp", "mesh", "mesh.h5", "archive.off.gz"])
def test_mesh_suffix_rejects_unsupported(name: str) -> None:
    with pytest.raises(MeshError, match=re.escape(name)):
        mesh_suffix(name)


# ----------------------------------------------------------------------------------------
# round trips


@pytest.mark.parametrize("suffix", SUPPORTED_SUFFIXES)
def test_triangle_round_trip_keeps_points_and_cells(tmp_path: Path, suffix: str) -> None:
    points, cells = TRIANGLES
    path = tmp_path / f"mesh{suffix}"
    write_surface(path, points, cells)
    data = read_surface(path)
    assert isinstance(data, SurfaceData)
    assert data.cell_type == "triangle"
    assert data.cells.dtype == np.int64 and data.points.dtype == np.float64
    if suffix == ".stl":  # STL stores corner coordinates only
        assert data.points.shape == (cells.max() + 1, 3)
        assert bitwise_equal(data.points[data.cells], points[cells])
    else:
        assert bitwise_equal(data.points, points)  # including -0.0, 1e-300, unused vertices
        assert np.array_equal(data.cells, cells)


@pytest.mark.parametrize("suffix", QUAD_SUFFIXES)
def test_quad_round_trip_keeps_points_and_cells(tmp_path: Path, suffix: str) -> None:
    points, cells = QUADS
    path = tmp_path / f"cube{suffix}"
    write_surface(path, points, cells)
    data = read_surface(path)
    assert data.cell_type == "quadrilateral"
    assert bitwise_equal(data.points, points)
    assert np.array_equal(data.cells, cells)


def test_stl_reread_is_identical(tmp_path: Path) -> None:
    points, cells = triangulated_square(5, 4)
    cells = cells[np.random.default_rng(3).permutation(len(cells))]
    write_surface(tmp_path / "a.stl", points, cells)
    first = read_surface(tmp_path / "a.stl")
    # coincident corners are merged, numbered by first appearance
    assert first.points.shape == (30, 3)
    assert np.array_equal(
        first.cells.ravel()[np.unique(first.cells, return_index=True)[1]], np.arange(30)
    )
    write_surface(tmp_path / "b.stl", first.points, first.cells)
    second = read_surface(tmp_path / "b.stl")
    assert bitwise_equal(second.points, first.points)
    assert np.array_equal(second.cells, first.cells)


def test_stl_rejects_quadrilaterals(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="STL"):
        write_surface(tmp_path / "cube.stl", *QUADS)
    assert list(tmp_path.iterdir()) == []


def test_two_dimensional_points_get_zero_z(tmp_path: Path) -> None:
    points, cells = triangulated_square()
    for suffix in (".off", ".vtu"):
        write_surface(tmp_path / f"flat{suffix}", points[:, :2], cells)
        data = read_surface(tmp_path / f"flat{suffix}")
        assert np.array_equal(data.points[:, :2], points[:, :2])
        assert np.array_equal(data.points[:, 2], np.zeros(len(points)))


@pytest.mark.parametrize("suffix", DATA_SUFFIXES)
def test_cell_and_point_data_are_written(tmp_path: Path, suffix: str) -> None:
    points, cells = TRIANGLES
    rng = np.random.default_rng(7)
    mu = rng.random(len(cells)) - 0.5
    vectors = rng.random((len(cells), 3))
    height = rng.random(len(points))
    path = tmp_path / f"data{suffix}"
    write_surface(path, points, cells, cell_data={"mu": mu, "v": vectors}, point_data={"h": height})
    if suffix == ".xdmf":
        stored = read_xdmf_attributes(path)
        cell_values, point_values = stored, stored
    else:
        reader = meshio.gmsh.read if suffix == ".msh" else meshio.read
        mesh = reader(path)
        cell_values = {key: value[0] for key, value in mesh.cell_data.items()}
        point_values = mesh.point_data
    assert bitwise_equal(np.asarray(cell_values["mu"], dtype=float), mu)
    assert bitwise_equal(np.asarray(cell_values["v"], dtype=float), vectors)
    assert bitwise_equal(np.asarray(point_values["h"], dtype=float), height)
    assert np.array_equal(read_surface(path).cells, cells)


def test_xdmf_is_readable_by_meshio(tmp_path: Path) -> None:
    pytest.importorskip("h5py", reason="meshio's XDMF reader always imports h5py")
    points, cells = QUADS
    mu = np.arange(len(cells)) * 0.25
    write_surface(tmp_path / "m.xdmf", points, cells, cell_data={"mu": mu})
    mesh = meshio.read(tmp_path / "m.xdmf")
    assert np.array_equal(mesh.points, points)
    assert np.array_equal(mesh.cells_dict["quad"], cells)
    assert np.array_equal(mesh.cell_data["mu"][0], mu)


@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply", ".stl"])
def test_data_is_dropped_by_formats_without_data(tmp_path: Path, suffix: str) -> None:
    points, cells = triangulated_square()
    path = tmp_path / f"m{suffix}"
    write_surface(path, points, cells, cell_data={"mu": np.ones(len(cells))})
    assert read_surface(path).cells.shape == cells.shape


def test_writing_replaces_an_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "m.off"
    write_surface(path, *QUADS)
    write_surface(path, *TRIANGLES)
    assert read_surface(path).cells.shape == TRIANGLES[1].shape
    assert [p.name for p in tmp_path.iterdir()] == ["m.off"]


def test_written_file_has_normal_permissions(tmp_path: Path) -> None:
    path = tmp_path / "m.obj"
    write_surface(path, *TRIANGLES)
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


# ----------------------------------------------------------------------------------------
# failing writes


def test_unsupported_suffix_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="mesh.step"):
        write_surface(tmp_path / "mesh.step", *TRIANGLES)
    assert list(tmp_path.iterdir()) == []


def test_failing_meshio_write_leaves_no_file(tmp_path: Path, monkeypatch) -> None:
    def broken(path, *args, **kwargs) -> None:
        Path(path).write_bytes(b"partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(meshio, "write", broken)
    with pytest.raises(MeshError, match="disk full") as info:
        write_surface(tmp_path / "m.vtu", *TRIANGLES)
    assert "m.vtu" in str(info.value)
    assert isinstance(info.value.__cause__, RuntimeError)
    assert list(tmp_path.iterdir()) == []


def test_failing_own_writer_keeps_the_old_file(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "m.off"
    write_surface(path, *QUADS)
    before = path.read_bytes()

    def broken(*args, **kwargs) -> str:
        raise OSError("no space left")

    monkeypatch.setattr(qcfem.mesh.io, "_format_rows", broken)
    with pytest.raises(MeshError, match="no space left"):
        write_surface(path, *TRIANGLES)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.off"]


def test_interrupt_during_write_leaves_no_file(tmp_path: Path, monkeypatch) -> None:
    def interrupted(*args, **kwargs) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(meshio, "write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_surface(tmp_path / "m.msh", *TRIANGLES)
    assert list(tmp_path.iterdir()) == []


def test_missing_directory_is_a_mesh_error(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="nowhere"):
        write_surface(tmp_path / "nowhere" / "m.vtu", *TRIANGLES)


@pytest.mark.parametrize(
    ("points", "cells", "message"),
    [
        (np.zeros((3, 4)), np.array([[0, 1, 2]]), "points"),
        (np.zeros((3, 3)), np.array([[0.0, 1, 2]]), "integer"),
        (np.zeros((3, 3)), np.zeros((0, 3), dtype=int), "empty"),
        (np.zeros((3, 3)), np.array([[0, 1, 2], [0, 1, 3]]), "cells 1 refer"),
    ],
)
def test_bad_arrays_are_rejected_before_writing(
    tmp_path: Path, points: np.ndarray, cells: np.ndarray, message: str
) -> None:
    with pytest.raises(InputError, match=message):
        write_surface(tmp_path / "m.vtu", points, cells)
    assert list(tmp_path.iterdir()) == []


def test_cell_data_of_wrong_length_is_rejected(tmp_path: Path) -> None:
    points, cells = TRIANGLES
    with pytest.raises(InputError, match="'mu'.*length 12"):
        write_surface(tmp_path / "m.vtu", points, cells, cell_data={"mu": np.ones(11)})
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------
# OBJ and OFF details

OBJ_TEXT = """\
# a comment
mtllib scene.mtl
o square
v 0 0 0
v 1 0 0 1.0
v 1 1 0 0.5 0.25 0.125
v 0 1 0   # trailing comment
vt 0 0
vt 1 0
vt 1 1
vn 0 0 1
g group
s off
usemtl stone
f 1/1/1 2/2/1 3/3/1
f 1//1 3//1 4//1
l 1 2
v 2 0 0
f -4/1 -1/2 -3
"""


def test_obj_reads_texture_normals_colours_and_relative_indices(tmp_path: Path) -> None:
    path = tmp_path / "square.obj"
    path.write_text(OBJ_TEXT.replace("\n", "\r\n"))
    data = read_surface(path)
    assert np.array_equal(data.points, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]])
    assert np.array_equal(data.cells, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])


def test_obj_quadrilaterals(tmp_path: Path) -> None:
    path = tmp_path / "q.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    data = read_surface(path)
    assert data.cell_type == "quadrilateral"
    assert np.array_equal(data.cells, [[0, 1, 2, 3]])


OFF_TEXT = """\
COFF 5 3 0
# vertices with colours
0 0 0 255 0 0 255

1 0 0 0 255 0 255
1 1 0 0 0 255 255
0 1 0 1 1 1 1
0.5 0.5 1e-3 1 1 1 1
3 0 1 2 0.5 0.5 0.5 1.0
3 0 2 3
3 4 1 0  # comment
"""


def test_off_reads_colours_comments_and_one_line_header(tmp_path: Path) -> None:
    path = tmp_path / "square.off"
    path.write_text(OFF_TEXT)
    data = read_surface(path)
    assert np.array_equal(data.points[:, 0], [0, 1, 1, 0, 0.5])
    assert data.points[4, 2] == 1e-3
    assert np.array_equal(data.cells, [[0, 1, 2], [0, 2, 3], [4, 1, 0]])


def test_off_with_counts_on_second_line(tmp_path: Path) -> None:
    path = tmp_path / "t.off"
    path.write_text(
        "NOFF\n\n  4 1 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n1 1 0 0 0 1\n0 1 0 0 0 1\n4 0 1 2 3"
    )
    data = read_surface(path)
    assert data.cell_type == "quadrilateral"
    assert np.array_equal(data.points[:, 2], np.zeros(4))
    assert np.array_equal(data.cells, [[0, 1, 2, 3]])


# ----------------------------------------------------------------------------------------
# bad files


def write_text(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        (
            "pentagon.obj",
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 2 0\nf 1 2 3\nf 1 2 3 4 5\n",
            "face 1 of .*pentagon.obj has 5 vertices; qcfem reads triangle or quadrilateral",
        ),
        (
            "mixed.obj",
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 2 3 4\n",
            r"mixed.obj mixes 1 triangle \(cell 0\) and 1 quadrilateral;",
        ),
        ("nofaces.obj", "v 0 0 0\nv 1 0 0\nl 1 2\n", "nofaces.obj: the file has no faces"),
        ("zero.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 0 1 2\n", "face 0 of .*zero.obj uses .*0"),
        ("range.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n", "range.obj: face 0 .* vertex 8"),
        ("text.obj", "v 0 0 0\nv 1 zero 0\nv 1 1 0\nf 1 2 3\n", "vertex line 1 has 'zero'"),
        ("short.obj", "v 0 0 0\nv 1 0\nv 1 1 0\nf 1 2 3\n", "short.obj: vertex 1 has 2 coord"),
        ("binary.off", "\x00\x01garbage\n", "binary.off: not an ASCII OFF file"),
        ("counts.off", "OFF\n3 one 0\n", "counts.off: bad OFF counts"),
        ("cut.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n", "cut.off: truncated"),
        (
            "hex.off",
            "OFF\n3 1 0\n0 0 0\n1 0 0\n1 1 0\n6 0 1 2 0 1 2\n",
            "face 0 of .*hex.off has 6",
        ),
        ("few.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n1 1 0\n4 0 1 2\n", "face 0 of .*announces 4"),
        ("nan.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n1 1 0\n3 0 1 x\n", "face line 0 has 'x'"),
        ("none.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n1 1 0\n", "none.off: the file has no faces"),
        ("junk.vtu", "<VTKFile><broken", "could not read .*junk.vtu"),
        ("junk.ply", "ply\nformat nonsense\n", "could not read .*junk.ply"),
        ("junk.msh", "$MeshFormat\n9 9 9\n", "could not read .*junk.msh"),
        (
            "fluent.msh",  # what meshio.write("x.msh", ...) writes by default
            '(1 "meshio 5.3.5")\n(2 3)\n(10 (0 1 3 0))\n',
            r"could not read .*fluent.msh .*\(this is an ANSYS Fluent .msh file; qcfem reads gmsh",
        ),
        ("junk.xdmf", "<Xdmf><Domain>", "could not read .*junk.xdmf"),
        ("junk.stl", "solid x\nfacet normal 0 0 1\n", "could not read .*junk.stl"),
        ("junk.vtk", "# vtk DataFile Version 9\n", "could not read .*junk.vtk"),
    ],
)
def test_bad_files_raise_mesh_error(tmp_path: Path, name: str, text: str, message: str) -> None:
    with pytest.raises(MeshError, match=message):
        read_surface(write_text(tmp_path, name, text))


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="nothing.off: no such file"):
        read_surface(tmp_path / "nothing.off")


def test_unknown_suffix_on_read(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="unsupported mesh format"):
        read_surface(write_text(tmp_path, "mesh.dae", "<collada/>"))


def test_mixed_cell_blocks_are_rejected(tmp_path: Path) -> None:
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], dtype=float)
    mesh = meshio.Mesh(points, [("quad", np.array([[0, 1, 2, 3]])), ("triangle", [[1, 4, 2]])])
    for suffix in (".vtu", ".ply"):
        meshio.write(tmp_path / f"mixed{suffix}", mesh)
        # meshio may reorder blocks: either cell may be the one named
        with pytest.raises(MeshError, match=r"mixes 1 triangle \(cell [01]\) and 1 quadrilateral;"):
            read_surface(tmp_path / f"mixed{suffix}")


def test_line_and_vertex_blocks_are_ignored(tmp_path: Path) -> None:
    points, cells = triangulated_square()
    blocks = [
        ("vertex", np.array([[0]])),
        ("triangle", cells[:5]),
        ("line", np.array([[0, 1], [1, 2]])),
        ("triangle", cells[5:]),
    ]
    meshio.write(tmp_path / "m.vtu", meshio.Mesh(points, blocks))
    data = read_surface(tmp_path / "m.vtu")
    assert np.array_equal(data.cells, cells)


def test_volume_cells_are_rejected(tmp_path: Path) -> None:
    points = np.eye(4)
    mesh = meshio.Mesh(points, [("tetra", np.array([[0, 1, 2, 3]]))])
    meshio.write(tmp_path / "tet.vtu", mesh)
    with pytest.raises(MeshError, match="tet.vtu contains tetra cells"):
        read_surface(tmp_path / "tet.vtu")


def test_file_with_only_lines_has_no_surface(tmp_path: Path) -> None:
    mesh = meshio.Mesh(np.eye(3), [("line", np.array([[0, 1], [1, 2]]))])
    meshio.write(tmp_path / "lines.vtu", mesh)
    with pytest.raises(MeshError, match="lines.vtu: the file has no triangles or quad"):
        read_surface(tmp_path / "lines.vtu")


# ----------------------------------------------------------------------------------------
# real meshes


def test_gpp_knot_obj_with_texture_coordinates(shared_meshes: Path) -> None:
    data = read_surface(shared_meshes / "gpp-knot.obj")
    assert data.cells.shape == (2880, 3)
    assert data.points.shape == (1440, 3)
    assert np.array_equal(data.points[0], [4.512680, 28.688700, -76.556801])
    assert np.array_equal(data.cells[:3], [[0, 12, 13], [0, 13, 1], [1, 13, 14]])
    surface = validate_surface(data.points, data.cells, name="gpp-knot.obj")
    assert (surface.genus, surface.num_boundary_loops, surface.num_components) == (1, 0, 1)


def test_gpp_face_obj(shared_meshes: Path) -> None:
    data = read_surface(shared_meshes / "gpp-face.obj")
    assert data.cells.shape == (2000, 3)
    assert data.points.shape == (1180, 3)
    assert np.array_equal(data.cells[0], [12, 5, 19])


def test_every_real_off_file_reads(shared_meshes: Path) -> None:
    files = sorted(shared_meshes.glob("*.off"))
    assert len(files) >= 16  # the repository's; 20 with the igl-* files of ../shared
    for path in files:
        data = read_surface(path)
        header = path.read_text().split("\n")[1].split()
        assert data.points.shape == (int(header[0]), 3), path.name
        assert data.cells.shape[0] == int(header[1]), path.name


@pytest.mark.parametrize("suffix", [".obj", ".off", ".vtu", ".xdmf", ".msh", ".ply"])
def test_real_mesh_round_trip(tmp_path: Path, suffix: str, shared_meshes: Path) -> None:
    data = read_surface(shared_meshes / "double-torus-quads.off")
    write_surface(tmp_path / f"m{suffix}", data.points, data.cells)
    again = read_surface(tmp_path / f"m{suffix}")
    assert bitwise_equal(again.points, data.points)
    assert np.array_equal(again.cells, data.cells)
