"""Sharp creases of a surface mesh: the edges a remesh keeps where they are.

A CAD part's edges are creases of its mesh: the cells on the two sides of a
crease edge meet at a large dihedral angle.  A remesh that moves a crease vertex
within the tangent plane of its averaged normal cuts the crease (the gmsh
box-with-cylinder of ``docs/remeshing.md``: its box edges zigzag by up to the
deviation limit), so :func:`qcfem.remesh` keeps the vertices of the creases
fixed, in the map and in the passes after it.

An edge is *sharp* when the normals of its two cells are more than
``angle_deg`` apart (:data:`CREASE_ANGLE`) and both cells are well shaped
(smallest angle at least :data:`CREASE_CELL_ANGLE`: a sliver's normal is noise,
and a scanned surface's slivers meet at any angle); a *crease* is a connected
set of at least :data:`CREASE_EDGES` sharp edges, together at least
:data:`CREASE_LENGTH` of the surface's size long (a bump of a scan, or a short
sharp line, is not a feature line) that runs along curves: at no more than
:data:`CREASE_ZIGZAG` of its vertices of two sharp edges does it turn by more
than :data:`CREASE_TURN` (a CAD mesh's crease edges follow its curve: on the
shapes named below no turn reaches 45 degrees; the sharp edges of a noisy scan
form a zigzagging network: an icosphere of 20480 cells with radial noise of 0.6 of
its edge length has sharp sets of 200-250 edges, 4-5 sizes long, that turn by
more than 60 degrees at 37-50% of their vertices, and would otherwise pin 5553
of its 10242 vertices).  On the 23 shared meshes this finds the CSG
intersection curve of ``intersection.off`` and ``intersection-quads.off``
(108 edges, 2.0 sizes long) and nothing else: the longest other sets are
``double-torus-quads.off``'s (8 edges of its coarse quads, 0.28 sizes) and
``moai.off``'s (8 edges, 0.06 sizes); gmsh's box with a cylinder through it
(``docs/remeshing.md``) has its 12 edges and the two circles (0.76 sizes each).

Nothing here needs dolfinx; :func:`crease_vertex_ids` works on one process's
whole mesh or, with a communicator, on each rank's part of it.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from qcfem.geometry.metrics import corner_normals, interior_angles

__all__ = [
    "CREASE_ANGLE",
    "CREASE_CELL_ANGLE",
    "CREASE_EDGES",
    "CREASE_LENGTH",
    "CREASE_TURN",
    "CREASE_ZIGZAG",
    "crease_edges",
    "crease_vertex_ids",
    "sharp_edges",
]

#: Cells whose normals are farther apart than this (degrees) meet at a sharp edge.
CREASE_ANGLE = 60.0

#: A sharp edge's two cells have smallest angles of at least this (degrees).
CREASE_CELL_ANGLE = 20.0

#: A crease has at least this many sharp edges, connected.
CREASE_EDGES = 6

#: A crease is at least this long, as a share of its surface's size
#: (:func:`qcfem.geometry.metrics.extent`, of its connected component).
CREASE_LENGTH = 0.3

#: A crease's edges turn by more than this (degrees) from one to the next ...
CREASE_TURN = 60.0

#: ... at no more than this share of its vertices of two sharp edges: it runs along
#: curves, not zigzag (:func:`_long_chains`).
CREASE_ZIGZAG = 0.2


def sharp_edges(
    points: np.ndarray,
    cells: np.ndarray,
    angle_deg: float = CREASE_ANGLE,
    cell_angle_deg: float = CREASE_CELL_ANGLE,
) -> np.ndarray:
    """``(k, 2)`` the sharp edges of a consistently oriented triangle or quadrilateral
    mesh (vertex pairs, lower index first, in increasing order): an edge of two cells
    whose normals are more than ``angle_deg`` apart, both cells' smallest angle at least
    ``cell_angle_deg``.  An edge of one cell (the boundary, or the rim of a rank's part)
    is not sharp."""
    cells = np.asarray(cells, dtype=np.int64)
    if cells.shape[0] == 0:
        return np.empty((0, 2), dtype=np.int64)
    normals = corner_normals(np.take(points, cells, axis=0))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    good = np.degrees(interior_angles(points, cells).min(axis=1)) >= cell_angle_deg
    k = cells.shape[1]
    edges = np.sort(np.stack([cells, np.roll(cells, -1, axis=1)], axis=2), axis=2).reshape(-1, 2)
    owner = np.repeat(np.arange(cells.shape[0]), k)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges, owner = edges[order], owner[order]
    _, first, counts = np.unique(edges, axis=0, return_index=True, return_counts=True)
    pair = first[counts == 2]  # an edge of exactly two cells, listed next to each other
    a, b = owner[pair], owner[pair + 1]
    cosine = np.einsum("ij,ij->i", normals[a], normals[b])
    sharp = (cosine < np.cos(np.radians(angle_deg))) & good[a] & good[b]
    return edges[pair[sharp]]


def _turns(local: np.ndarray, ends: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The vertices (of ``count``) with exactly two of the edges ``local`` (vertex pairs,
    ``ends``: their ``(k, 2, 3)`` end positions) and the angle (degrees) each turns by
    from one edge to the other: 0 where the edges continue straight on."""
    half = np.concatenate([local, local[:, ::-1]])  # (vertex, neighbour), every edge twice
    at = np.concatenate([ends, ends[:, ::-1]])
    order = np.argsort(half[:, 0], kind="stable")
    half, at = half[order], at[order]
    degree = np.bincount(half[:, 0], minlength=count)
    first = np.searchsorted(half[:, 0], np.arange(count))
    two = np.flatnonzero(degree == 2)
    here = at[first[two], 0]
    incoming = here - at[first[two], 1]
    outgoing = at[first[two] + 1, 1] - here
    norms = np.linalg.norm(incoming, axis=1) * np.linalg.norm(outgoing, axis=1)
    cosine = np.einsum("ij,ij->i", incoming, outgoing) / np.where(norms > 0, norms, 1.0)
    return two, np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def _long_chains(edges: np.ndarray, ends: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Per edge, whether it is in a crease: of the connected sets of ``edges`` (vertex pairs, with
    their ``(k, 2, 3)`` end positions and the ``sizes`` of their surfaces) of at least
    :data:`CREASE_EDGES` edges and :data:`CREASE_LENGTH` sizes that turn by more than
    :data:`CREASE_TURN` at no more than :data:`CREASE_ZIGZAG` of their vertices of two
    edges, computed on the edges' own vertices only."""
    if edges.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    ids, local = np.unique(edges, return_inverse=True)
    local = local.reshape(-1, 2)
    graph = coo_matrix((np.ones(local.shape[0]), (local[:, 0], local[:, 1])), shape=(ids.size,) * 2)
    _, label = connected_components(graph, directed=False)
    sets = label.max() + 1
    of = label[local[:, 0]]
    count = np.bincount(of, minlength=sets)
    lengths = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    length = np.bincount(of, weights=lengths, minlength=sets)
    size = np.zeros(sets)
    np.maximum.at(size, of, sizes)
    two, turn = _turns(local, ends, ids.size)
    inner = np.bincount(label[two], minlength=sets)
    zigzag = np.bincount(label[two], weights=turn > CREASE_TURN, minlength=sets)
    long = (count >= CREASE_EDGES) & (length >= CREASE_LENGTH * size)
    long &= zigzag <= CREASE_ZIGZAG * inner
    return long[of]


def crease_vertex_ids(
    points: np.ndarray,
    cells: np.ndarray,
    sizes: np.ndarray,
    angle_deg: float = CREASE_ANGLE,
    *,
    vertex_ids: np.ndarray | None = None,
    comm: MPI.Comm | None = None,
) -> np.ndarray:
    """The vertices of the mesh's creases (module docstring), increasing: those of
    :func:`crease_edges` (the same arguments)."""
    edges = crease_edges(points, cells, sizes, angle_deg, vertex_ids=vertex_ids, comm=comm)
    return np.unique(edges)


def crease_edges(
    points: np.ndarray,
    cells: np.ndarray,
    sizes: np.ndarray,
    angle_deg: float = CREASE_ANGLE,
    *,
    vertex_ids: np.ndarray | None = None,
    comm: MPI.Comm | None = None,
) -> np.ndarray:
    """The edges of the mesh's creases (module docstring): ``(k, 2)`` vertex pairs,
    lower index first, in increasing order.

    Args:
        points: ``(n, 3)`` positions.
        cells: ``(m, 3)`` or ``(m, 4)`` cells, consistently oriented.
        sizes: ``(n,)`` the size of each vertex's connected component
            (:func:`qcfem.remeshing.halo.component_sizes`), or one size.
        angle_deg: The dihedral angle (degrees) above which an edge is sharp; 180
            finds none.
        vertex_ids: The global index of each row (a rank's part of a mesh, whose
            edges with an owned vertex have all their cells here,
            :mod:`qcfem.remeshing.halo`); default the rows themselves.
        comm: With ``vertex_ids``, the ranks of the parts (collective): every rank
            gets the same ids, those of one process.

    Returns:
        Global indices (``vertex_ids`` numbering) of the crease edges' vertices.
    """
    edges = sharp_edges(points, cells, angle_deg)
    ends = np.take(points, edges, axis=0)  # (k, 2, 3)
    size = np.broadcast_to(np.asarray(sizes, dtype=np.float64), (points.shape[0],))[edges[:, 0]]
    if vertex_ids is not None:  # global pairs, lower index first
        edges = np.asarray(vertex_ids, dtype=np.int64)[edges]
        swap = edges[:, 0] > edges[:, 1]
        edges[swap], ends[swap] = edges[swap, ::-1], ends[swap, ::-1]
    if comm is not None and comm.size > 1:
        edges = np.concatenate(comm.allgather(edges)).reshape(-1, 2)
        ends = np.concatenate(comm.allgather(ends)).reshape(-1, 2, 3)
        size = np.concatenate(comm.allgather(size))
        edges, first = np.unique(edges, axis=0, return_index=True)  # once per edge
        ends, size = ends[first], size[first]
    if comm is None or comm.size == 1:  # (gathered: unique already)
        order = np.lexsort((edges[:, 1], edges[:, 0]))
        edges, ends, size = edges[order], ends[order], size[order]
    return edges[_long_chains(edges, ends, size)]
