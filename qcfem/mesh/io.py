"""Reading and writing surface meshes.

:func:`read_surface` turns a mesh file into plain numpy arrays (points and cells in
file order) and :func:`write_surface` writes such arrays back, atomically, keeping
the given vertex and cell order. The format is chosen by the file suffix, see
:data:`SUPPORTED_SUFFIXES`.

OFF, OBJ and XDMF (XML data) are read and written by this module; PLY, STL, VTU,
VTK and gmsh MSH go through meshio.  meshio 5.3's OFF reader refuses
quadrilaterals and its OBJ reader fails on texture coordinates and returns
negative (relative) indices as they are, with no error for an index out of
range (``benchmarks/bench_readers.py``); hence the own readers.  Every
problem with a file, including errors raised by meshio, is reported as a
:class:`~qcfem.errors.MeshError` whose message names the file. Nothing here needs dolfinx or MPI.
"""

import functools
import os
import re
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np

from qcfem.errors import InputError, MeshError, QcfemError

__all__ = [
    "SUPPORTED_SUFFIXES",
    "SurfaceData",
    "atomic_write",
    "holds_data",
    "merge_coincident_vertices",
    "mesh_suffix",
    "read_surface",
    "write_surface",
]

SUPPORTED_SUFFIXES: tuple[str, ...] = (
    ".off",
    ".obj",
    ".ply",
    ".stl",
    ".vtu",
    ".vtk",
    ".msh",
    ".xdmf",
)
"""File suffixes :func:`read_surface` and :func:`write_surface` understand."""

_DATA_SUFFIXES = frozenset({".vtu", ".vtk", ".xdmf", ".msh"})
_CELL_TYPES = {3: "triangle", 4: "quadrilateral"}
_MESHIO_CELL_TYPES = {"triangle": "triangle", "quadrilateral": "quad"}
_XDMF_CELL_TYPES = {"triangle": "Triangle", "quadrilateral": "Quadrilateral"}
_XDMF_NUMBER_TYPES = {
    "int8": ("Int", "1"),
    "int16": ("Int", "2"),
    "int32": ("Int", "4"),
    "int64": ("Int", "8"),
    "uint8": ("UInt", "1"),
    "uint16": ("UInt", "2"),
    "uint32": ("UInt", "4"),
    "uint64": ("UInt", "8"),
    "float32": ("Float", "4"),
    "float64": ("Float", "8"),
}
_XDMF_DTYPES = {value: np.dtype(key) for key, value in _XDMF_NUMBER_TYPES.items()}
_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True
_OFF_HEADER = re.compile(rb"(ST)?C?N?OFF")
_NOT_A_NUMBER = re.compile(
    rb"(?<!\S)(?![-+]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf|infinity)(?!\S))\S+",
    re.IGNORECASE,
)
_NOT_AN_INTEGER = re.compile(rb"(?<!\S)(?![-+]?\d+(?!\S))\S+")
_COMMENT = re.compile(rb"#[^\n]*")
_INT32_MAX = np.iinfo(np.int32).max

type _Reader = Callable[[Path], tuple[np.ndarray, np.ndarray, str]]
type _Writer = Callable[[Path, np.ndarray, np.ndarray, dict, dict], None]


@dataclass(frozen=True, eq=False)
class SurfaceData:
    """A surface mesh as read from a file.

    Attributes:
        points: ``(n, 3)`` float64 vertex coordinates in file order; 2D input gets z = 0.
        cells: ``(m, 3)`` or ``(m, 4)`` int64 0-based vertex indices in file order.
        cell_type: ``"triangle"`` or ``"quadrilateral"``.
    """

    points: np.ndarray
    cells: np.ndarray
    cell_type: str


# ----------------------------------------------------------------------------------------
# public functions


def mesh_suffix(path: str | os.PathLike) -> str:
    """Return the normalised (lower-case) suffix of a mesh file name.

    Args:
        path: A file name.

    Returns:
        The suffix, one of :data:`SUPPORTED_SUFFIXES`.

    Raises:
        MeshError: The suffix is not a supported mesh format.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        shown = f"suffix {suffix!r}" if suffix else "no suffix"
        raise MeshError(
            f"{os.fspath(path)}: unsupported mesh format ({shown}); qcfem reads and writes "
            + ", ".join(SUPPORTED_SUFFIXES)
        )
    return suffix


def holds_data(path: str | os.PathLike) -> bool:
    """Whether the mesh format of ``path`` stores cell and point data (VTU, VTK, XDMF, MSH).

    :func:`write_surface` drops ``cell_data`` and ``point_data`` for the other
    formats (OFF, OBJ, PLY, STL).

    Raises:
        MeshError: The suffix is not a supported mesh format.
    """
    return mesh_suffix(path) in _DATA_SUFFIXES


def read_surface(path: str | os.PathLike) -> SurfaceData:
    """Read a triangle or quadrilateral surface mesh.

    Args:
        path: The mesh file; its suffix selects the format.

    Returns:
        The points and cells in file order.

    Raises:
        MeshError: Unsupported suffix, missing or unreadable file, no surface cells,
            polygons other than triangles or quadrilaterals, or a mix of both.
    """
    path = Path(path)
    suffix = mesh_suffix(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise MeshError(f"{path} is empty (0 bytes), not a mesh file")
    try:
        points, cells, cell_type = _READERS[suffix](path)
    except QcfemError:
        raise
    except Exception as err:  # meshio, numpy, xml and OS errors all mean a bad file
        kind = suffix[1:].upper()
        raise MeshError(
            f"could not read {path} as {kind}: {_describe(err)}{_foreign_hint(path, suffix)}"
        ) from err
    return _surface_data(points, cells, cell_type, str(path))


def merge_coincident_vertices(
    points: np.ndarray, cells: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Join the vertices at exactly the same position (a triangle soup, or seams whose
    vertices are duplicated): each is replaced in the cells by the lowest-numbered
    vertex at its position and removed; the others keep their order.  Vertices with a
    non-finite coordinate are left alone (the validation names them).

    Example::

        points, cells, index = qcfem.merge_coincident_vertices(points, cells)
        values = values_per_old_vertex[np.unique(index, return_index=True)[1]]

    Args:
        points: ``(n, 3)`` vertex positions.
        cells: ``(m, k)`` vertex indices.

    Returns:
        The kept points, the cells in their numbering, and ``(n,)`` the new index of
        each old vertex.
    """
    points = np.asarray(points, dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    n = points.shape[0]
    rows = np.flatnonzero(np.all(np.isfinite(points), axis=1))
    keeper = np.arange(n)
    if rows.size:
        _, first, inverse = np.unique(points[rows], axis=0, return_index=True, return_inverse=True)
        keeper[rows] = rows[first][inverse.reshape(-1)]  # the first row of each position
    kept = keeper == np.arange(n)
    index = (np.cumsum(kept) - 1)[keeper]
    return points[kept], index[cells], index


def _foreign_hint(path: Path, suffix: str) -> str:
    """What else an unreadable file may be: a ``.msh`` that starts with ``(`` is ANSYS
    Fluent's format (meshio's default ``.msh`` writer), not gmsh's."""
    if suffix != ".msh":
        return ""
    with open(path, "rb") as file:
        head = file.read(64).lstrip()
    if head.startswith(b"("):
        return (
            " (this is an ANSYS Fluent .msh file; qcfem reads gmsh's .msh: write it with "
            "gmsh, or meshio's file_format='gmsh22')"
        )
    return ""


def write_surface(
    path: str | os.PathLike,
    points: np.ndarray,
    cells: np.ndarray,
    *,
    cell_data: Mapping[str, np.ndarray] | None = None,
    point_data: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write a surface mesh atomically, keeping the vertex and cell order.

    The file is written to a temporary file next to ``path`` and then renamed, so
    ``path`` is either untouched or completely written. All vertices are written,
    also those no cell uses (except in STL, which stores only triangle corners).

    Args:
        path: The target file; its suffix selects the format.
        points: ``(n, 2)`` or ``(n, 3)`` coordinates (2D points get z = 0).
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals, 0-based.
        cell_data: Arrays of length ``m`` (cell order as given). Written by .vtu, .vtk,
            .xdmf and .msh; dropped by the other formats (see :func:`holds_data`).
        point_data: Arrays of length ``n``, written by the same formats.

    Raises:
        MeshError: Unsupported suffix, quadrilaterals for STL, or the file could not be
            written (the message names the file and the cause).
        InputError: The arrays have wrong shapes, types or out-of-range indices.
    """
    target = Path(path)
    suffix = mesh_suffix(target)
    pts = _points_for_writing(points)
    cls = _cells_for_writing(cells, pts.shape[0])
    if suffix == ".stl" and cls.shape[1] != 3:
        raise MeshError(f"{target}: STL stores triangles only, not quadrilaterals")
    keep = suffix in _DATA_SUFFIXES
    cdata = _data_for_writing(cell_data, cls.shape[0], "cell") if keep else {}
    pdata = _data_for_writing(point_data, pts.shape[0], "point") if keep else {}
    try:
        atomic_write(target, lambda tmp: _WRITERS[suffix](tmp, pts, cls, cdata, pdata))
    except QcfemError:
        raise
    except Exception as err:  # meshio and OS errors; the temporary file is gone
        raise MeshError(f"could not write {target}: {_describe(err)}") from err


# ----------------------------------------------------------------------------------------
# common helpers


def _describe(err: BaseException) -> str:
    """``Type: message`` of a reader's error; without a message, its cause or where it
    was raised (meshio raises a bare ``ReadError`` for a truncated or foreign file)."""
    text = str(err).strip()
    if text:
        return f"{type(err).__name__}: {text}"
    cause = err.__cause__ or err.__context__
    if cause is not None and str(cause).strip():
        return f"{type(err).__name__} ({type(cause).__name__}: {str(cause).strip()})"
    return (
        f"{type(err).__name__} without a message: the file is truncated, or not written "
        "in this format"
    )


def _surface_data(points: np.ndarray, cells: np.ndarray, cell_type: str, name: str) -> SurfaceData:
    """Normalise reader output: float64 (n, 3) points, int64 cells in range."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise MeshError(f"{name}: points have shape {pts.shape}, expected (n, 2) or (n, 3)")
    pts = _pad_to_3d(pts.astype(np.float64))
    cls = np.ascontiguousarray(cells, dtype=np.int64)
    if cls.shape[0] == 0:
        raise MeshError(f"{name}: the file has no triangles or quadrilaterals")
    bad = np.flatnonzero(((cls < 0) | (cls >= pts.shape[0])).any(axis=1))
    if bad.size:
        raise MeshError(
            f"{name}: face {bad[0]} refers to vertex {_first_bad_index(cls[bad[0]], pts)} "
            f"(0-based) but the file has {pts.shape[0]} vertices"
            + (f" ({bad.size} faces are out of range)" if bad.size > 1 else "")
        )
    return SurfaceData(points=pts, cells=cls, cell_type=cell_type)


def _first_bad_index(row: np.ndarray, points: np.ndarray) -> int:
    return int(row[(row < 0) | (row >= points.shape[0])][0])


def _pad_to_3d(points: np.ndarray) -> np.ndarray:
    if points.shape[1] == 3:
        return np.ascontiguousarray(points)
    return np.column_stack([points, np.zeros(points.shape[0])])


def _cell_type(num_corners: int) -> str:
    return _CELL_TYPES[num_corners]


def _check_polygon_sizes(sizes: np.ndarray, name: str) -> int:
    """Return the common polygon size (3 or 4) or raise naming the offending face."""
    bad = np.flatnonzero((sizes != 3) & (sizes != 4))
    if bad.size:
        raise MeshError(
            f"face {bad[0]} of {name} has {int(sizes[bad[0]])} vertices; qcfem reads "
            "triangle or quadrilateral meshes"
            + (f" ({bad.size} faces are not)" if bad.size > 1 else "")
        )
    if sizes.size == 0:
        raise MeshError(f"{name}: the file has no faces")
    if np.any(sizes != sizes[0]):
        raise _mixed_error(name, sizes)
    return int(sizes[0])


def _mixed_error(name: str, sizes: np.ndarray) -> MeshError:
    """The error for a file mixing triangles and quadrilaterals, naming the fewer kind.

    Args:
        sizes: Number of corners of every cell, in file order (0-based cell indices).
    """
    tri, quad = np.flatnonzero(sizes == 3), np.flatnonzero(sizes == 4)
    few = tri if tri.size <= quad.size else quad
    listed = ", ".join(str(i) for i in few[:10]) + (", ..." if few.size > 10 else "")
    cells = f"cell {listed}" if few.size == 1 else f"cells {listed}"
    t_word = "triangle" if tri.size == 1 else "triangles"
    q_word = "quadrilateral" if quad.size == 1 else "quadrilaterals"
    t_part = f"{tri.size} {t_word}" + (f" ({cells})" if few is tri else "")
    q_part = f"{quad.size} {q_word}" + (f" ({cells})" if few is quad else "")
    return MeshError(
        f"{name} mixes {t_part} and {q_part}; qcfem reads meshes of a single cell type "
        "(split the quadrilaterals into triangles, or recombine the triangles)"
    )


# ----------------------------------------------------------------------------------------
# vectorised text parsing


def _parse_rows(
    block: bytes, name: str, what: str, *, integers: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Parse newline-separated rows of numbers.

    Args:
        block: The rows, separated by ``b"\\n"``.
        name: File name for messages.
        what: What the rows are ("vertex", "face"), for messages.
        integers: Parse as int64 (faster, and rejects non-integers) instead of float64.

    Returns:
        All numbers in order, and the number of tokens of each row.
    """
    chars = np.frombuffer(block, dtype=np.uint8)
    space = _WHITESPACE[chars]
    starts = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
    row_starts = np.concatenate(([0], np.flatnonzero(chars == 10) + 1, [chars.size]))
    counts = np.diff(np.searchsorted(starts, row_starts))
    dtype = np.int64 if integers else np.float64
    if starts.size == 0:  # np.fromstring parses blank text as [-1.]
        return np.empty(0, dtype=dtype), counts
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # older numpy warns instead of raising
            values = np.fromstring(block, dtype=dtype, sep=" ")
    except ValueError:
        values = np.empty(0, dtype=dtype)
    if values.size != starts.size:
        raise _not_numbers(block, name, what, integers)
    return values, counts


def _not_numbers(block: bytes, name: str, what: str, integers: bool) -> MeshError:
    """Describe the first token of ``block`` that is not a number."""
    match = (_NOT_AN_INTEGER if integers else _NOT_A_NUMBER).search(block)
    kind = "an integer" if integers else "a number"
    if match is None:
        return MeshError(f"{name}: {what} lines are not lists of numbers")
    row = block.count(b"\n", 0, match.start())
    token = match.group().decode("latin-1")[:30]
    return MeshError(f"{name}: {what} line {row} has {token!r} where {kind} is expected")


def _row_columns(values: np.ndarray, counts: np.ndarray, first: int, num: int) -> np.ndarray:
    """Gather columns ``first`` to ``first + num - 1`` of every row (rows are long enough)."""
    offsets = np.cumsum(counts) - counts
    return values[offsets[:, None] + first + np.arange(num)]


def _as_indices(values: np.ndarray, name: str, what: str) -> np.ndarray:
    """Convert parsed numbers to int64, rejecting non-integers."""
    if values.dtype.kind == "f" and not np.all(np.isfinite(values) & (values == np.trunc(values))):
        raise MeshError(f"{name}: {what} contain non-integer vertex indices")
    return values.astype(np.int64)


def _coordinates(block: bytes, name: str) -> np.ndarray:
    """Parse vertex rows, keeping the first three numbers of each (colours etc. dropped)."""
    values, counts = _parse_rows(block, name, "vertex")
    short = np.flatnonzero(counts < 3)
    if short.size:
        raise MeshError(f"{name}: vertex {short[0]} has {counts[short[0]]} coordinates, need 3")
    return _row_columns(values, counts, 0, 3)


# ----------------------------------------------------------------------------------------
# OBJ

_OBJ_VERTEX = re.compile(rb"^[ \t]*v(?=[ \t\r]|$)([^\n]*)", re.MULTILINE)
_OBJ_FACE = re.compile(rb"^[ \t]*f(?=[ \t\r]|$)([^\n]*)", re.MULTILINE)
_OBJ_KIND = re.compile(rb"^[ \t]*([vf])(?=[ \t\r]|$)", re.MULTILINE)
_OBJ_SLASH = re.compile(rb"/[^\s]*")


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Read ``v`` and ``f`` lines of a Wavefront OBJ file; everything else is ignored."""
    name = str(path)
    text = _COMMENT.sub(b"", path.read_bytes())
    vertex_rows = _OBJ_VERTEX.findall(text)
    points = _coordinates(b"\n".join(vertex_rows), name) if vertex_rows else np.empty((0, 3))
    face_rows = _OBJ_FACE.findall(text)
    if not face_rows:
        raise MeshError(f"{name}: the file has no faces ('f' lines)")
    block = _OBJ_SLASH.sub(b"", b"\n".join(face_rows))
    values, sizes = _parse_rows(block, name, "face", integers=True)
    k = _check_polygon_sizes(sizes, name)
    index = _as_indices(values, name, "faces").reshape(-1, k)
    return points, _obj_to_zero_based(index, text, name), _cell_type(k)


def _obj_to_zero_based(index: np.ndarray, text: bytes, name: str) -> np.ndarray:
    """Turn 1-based (and negative, relative) OBJ indices into 0-based ones."""
    zero = np.flatnonzero((index == 0).any(axis=1))
    if zero.size:
        raise MeshError(f"face {zero[0]} of {name} uses vertex index 0; OBJ indices start at 1")
    if not np.any(index < 0):
        return index - 1
    kinds = np.array(_OBJ_KIND.findall(text)) == b"v"
    defined_before = np.cumsum(kinds)[~kinds]  # vertices defined before each face line
    if defined_before.size != index.shape[0]:
        raise MeshError(f"{name}: could not match relative face indices to vertex lines")
    return np.where(index < 0, defined_before[:, None] + index, index - 1)


def _write_obj(path: Path, points: np.ndarray, cells: np.ndarray, _c: dict, _p: dict) -> None:
    with path.open("w", encoding="ascii") as out:
        out.write(f"# written by qcfem: {points.shape[0]} vertices, {cells.shape[0]} faces\n")
        out.write(_format_rows(points, "{!r}", "v "))
        out.write(_format_rows(cells + 1, "{}", "f "))


# ----------------------------------------------------------------------------------------
# OFF

_BLANK_LINES = re.compile(rb"\n[ \t\r\f\v]*(?=\n)")


def _read_off(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Read an ASCII OFF file (OFF, COFF, NOFF, CNOFF, STOFF headers)."""
    name = str(path)
    text = _BLANK_LINES.sub(b"", _COMMENT.sub(b"", path.read_bytes())).strip()
    line_start = np.concatenate(([0], np.flatnonzero(np.frombuffer(text, np.uint8) == 10) + 1))
    line = _LineSlicer(text, line_start)
    first = line(0, 1).split()
    if not first or not _OFF_HEADER.fullmatch(first[0]):
        header = first[0][:20].decode("latin-1") if first else ""
        raise MeshError(f"{name}: not an ASCII OFF file (header {header!r})")
    body = 1 if len(first) > 1 else 2  # counts on the header line or the next one
    num_vertices, num_faces = _off_counts(first[1:] if body == 1 else line(1, 2).split(), name)
    if line_start.size < body + num_vertices + num_faces:
        raise MeshError(
            f"{name}: truncated, expected {num_vertices} vertices and {num_faces} faces "
            f"but found only {max(line_start.size - body, 0)} data lines"
        )
    if num_faces == 0:
        raise MeshError(f"{name}: the file has no faces")
    vertex_block = line(body, body + num_vertices)
    points = _coordinates(vertex_block, name) if num_vertices else np.empty((0, 3))
    faces = body + num_vertices
    cells, k = _off_faces(line(faces, faces + num_faces), name)
    return points, cells, _cell_type(k)


@dataclass(frozen=True)
class _LineSlicer:
    """Cut whole lines out of a text without splitting it into a list."""

    text: bytes
    line_start: np.ndarray

    def __call__(self, first: int, stop: int) -> bytes:
        """Lines ``first`` to ``stop - 1`` (without the final newline)."""
        begin = int(self.line_start[first]) if first < self.line_start.size else len(self.text)
        end = int(self.line_start[stop]) - 1 if stop < self.line_start.size else len(self.text)
        return self.text[begin:end]


def _off_counts(tokens: list[bytes], name: str) -> tuple[int, int]:
    if tokens[:1] == [b"BINARY"]:
        raise MeshError(f"{name}: binary OFF files are not supported; use ASCII OFF")
    try:
        num_vertices, num_faces = (int(t) for t in tokens[:2])
    except ValueError:
        num_vertices = num_faces = -1
    if len(tokens) < 2 or num_vertices < 0 or num_faces < 0:
        shown = b" ".join(tokens).decode("latin-1")[:40]
        raise MeshError(f"{name}: bad OFF counts line {shown!r}, expected 'vertices faces edges'")
    return num_vertices, num_faces


def _off_faces(block: bytes, name: str) -> tuple[np.ndarray, int]:
    """Parse OFF face rows ``k i0 .. ik-1 [colour]``."""
    try:
        values, counts = _parse_rows(block, name, "face", integers=True)
    except MeshError:  # colours given as floats after the indices
        values, counts = _parse_rows(block, name, "face")
    empty = np.flatnonzero(counts == 0)
    if empty.size:
        raise MeshError(f"face {empty[0]} of {name} is an empty line")
    offsets = np.cumsum(counts) - counts
    sizes = _as_indices(values[offsets], name, "face sizes")
    short = np.flatnonzero(counts < sizes + 1)
    if short.size:
        raise MeshError(
            f"face {short[0]} of {name} announces {sizes[short[0]]} vertices but lists "
            f"{counts[short[0]] - 1}"
        )
    k = _check_polygon_sizes(sizes, name)
    return _as_indices(_row_columns(values, counts, 1, k), name, "faces"), k


def _write_off(path: Path, points: np.ndarray, cells: np.ndarray, _c: dict, _p: dict) -> None:
    k = cells.shape[1]
    with path.open("w", encoding="ascii") as out:
        out.write(f"OFF\n{points.shape[0]} {cells.shape[0]} 0\n")
        out.write(_format_rows(points, "{!r}"))
        out.write(_format_rows(cells, "{}", f"{k} "))


def _format_rows(array: np.ndarray, spec: str, prefix: str = "") -> str:
    """Format a 2D array as text rows, one str.format call for the whole array.

    ``{!r}`` of a Python float is its shortest exact representation, so a round
    trip through text is bitwise.
    """
    table = array.reshape(array.shape[0], -1)
    row = prefix + " ".join([spec] * table.shape[1]) + "\n"
    return (row * table.shape[0]).format(*table.ravel().tolist())


# ----------------------------------------------------------------------------------------
# XDMF (XML data, no h5py needed)


def _read_xdmf(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Read a single-grid XDMF file with inline XML data; anything else goes to meshio."""
    name = str(path)
    grids = ET.parse(path).getroot().iter("Grid")
    grid = next((g for g in grids if g.get("GridType", "Uniform") == "Uniform"), None)
    if grid is None:
        raise MeshError(f"{name}: no uniform <Grid> in the XDMF file")
    topology, geometry = grid.find("Topology"), grid.find("Geometry")
    if topology is None or geometry is None:
        raise MeshError(f"{name}: the XDMF grid has no Topology or Geometry")
    cells_item, points_item = topology.find("DataItem"), geometry.find("DataItem")
    topology_type = topology.get("TopologyType", topology.get("Type", ""))
    geometry_type = geometry.get("GeometryType", geometry.get("Type", "XYZ"))
    if (
        cells_item is None
        or points_item is None
        or any(item.get("Format", "XML") != "XML" for item in (cells_item, points_item))
        or any("Reference" in item.attrib for item in (cells_item, points_item))
        or topology_type.lower() == "mixed"
        or geometry_type not in ("XY", "XYZ")
    ):
        return _read_xdmf_with_meshio(path)
    cell_type = _xdmf_cell_type(topology_type, name)
    cells = _xdmf_array(cells_item, name).reshape(-1, 3 if cell_type == "triangle" else 4)
    points = _xdmf_array(points_item, name).reshape(-1, len(geometry_type))
    return points, cells, cell_type


def _read_xdmf_with_meshio(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """HDF5 data, references or mixed topologies: meshio, which always needs h5py."""
    try:
        return _read_meshio(path, "xdmf")
    except ModuleNotFoundError as err:
        raise MeshError(
            f"{path}: this XDMF file keeps its data outside the XML (e.g. in HDF5) or uses "
            f"features qcfem's own reader lacks; reading it through meshio needs h5py ({err})"
        ) from err


def _xdmf_cell_type(topology_type: str, name: str) -> str:
    for cell_type, xdmf_name in _XDMF_CELL_TYPES.items():
        if topology_type.lower() == xdmf_name.lower():
            return cell_type
    raise MeshError(
        f"{name}: XDMF topology {topology_type!r}; qcfem reads Triangle or Quadrilateral meshes"
    )


def _xdmf_array(item: ET.Element, name: str) -> np.ndarray:
    number_type = item.get("DataType", item.get("NumberType", "Float"))
    dtype = _XDMF_DTYPES.get((number_type, item.get("Precision", "4")), np.dtype(np.float64))
    text = (item.text or "").encode("ascii")
    values, _ = _parse_rows(text, name, "XDMF data", integers=dtype.kind in "iu")
    shape = tuple(int(d) for d in item.get("Dimensions", str(values.size)).split())
    if values.size != int(np.prod(shape)):
        raise MeshError(f"{name}: XDMF data item has {values.size} values, expected {shape}")
    if dtype.kind in "iu":
        return _as_indices(values, name, "XDMF topology").reshape(shape)
    return values.reshape(shape)


def _write_xdmf(
    path: Path, points: np.ndarray, cells: np.ndarray, cell_data: dict, point_data: dict
) -> None:
    cell_type = _cell_type(cells.shape[1])
    root = ET.Element("Xdmf", Version="3.0")
    grid = ET.SubElement(ET.SubElement(root, "Domain"), "Grid", Name="Grid")
    topology = ET.SubElement(
        grid,
        "Topology",
        TopologyType=_XDMF_CELL_TYPES[cell_type],
        NumberOfElements=str(cells.shape[0]),
        NodesPerElement=str(cells.shape[1]),
    )
    _xdmf_data_item(topology, cells)
    _xdmf_data_item(ET.SubElement(grid, "Geometry", GeometryType="XYZ"), points)
    for center, data in (("Node", point_data), ("Cell", cell_data)):
        for key, values in data.items():
            attribute = ET.SubElement(
                grid,
                "Attribute",
                Name=key,
                AttributeType=_xdmf_attribute_type(values),
                Center=center,
            )
            _xdmf_data_item(attribute, values)
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)


def _xdmf_data_item(parent: ET.Element, array: np.ndarray) -> None:
    number_type, precision = _XDMF_NUMBER_TYPES[array.dtype.name]
    item = ET.SubElement(
        parent,
        "DataItem",
        DataType=number_type,
        Dimensions=" ".join(str(s) for s in array.shape),
        Format="XML",
        Precision=precision,
    )
    item.text = "\n" + _format_rows(array, "{!r}" if array.dtype.kind == "f" else "{}")


def _xdmf_attribute_type(values: np.ndarray) -> str:
    if values.ndim == 1 or values.shape[1] == 1:
        return "Scalar"
    return {2: "Vector", 3: "Vector", 9: "Tensor"}.get(values.shape[1], "Matrix")


# ----------------------------------------------------------------------------------------
# meshio formats

_MESHIO_FORMATS = {
    ".ply": "ply",
    ".stl": "stl",
    ".vtu": "vtu",
    ".vtk": "vtk",
    ".msh": "gmsh",
}


def _read_meshio(path: Path, file_format: str) -> tuple[np.ndarray, np.ndarray, str]:
    """Read through meshio's format module (meshio.read would print and sys.exit)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mesh = getattr(meshio, file_format).read(str(path))
    cells, cell_type = _cells_from_blocks([(b.type, b.data) for b in mesh.cells], str(path))
    points = np.asarray(mesh.points, dtype=np.float64)
    if file_format == "stl":
        points, cells = _merge_stl_points(_pad_to_3d(points), cells)
    return points, cells, cell_type


def _is_surface_block(block_type: str, data: np.ndarray) -> bool:
    """Whether a meshio block holds triangles or quadrilaterals."""
    return block_type in ("triangle", "quad", "polygon") and np.asarray(data).shape[1] in (3, 4)


def _cells_from_blocks(blocks: list[tuple[str, np.ndarray]], name: str) -> tuple[np.ndarray, str]:
    """Concatenate the triangle or quadrilateral blocks; ignore vertex and line blocks."""
    surface: dict[int, list[np.ndarray]] = {3: [], 4: []}
    others: set[str] = set()
    for block_type, data in blocks:
        data = np.asarray(data)
        if block_type.startswith(("vertex", "line")):
            continue
        if block_type in ("triangle", "quad", "polygon") and data.shape[1] in surface:
            surface[data.shape[1]].append(data)
        elif block_type == "polygon":
            raise MeshError(
                f"{name} has faces with {data.shape[1]} vertices; qcfem reads triangle or "
                "quadrilateral meshes"
            )
        else:
            others.add(block_type)
    if others:
        raise MeshError(
            f"{name} contains {', '.join(sorted(others))} cells; qcfem reads surface meshes "
            "of linear triangles or quadrilaterals"
        )
    num = {k: sum(len(d) for d in v) for k, v in surface.items()}
    if num[3] and num[4]:
        sizes = [np.full(len(d), d.shape[1]) for _, d in blocks if _is_surface_block(_, d)]
        raise _mixed_error(name, np.concatenate(sizes))
    k = 3 if num[3] else 4
    if not num[k]:
        raise MeshError(f"{name}: the file has no triangles or quadrilaterals")
    return np.concatenate(surface[k]).astype(np.int64), _cell_type(k)


def _merge_stl_points(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident STL corners; vertices are numbered by first appearance."""
    corners = points[cells].reshape(-1, 3)
    numbered = np.arange(corners.shape[0]).reshape(cells.shape)
    merged, merged_cells, _ = merge_coincident_vertices(corners, numbered)
    return merged, merged_cells


def _meshio_writer(file_format: str, **options: object) -> _Writer:
    def write(path: Path, points: np.ndarray, cells: np.ndarray, cdata: dict, pdata: dict) -> None:
        cell_type = _MESHIO_CELL_TYPES[_cell_type(cells.shape[1])]
        if file_format == "ply" and cells.max(initial=0) <= _INT32_MAX:
            cells = cells.astype(np.int32)  # meshio's PLY writer warns about int64
        cell_data = {key: [value] for key, value in cdata.items()}
        if file_format == "gmsh22":
            for tag in ("gmsh:physical", "gmsh:geometrical"):
                cell_data.setdefault(tag, [np.zeros(cells.shape[0], dtype=np.int32)])
        mesh = meshio.Mesh(points, [(cell_type, cells)], point_data=pdata, cell_data=cell_data)
        with np.errstate(all="ignore"):  # STL normals of degenerate triangles
            meshio.write(path, mesh, file_format=file_format, **options)

    return write


# ----------------------------------------------------------------------------------------
# writing


def _points_for_writing(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.dtype.kind not in "fiu":
        raise InputError(
            f"points must be an (n, 2) or (n, 3) array of numbers, got shape {pts.shape} "
            f"and dtype {pts.dtype}"
        )
    return _pad_to_3d(pts.astype(np.float64))


def _cells_for_writing(cells: np.ndarray, num_points: int) -> np.ndarray:
    cls = np.asarray(cells)
    if cls.ndim != 2 or cls.shape[1] not in (3, 4) or cls.dtype.kind not in "iu":
        raise InputError(
            f"cells must be an (m, 3) or (m, 4) integer array, got shape {cls.shape} and "
            f"dtype {cls.dtype}"
        )
    if cls.shape[0] == 0:
        raise InputError("cells is empty; a surface mesh needs at least one cell")
    bad = np.flatnonzero(((cls < 0) | (cls >= num_points)).any(axis=1))
    if bad.size:
        raise InputError(
            f"cells {', '.join(map(str, bad[:10].tolist()))} refer to vertices outside "
            f"[0, {num_points})"
        )
    return np.ascontiguousarray(cls, dtype=np.int64)


def _data_for_writing(
    data: Mapping[str, np.ndarray] | None, size: int, kind: str
) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, value in (data or {}).items():
        array = np.asarray(value)
        if array.dtype == bool:
            array = array.astype(np.uint8)
        if (
            array.ndim not in (1, 2)
            or array.shape[0] != size
            or array.dtype.name not in _XDMF_NUMBER_TYPES
        ):
            raise InputError(
                f"{kind} data {key!r} must be a numeric array of length {size} (1 or 2 "
                f"dimensions), got shape {array.shape} and dtype {array.dtype}"
            )
        out[str(key)] = np.ascontiguousarray(array)
    return out


def atomic_write(target: Path, write: Callable[[Path], None]) -> None:
    """Write ``target`` through a temporary file in its directory, then rename it.

    ``write(tmp)`` writes the temporary file; on any failure it is removed, so
    ``target`` is either the complete new file or untouched.
    """
    fd, name = tempfile.mkstemp(
        dir=target.parent, prefix=f".{target.stem}.tmp-", suffix=target.suffix
    )
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        os.chmod(tmp, _new_file_mode(target))
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _new_file_mode(target: Path) -> int:
    """Permissions for the output: those of the file it replaces, else 0o666 & ~umask."""
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0o022)
        os.umask(umask)
        return 0o666 & ~umask


_READERS: dict[str, _Reader] = {
    ".off": _read_off,
    ".obj": _read_obj,
    ".xdmf": _read_xdmf,
    **{
        suffix: functools.partial(_read_meshio, file_format=fmt)
        for suffix, fmt in _MESHIO_FORMATS.items()
    },
}

_WRITERS: dict[str, _Writer] = {
    ".off": _write_off,
    ".obj": _write_obj,
    ".xdmf": _write_xdmf,
    ".ply": _meshio_writer("ply"),
    ".stl": _meshio_writer("stl"),
    ".vtu": _meshio_writer("vtu"),
    ".vtk": _meshio_writer("vtk"),
    ".msh": _meshio_writer("gmsh22", binary=True),
}
