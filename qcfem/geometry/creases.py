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
sharp line, is not a feature line).  On the 23 shared meshes this finds the CSG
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


def _long_chains(edges: np.ndarray, lengths: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """The vertices (increasing) of the connected sets of ``edges`` (vertex pairs, with
    their ``lengths`` and the ``sizes`` of their surfaces) of at least
    :data:`CREASE_EDGES` edges and :data:`CREASE_LENGTH` sizes, computed on the edges'
    own vertices only."""
    if edges.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    ids, local = np.unique(edges, return_inverse=True)
    local = local.reshape(-1, 2)
    graph = coo_matrix((np.ones(local.shape[0]), (local[:, 0], local[:, 1])), shape=(ids.size,) * 2)
    _, label = connected_components(graph, directed=False)
    of = label[local[:, 0]]
    count = np.bincount(of, minlength=label.max() + 1)
    length = np.bincount(of, weights=lengths, minlength=label.max() + 1)
    size = np.zeros(label.max() + 1)
    np.maximum.at(size, of, sizes)
    long = (count >= CREASE_EDGES) & (length >= CREASE_LENGTH * size)
    return ids[long[label]]


def crease_vertex_ids(
    points: np.ndarray,
    cells: np.ndarray,
    sizes: np.ndarray,
    angle_deg: float = CREASE_ANGLE,
    *,
    vertex_ids: np.ndarray | None = None,
    comm: MPI.Comm | None = None,
) -> np.ndarray:
    """The vertices of the mesh's creases (module docstring), increasing.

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
        Global indices (``vertex_ids`` numbering) of the crease vertices.
    """
    edges = sharp_edges(points, cells, angle_deg)
    lengths = np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1)
    size = np.broadcast_to(np.asarray(sizes, dtype=np.float64), (points.shape[0],))[edges[:, 0]]
    if vertex_ids is not None:
        edges = np.sort(np.asarray(vertex_ids, dtype=np.int64)[edges], axis=1)
    if comm is not None and comm.size > 1:
        edges = np.concatenate(comm.allgather(edges)).reshape(-1, 2)
        lengths = np.concatenate(comm.allgather(lengths))
        size = np.concatenate(comm.allgather(size))
        edges, first = np.unique(edges, axis=0, return_index=True)  # once per edge
        lengths, size = lengths[first], size[first]
    return _long_chains(edges, lengths, size)
