"""Checking a surface mesh before dolfinx sees it.

:func:`validate_surface` checks a triangle or quadrilateral surface mesh given as
numpy arrays, rejects it with a :class:`~qcfem.errors.MeshError` naming the
offending cells or vertices when it is unusable, orients its cells consistently
and computes its topology (boundary, components, Euler characteristic, genus).

The checks, in order:

1. shapes and types, vertex indices in range;
2. finite coordinates of the vertices that cells use;
3. no cell repeats a vertex;
4. cell sizes double precision holds (:data:`LENGTH_RANGE`), and no zero-area or
   needle-thin cells (:data:`DEGENERATE_RATIO`);
5. no cell occurs twice (same vertex set);
6. every edge is used by at most two cells;
7. the cells around every vertex form a single fan;
8. every connected component is orientable; cells are reoriented so that each
   component keeps the orientation of the majority of its cells.

Vertices that no cell uses are ignored by all checks and kept unchanged.
Everything is vectorised (numpy sorting and scipy.sparse.csgraph); a million
cells take about a second. The module needs neither dolfinx nor MPI.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from qcfem.errors import MeshError

__all__ = [
    "DEGENERATE_RATIO",
    "LENGTH_RANGE",
    "ValidSurface",
    "cell_quality",
    "cell_sizes",
    "degenerate_cells",
    "graph_components",
    "out_of_range_cells",
    "validate_surface",
]

DEGENERATE_RATIO = 1e-7
"""A cell is degenerate when its area divided by the square of its longest edge is
below this (for quadrilaterals: either triangle (0, 1, 2) or (0, 2, 3)): zero-area,
or so thin (a smallest angle below about 1e-5 degrees) that the surface finite
elements cannot measure it.  UFL computes the area element of a manifold cell as
``sqrt(det(J^T J))``, whose determinant cancels to a relative error of about
``1e-16 / (2 ratio^2)``: 0.6% at 1e-7, every digit (NaN in the matrix) near 1e-8.
An equilateral triangle has 0.433; the thinnest cells of the real meshes in
``shared/meshes`` have 1.8e-3 (kitten-18-holes.off) and 4.8e-3 (igl-camelhead.off),
a marching-cubes sphere 4e-5, while rounding errors of a truly flat cell are
about 1e-16."""

LENGTH_RANGE = (2e-77, 1e76)
"""The sizes of a cell (its largest coordinate difference, in any unit) that double
precision holds: the finite elements form fourth powers of lengths (``det(J^T J)``),
which must stay normal doubles (``(2e-77)^4 = 1.6e-307``, ``(1e76)^4 = 1e304``).
Spheres scaled by 1e-75 and 1e75 (cells of 7e-77 and 7e73) remesh as at scale 1."""

_MAX_LISTED = 10  # error messages and notes list at most this many indices

_CELL_TYPES = {3: "triangle", 4: "quadrilateral"}
_FLIP = {3: np.array([1, 0, 2]), 4: np.array([1, 0, 3, 2])}


@dataclass(frozen=True, eq=False)
class ValidSurface:
    """A checked, consistently oriented surface mesh and its topology.

    Attributes:
        points: ``(n, 3)`` float64, all input points unchanged (2D input gets z = 0).
        cells: ``(m, k)`` int64, consistently oriented (see ``flipped``), input order.
        cell_type: ``"triangle"`` or ``"quadrilateral"``.
        flipped: ``(m,)`` bool, cells whose orientation was reversed. A reversed
            triangle ``(a, b, c)`` is ``(b, a, c)``, a quadrilateral ``(a, b, c, d)``
            is ``(b, a, d, c)``: the first edge stays on the same vertex pair.
        used: ``(n,)`` bool, vertices referenced by some cell.
        boundary_vertices: ``(n,)`` bool, vertices on a boundary edge.
        boundary_edges: ``(b, 2)`` int64 vertex pairs of the edges used by one cell, in
            the direction in which their (reoriented) cell traverses them.
        num_components: Number of edge-connected components.
        euler_characteristic: ``V - E + F`` over the used vertices.
        num_boundary_loops: Number of closed boundary curves.
        notes: Human-readable remarks (reoriented cells, unused vertices).
    """

    points: np.ndarray
    cells: np.ndarray
    cell_type: str
    flipped: np.ndarray
    used: np.ndarray
    boundary_vertices: np.ndarray
    boundary_edges: np.ndarray
    num_components: int
    euler_characteristic: int
    num_boundary_loops: int
    notes: tuple[str, ...]

    @property
    def genus(self) -> int | None:
        """The genus ``(2 - chi - loops) / 2`` of a connected surface, else ``None``."""
        if self.num_components != 1:
            return None
        return (2 * self.num_components - self.euler_characteristic - self.num_boundary_loops) // 2


@dataclass(frozen=True)
class _Edges:
    """Edges of a cell array built from its half-edges ``h = cell * k + corner``.

    ``tail[h]`` and ``head[h]`` are the vertices half-edge ``h`` goes from and to;
    half-edges of edge ``e`` are ``order[start[e] : start[e] + count[e]]``, ascending.
    """

    tail: np.ndarray
    head: np.ndarray
    order: np.ndarray
    start: np.ndarray
    count: np.ndarray
    vertices: np.ndarray  # (E, 2) sorted vertex pairs

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The two half-edges of every edge used by exactly two cells."""
        interior = self.start[self.count == 2]
        return self.order[interior], self.order[interior + 1]


def validate_surface(
    points: np.ndarray,
    cells: np.ndarray,
    *,
    cell_type: str | None = None,
    name: str = "mesh",
) -> ValidSurface:
    """Check a surface mesh and orient it consistently.

    Args:
        points: ``(n, 2)`` or ``(n, 3)`` vertex coordinates.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals, 0-based.
        cell_type: ``"triangle"`` or ``"quadrilateral"``, checked against ``cells``;
            inferred when ``None``.
        name: Prefix of error messages (e.g. the file name).

    Returns:
        The checked mesh, reoriented where needed, with its topology.

    Raises:
        MeshError: The mesh fails one of the checks listed in the module docstring;
            the message names the offending cells or vertices (0-based).
    """
    pts = _check_points(points, name)
    cls = _check_cells(cells, pts.shape[0], cell_type, name)
    used = np.bincount(cls.ravel(), minlength=pts.shape[0]) > 0
    _check_finite(pts, used, name)
    _check_repeated_vertices(cls, name)
    _check_scale(pts, cls, name)
    _check_degenerate(pts, cls, name)
    _check_duplicate_cells(cls, name)
    edges = _build_edges(cls, pts.shape[0])
    _check_manifold_edges(edges, cls.shape[1], name)
    _check_manifold_vertices(edges, cls.shape, pts.shape[0], name)
    flipped, num_components = _orient(edges, cls.shape, name)
    oriented = cls.copy()
    oriented[flipped] = cls[flipped][:, _FLIP[cls.shape[1]]]
    boundary = _boundary_edges(edges, flipped, cls.shape[1])
    boundary_vertices = np.zeros(pts.shape[0], dtype=bool)
    boundary_vertices[boundary.ravel()] = True
    return ValidSurface(
        points=pts,
        cells=oriented,
        cell_type=_CELL_TYPES[cls.shape[1]],
        flipped=flipped,
        used=used,
        boundary_vertices=boundary_vertices,
        boundary_edges=boundary,
        num_components=num_components,
        euler_characteristic=int(used.sum()) - edges.vertices.shape[0] + cls.shape[0],
        num_boundary_loops=_count_loops(boundary, boundary_vertices),
        notes=_notes(flipped, used, pts)
        + _coincident_note(pts, used)
        + _folded_back_note(pts, oriented, edges),
    )


# ----------------------------------------------------------------------------------------
# message helpers


def _listing(indices: np.ndarray | list[int]) -> str:
    """``"3, 7, 9"``, or the first ``_MAX_LISTED`` then ``"... and N more"``."""
    flat = np.asarray(indices).ravel()
    shown = ", ".join(str(i) for i in flat[:_MAX_LISTED].tolist())
    extra = flat.size - _MAX_LISTED
    return f"{shown} ... and {extra} more" if extra > 0 else shown


def _named(word: str, indices: np.ndarray) -> str:
    """``"cell 7"``, ``"cells 3, 11"``, ``"vertices 5, 10"``."""
    many = "vertices" if word == "vertex" else word + "s"
    return f"{word if np.size(indices) == 1 else many} {_listing(indices)}"


def _plural(count: int, word: str) -> str:
    """``"1 cell"``, ``"3 cells"``, ``"2 vertices"``."""
    if count == 1:
        return f"{count} {word}"
    return f"{count} {'vertices' if word == 'vertex' else word + 's'}"


# ----------------------------------------------------------------------------------------
# 1-5: arrays, coordinates and single cells


def _check_points(points: np.ndarray, name: str) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.dtype.kind not in "fiu":
        raise MeshError(
            f"{name}: points must be an (n, 2) or (n, 3) array of real numbers, got shape "
            f"{pts.shape} and dtype {pts.dtype}"
        )
    out = np.zeros((pts.shape[0], 3))
    out[:, : pts.shape[1]] = pts
    return out


def _check_mixed(cells: np.ndarray | Sequence[Sequence[int]], name: str) -> None:
    """MeshError for a list of cells of different lengths (triangles and quadrilaterals
    mixed), naming the cells of the fewer kind."""
    if isinstance(cells, np.ndarray) or not hasattr(cells, "__len__"):
        return
    try:
        sizes = np.array([len(c) for c in cells])
    except TypeError:
        return
    if sizes.size == 0 or np.all(sizes == sizes[0]):
        return
    tri, quad = np.flatnonzero(sizes == 3), np.flatnonzero(sizes == 4)
    other = np.flatnonzero((sizes != 3) & (sizes != 4))
    if other.size:
        raise MeshError(
            f"{name}: {_named('cell', other)} {'has' if other.size == 1 else 'have'} neither "
            "3 nor 4 vertices; qcfem reads triangle or quadrilateral meshes"
        )
    few, word = (tri, "triangle") if tri.size <= quad.size else (quad, "quadrilateral")
    raise MeshError(
        f"{name} mixes {_plural(tri.size, 'triangle')} and "
        f"{_plural(quad.size, 'quadrilateral')} (the {word}s are {_named('cell', few)}); "
        "qcfem reads meshes of a single cell type"
    )


def _check_cells(cells: np.ndarray, n: int, cell_type: str | None, name: str) -> np.ndarray:
    _check_mixed(cells, name)
    cls = np.asarray(cells)
    if cls.ndim != 2 or cls.shape[1] not in (3, 4) or cls.dtype.kind not in "iu":
        raise MeshError(
            f"{name}: cells must be an (m, 3) or (m, 4) integer array, got shape {cls.shape} "
            f"and dtype {cls.dtype}"
        )
    if cls.shape[0] == 0:
        raise MeshError(f"{name}: the mesh has no cells")
    if cell_type is not None and cell_type not in _CELL_TYPES.values():
        raise MeshError(
            f"{name}: unknown cell_type {cell_type!r}, use 'triangle' or 'quadrilateral'"
        )
    if cell_type is not None and _CELL_TYPES[cls.shape[1]] != cell_type:
        raise MeshError(
            f"{name}: cell_type is {cell_type!r} but the cells have {cls.shape[1]} vertices"
        )
    bad = np.flatnonzero(((cls < 0) | (cls >= n)).any(axis=1))
    if bad.size:
        raise MeshError(f"{name}: vertex indices outside [0, {n}) in {_named('cell', bad)}")
    return np.ascontiguousarray(cls, dtype=np.int64)


def _check_finite(points: np.ndarray, used: np.ndarray, name: str) -> None:
    bad = np.flatnonzero(used & ~np.isfinite(points).all(axis=1))
    if bad.size:
        raise MeshError(
            f"{name}: NaN or infinite coordinates at {_named('vertex', bad)}, which cells use"
        )


def _check_repeated_vertices(cells: np.ndarray, name: str) -> None:
    ordered = np.sort(cells, axis=1)
    bad = np.flatnonzero((ordered[:, 1:] == ordered[:, :-1]).any(axis=1))
    if bad.size:
        raise MeshError(f"{name}: a vertex occurs twice in {_named('cell', bad)}")


def _triangle_quality(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Area divided by the square of the longest edge, per triangle ``(a, b, c)``."""
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max([np.sum((b - a) ** 2, 1), np.sum((c - b) ** 2, 1), np.sum((a - c) ** 2, 1)], 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return area / longest


def cell_quality(corners: np.ndarray) -> np.ndarray:
    """Area over squared longest edge of each cell (quadrilaterals: the worse of the
    triangles (0, 1, 2) and (0, 2, 3)); a cell is degenerate below
    :data:`DEGENERATE_RATIO`.

    Args:
        corners: ``(m, 3, 3)`` or ``(m, 4, 3)`` the cells' corners, in cyclic order.
    """
    p = [corners[:, i] for i in range(corners.shape[1])]
    if len(p) == 3:
        return _triangle_quality(*p)
    return np.minimum(_triangle_quality(p[0], p[1], p[2]), _triangle_quality(p[0], p[2], p[3]))


def cell_sizes(corners: np.ndarray) -> np.ndarray:
    """The largest coordinate difference within each cell (no squares, so no overflow):
    the size :data:`LENGTH_RANGE` bounds."""
    return np.abs(corners - corners[:, :1]).max(axis=(1, 2))


def out_of_range_cells(corners: np.ndarray) -> np.ndarray:
    """The cells (of ``(m, k, 3)`` cyclic corners) whose size is outside
    :data:`LENGTH_RANGE` (a cell of size 0 is left to :func:`degenerate_cells`)."""
    size = cell_sizes(corners)
    low, high = LENGTH_RANGE
    return np.flatnonzero((size > 0) & ~((size >= low) & (size <= high)))


def degenerate_cells(corners: np.ndarray) -> np.ndarray:
    """The cells (of ``(m, k, 3)`` cyclic corners) below :data:`DEGENERATE_RATIO`."""
    return np.flatnonzero(~(cell_quality(corners) >= DEGENERATE_RATIO))


def _check_scale(points: np.ndarray, cells: np.ndarray, name: str) -> None:
    low, high = LENGTH_RANGE
    bad = out_of_range_cells(points[cells])
    if bad.size:
        size = cell_sizes(points[cells[bad]])
        raise MeshError(
            f"{name}: {_named('cell', bad)} of size {size.min():.3g} to "
            f"{size.max():.3g}, outside {low:g} to {high:g}: their squared areas "
            "underflow or overflow double precision; scale the mesh (the maps and remeshes "
            "do not depend on its units)"
        )


def _check_degenerate(points: np.ndarray, cells: np.ndarray, name: str) -> None:
    bad = degenerate_cells(points[cells])
    if bad.size:
        raise MeshError(
            f"{name}: zero-area or needle-thin (degenerate) {_named('cell', bad)}: "
            f"area / longest edge^2 < {DEGENERATE_RATIO:g}, a smallest angle below about "
            "1e-5 degrees, too thin for the surface finite elements"
        )


def _check_duplicate_cells(cells: np.ndarray, name: str) -> None:
    ordered = np.sort(cells, axis=1)
    order = np.lexsort(ordered.T[::-1])
    same = (ordered[order[1:]] == ordered[order[:-1]]).all(axis=1)
    if not same.any():
        return
    group_start = np.flatnonzero(np.concatenate(([True], ~same)))
    first_of_group = np.repeat(order[group_start], np.diff(np.append(group_start, order.size)))
    later = np.flatnonzero(np.concatenate(([False], same)))
    pairs = np.sort(np.column_stack([first_of_group[later], order[later]]), axis=1)
    pairs = pairs[np.lexsort(pairs.T[::-1])]
    shown = ", ".join(f"{a} and {b}" for a, b in pairs[:_MAX_LISTED].tolist())
    extra = f" ... and {len(pairs) - _MAX_LISTED} more" if len(pairs) > _MAX_LISTED else ""
    raise MeshError(
        f"{name}: repeated cells (same vertices as an earlier cell): cells {shown}{extra}"
    )


# ----------------------------------------------------------------------------------------
# 6-7: edges and vertex fans


def _build_edges(cells: np.ndarray, n: int) -> _Edges:
    tail = cells.ravel()
    head = np.roll(cells, -1, axis=1).ravel()
    low, high = np.minimum(tail, head), np.maximum(tail, head)
    key = low * n + high
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    start = np.flatnonzero(np.concatenate(([True], ordered[1:] != ordered[:-1])))
    count = np.diff(np.append(start, ordered.size))
    first = order[start]
    return _Edges(tail, head, order, start, count, np.column_stack([low[first], high[first]]))


def _check_manifold_edges(edges: _Edges, k: int, name: str) -> None:
    bad = np.flatnonzero(edges.count > 2)
    if not bad.size:
        return
    described = []
    for e in bad[:_MAX_LISTED].tolist():  # at most _MAX_LISTED edges, for the message only
        cells = edges.order[edges.start[e] : edges.start[e] + edges.count[e]] // k
        a, b = edges.vertices[e].tolist()
        described.append(f"edge ({a}, {b}) by cells {_listing(cells)}")
    extra = f" ... and {bad.size - _MAX_LISTED} more" if bad.size > _MAX_LISTED else ""
    raise MeshError(
        f"{name}: non-manifold edges used by more than two cells: " + "; ".join(described) + extra
    )


def _corner_at(edges: _Edges, half: np.ndarray, vertex: np.ndarray, k: int) -> np.ndarray:
    """The corner (same numbering as half-edges) of half-edge ``half``'s cell at ``vertex``."""
    following = half - half % k + (half % k + 1) % k
    return np.where(edges.tail[half] == vertex, half, following)


def _check_manifold_vertices(edges: _Edges, shape: tuple[int, int], n: int, name: str) -> None:
    """Every vertex's corners must be connected through the edges at that vertex."""
    m, k = shape
    first, second = edges.pairs()
    low = np.minimum(edges.tail[first], edges.head[first])
    high = np.maximum(edges.tail[first], edges.head[first])
    rows = np.concatenate([_corner_at(edges, first, low, k), _corner_at(edges, first, high, k)])
    cols = np.concatenate([_corner_at(edges, second, low, k), _corner_at(edges, second, high, k)])
    num, labels = graph_components(rows, cols, m * k)
    vertex_of_fan = np.empty(num, dtype=np.int64)
    vertex_of_fan[labels] = edges.tail
    fans = np.bincount(vertex_of_fan, minlength=n)
    bad = np.flatnonzero(fans > 1)
    if bad.size:
        around = np.flatnonzero(edges.tail == bad[0]) // k
        raise MeshError(
            f"{name}: non-manifold {_named('vertex', bad)}: the cells around "
            f"{'it' if bad.size == 1 else 'each'} form separate fans that touch only at the "
            f"vertex (like a bow-tie); vertex {bad[0]} has {fans[bad[0]]} fans of cells "
            f"{_listing(around)}"
        )


def graph_components(rows: np.ndarray, cols: np.ndarray, size: int) -> tuple[int, np.ndarray]:
    """The connected components of the graph on ``size`` nodes with the edges
    ``(rows[i], cols[i])``: their number and each node's label."""
    graph = coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(size, size))
    return connected_components(graph.tocsr(), directed=False)


# ----------------------------------------------------------------------------------------
# 8: orientation


def _orient(edges: _Edges, shape: tuple[int, int], name: str) -> tuple[np.ndarray, int]:
    """Find the cells to flip through the orientation double cover.

    Node ``c`` is cell ``c`` as given, node ``c + m`` the reversed cell. Cells sharing an
    edge are linked so that linked nodes induce opposite directions on the edge.

    Returns:
        The flipped mask and the number of connected components.
    """
    m, k = shape
    first, second = edges.pairs()
    c1, c2 = first // k, second // k
    same = edges.tail[first] == edges.tail[second]  # both traverse the edge the same way
    rows = np.concatenate([c1, c1 + m])
    cols = np.concatenate([np.where(same, c2 + m, c2), np.where(same, c2, c2 + m)])
    _, labels = graph_components(rows, cols, 2 * m)
    kept, reversed_ = labels[:m], labels[m:]
    _check_orientable(kept == reversed_, kept, name)
    component = np.unique(np.minimum(kept, reversed_), return_inverse=True)[1].reshape(-1)
    second_sheet = kept > reversed_  # the two orientation classes of each component
    num = int(component.max()) + 1
    size = np.bincount(component, minlength=num)
    on_second = np.bincount(component, weights=second_sheet, minlength=num)
    lowest = np.unique(component, return_index=True)[1]  # lowest-numbered cell per component
    flip_second = np.where(
        2 * on_second == size, ~second_sheet[lowest], 2 * on_second < size
    )  # flip the minority class; ties keep the lowest cell's class
    return np.where(flip_second[component], second_sheet, ~second_sheet), num


def _check_orientable(twisted: np.ndarray, labels: np.ndarray, name: str) -> None:
    if not twisted.any():
        return
    bad_labels = np.unique(labels[twisted])
    cells = np.flatnonzero(labels == labels[np.flatnonzero(twisted)[0]])
    others = f" ({bad_labels.size} such components)" if bad_labels.size > 1 else ""
    raise MeshError(
        f"{name}: a connected component of {_plural(cells.size, 'cell')} is not orientable "
        f"(like a Möbius strip){others}: cells {_listing(cells)}"
    )


# ----------------------------------------------------------------------------------------
# topology


def _boundary_edges(edges: _Edges, flipped: np.ndarray, k: int) -> np.ndarray:
    half = edges.order[edges.start[edges.count == 1]]
    reverse = flipped[half // k]
    tail, head = edges.tail[half], edges.head[half]
    return np.column_stack([np.where(reverse, head, tail), np.where(reverse, tail, head)])


def _count_loops(boundary: np.ndarray, boundary_vertices: np.ndarray) -> int:
    if boundary.shape[0] == 0:
        return 0
    _, labels = graph_components(boundary[:, 0], boundary[:, 1], boundary_vertices.size)
    return int(np.unique(labels[boundary_vertices]).size)


def _coincident_note(points: np.ndarray, used: np.ndarray) -> tuple[str, ...]:
    """A note naming used vertices at the same position as another (a seam whose
    vertices are duplicated, e.g. at a texture seam of an OBJ file: the mesh is cut
    there, and a remesh keeps both copies fixed as boundary vertices)."""
    index = np.flatnonzero(used)
    p = points[index]
    order = np.lexsort((p[:, 2], p[:, 1], p[:, 0]))
    same = np.all(p[order[1:]] == p[order[:-1]], axis=1)
    if not same.any():
        return ()
    twins = np.zeros(index.size, dtype=bool)
    twins[order[1:][same]] = twins[order[:-1][same]] = True
    found = index[twins]
    return (
        f"{_plural(found.size, 'vertex')} at the same position as another ({_listing(found)}): "
        "the mesh is cut there (duplicated seam vertices? qcfem remesh --merge-vertices, "
        "or qcfem.merge_coincident_vertices, joins them)",
    )


FOLDED_BACK_DEG = 175.0
"""Two cells whose normals are more than this apart across their shared edge fold back
onto each other (a flat mesh with a cell turned over, an overlap): a note."""


def _folded_back_note(points: np.ndarray, cells: np.ndarray, edges: _Edges) -> tuple[str, ...]:
    k = cells.shape[1]
    corners = points[cells]
    if k == 3:
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    else:
        normals = np.cross(corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 1])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    shared = np.flatnonzero(edges.count == 2)
    a = edges.order[edges.start[shared]] // k
    b = edges.order[edges.start[shared] + 1] // k
    back = np.einsum("ij,ij->i", normals[a], normals[b]) < np.cos(np.radians(FOLDED_BACK_DEG))
    if not back.any():
        return ()
    # name the cells turned over: those folding back across most of their shared edges
    m = cells.shape[0]
    folds = np.bincount(np.concatenate([a[back], b[back]]), minlength=m)
    turned = np.flatnonzero(2 * folds > np.bincount(np.concatenate([a, b]), minlength=m))
    found = turned if turned.size else np.flatnonzero(folds)
    return (
        f"{_plural(found.size, 'cell')} turned over onto {'its' if found.size == 1 else 'their'} "
        f"neighbours ({_listing(found)}: normals more than {FOLDED_BACK_DEG:g} degrees apart "
        "across an edge): the surface overlaps itself there, and the maps and remeshes keep "
        "that",
    )


def _notes(flipped: np.ndarray, used: np.ndarray, points: np.ndarray) -> tuple[str, ...]:
    notes = []
    if flipped.any():
        cells = np.flatnonzero(flipped)
        notes.append(f"reoriented {_plural(cells.size, 'cell')} ({_listing(cells)})")
    if not used.all():
        unused = np.flatnonzero(~used)
        odd = unused[~np.all(np.isfinite(points[unused]), axis=1)]
        extra = ""
        if odd.size:  # copied to the outputs: say so rather than let a NaN surprise
            extra = f"; {_listing(odd)} with non-finite coordinates, copied as they are"
        notes.append(
            f"{_plural(unused.size, 'vertex')} not used by any cell ({_listing(unused)}{extra}) "
            "kept but ignored"
        )
    return tuple(notes)
