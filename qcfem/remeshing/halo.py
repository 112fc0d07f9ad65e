"""Each rank's part of a remesh under MPI: its vertices, the cells around them, ghosts.

The passes after each map (:mod:`qcfem.remeshing.passes`, :mod:`qcfem.remeshing.polish`,
:mod:`qcfem.remeshing.quads`) work on numpy arrays of one rank's part of the input,
never on the whole of it (issue 27):

* the rank *owns* the vertices dolfinx's geometry index map gives it, and holds
  every input cell around them (their stars) and its own cells; the other
  vertices of those cells are *ghosts*;
* a pass computes the rows of the owned vertices from their stars, which are
  complete, then :meth:`Halo.update` copies each ghost's row from its owner; the
  decisions (stop, accept) use reductions over the owned rows and cells;
* local vertices and cells are numbered in increasing input index, so the sums
  over a star run in the order one process uses: each owned row is that of one
  process, bit for bit (the exceptions are listed in :mod:`qcfem.remeshing.passes`).

The layout is built from the distributed dolfinx mesh alone: the owner of each
ghost node is in dolfinx's geometry index map, so only the cells along the parts'
borders travel, and no rank holds an array of the input's length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from qcfem.geometry import metrics
from qcfem.geometry.intersections import distributed_self_intersections, self_intersections
from qcfem.geometry.metrics import (
    distance_to_surface,
    folds,
    interior_angles,
    triangle_ids,
    triangulate,
)
from qcfem.geometry.parallel_search import DistributedSurface
from qcfem.geometry.projection import closest_points, vertex_triangles
from qcfem.mesh.validate import graph_components
from qcfem.parallel import exchange

if TYPE_CHECKING:  # pragma: no cover
    from qcfem.mesh.surface import SurfaceMesh

__all__ = [
    "Halo",
    "angle_statistics",
    "anywhere",
    "closest_on_input",
    "component_sizes",
    "count_owned",
    "crossing_pairs",
    "distances_to_image",
    "distribute",
    "extent",
    "fold_count",
    "largest_distance_to_image",
    "update",
]


@dataclass(eq=False)
class Halo:
    """One rank's vertices and cells, and how ghost rows follow their owners.

    Attributes:
        comm: The ranks of the remesh.
        vertices: ``(n_local,)`` input indices of the local vertices, increasing.
        owned: ``(n_local,)`` bool, the vertices this rank owns.
        cell_ids: ``(m_local,)`` input indices of the local cells, increasing.
        owned_cells: ``(m_local,)`` bool, the cells this rank owns (counted here).
        num_vertices: Number of the input's vertices (all ranks).
        num_cells: Number of the input's cells.
        triangle_ids: Global indices of the local cells' triangles
            (:func:`qcfem.geometry.metrics.triangulate`; a quadrilateral's second
            triangle: its cell index plus ``num_cells``).
        surface: The input surface, searched over every rank's part (set by
            :meth:`qcfem.remeshing.passes.RemeshInput.distribute`).
    """

    comm: MPI.Comm
    vertices: np.ndarray
    owned: np.ndarray
    cell_ids: np.ndarray
    owned_cells: np.ndarray
    num_vertices: int
    num_cells: int
    _send: np.ndarray
    _send_counts: np.ndarray
    _recv: np.ndarray
    _recv_counts: np.ndarray
    triangle_ids: np.ndarray | None = None
    surface: DistributedSurface | None = None

    def update(self, values: np.ndarray) -> np.ndarray:
        """``values`` (one row per local vertex) with every ghost row set to its owner's,
        in place (collective)."""
        data = np.ascontiguousarray(values[self._send])
        out = np.empty((self._recv.size, *values.shape[1:]), dtype=values.dtype)
        width = int(np.prod(values.shape[1:], dtype=np.int64))
        send, recv = (
            (data.view(np.uint8), out.view(np.uint8)) if data.dtype == bool else (data, out)
        )
        self.comm.Alltoallv(
            [send, (self._send_counts * width).tolist()],
            [recv, (self._recv_counts * width).tolist()],
        )
        values[self._recv] = out
        return values

    def local(self, index: np.ndarray) -> np.ndarray:
        """Local indices of the input vertices ``index`` (which must be local)."""
        return np.searchsorted(self.vertices, index)

    def any(self, flag: bool | np.bool_) -> bool:
        """Whether ``flag`` holds on some rank (collective)."""
        return bool(self.comm.allreduce(bool(flag), op=MPI.LOR))

    def sum(self, value: int) -> int:
        """``value`` summed over the ranks (collective)."""
        return int(self.comm.allreduce(int(value), op=MPI.SUM))

    def min(self, value: float) -> float:
        """The smallest of the ranks' ``value`` (collective)."""
        return float(self.comm.allreduce(float(value), op=MPI.MIN))

    def max(self, value: float) -> float:
        """The largest of the ranks' ``value`` (collective)."""
        return float(self.comm.allreduce(float(value), op=MPI.MAX))


def _cyclic_owned_nodes(surface: SurfaceMesh) -> np.ndarray:
    """The geometry nodes of the owned cells (local node indices), listed cyclically in
    the mesh's (consistent) orientation."""
    geometry = surface.mesh.geometry
    dofmap = geometry.dofmaps[0][: surface.num_owned_cells]
    return dofmap[:, [0, 1, 3, 2]] if dofmap.shape[1] == 4 else dofmap


def distribute(surface: SurfaceMesh) -> tuple[Halo, np.ndarray, np.ndarray]:
    """This rank's part of ``surface``'s input, for the passes (collective).

    Each rank owns the vertices of its owned geometry nodes and holds its owned
    cells and the stars of its vertices: a cell goes to every other rank that
    owns one of its corners (a ghost node here, whose owner dolfinx's geometry
    index map gives), with its corners' positions and owners.  Only the cells
    along the parts' borders travel, and no rank holds anything of the input's
    length.

    Returns:
        The :class:`Halo`, the ``(n_local, 3)`` input positions of the local vertices
        and the ``(m_local, k)`` local cells (local vertex indices, consistently
        oriented, quadrilaterals cyclic).
    """
    comm = surface.comm
    geometry = surface.mesh.geometry
    imap = geometry.index_map()
    nodes = imap.size_local
    node_owner = np.concatenate([np.full(nodes, comm.rank), imap.owners]).astype(np.int64)
    node_points = np.asarray(geometry.x, dtype=np.float64)
    node_vertex = np.asarray(surface.node_input_index, dtype=np.int64)
    own_vertices = node_vertex[:nodes]
    cyclic = _cyclic_owned_nodes(surface)
    own_cells = node_vertex[cyclic]
    own_ids = np.asarray(surface.cell_input_index[: cyclic.shape[0]], dtype=np.int64)
    # each owned cell to every other rank owning one of its corners, once
    k = cyclic.shape[1]
    dest = node_owner[cyclic].ravel()
    cell = np.repeat(np.arange(cyclic.shape[0]), k)
    away = dest != comm.rank
    pairs = np.unique(np.stack([dest[away], cell[away]], axis=1), axis=0)
    dest, cell = pairs[:, 0], pairs[:, 1]
    corners = cyclic[cell]
    _, (star_ids, star_cells, star_points, star_owner) = exchange(
        comm, dest, own_ids[cell], own_cells[cell], node_points[corners], node_owner[corners]
    )
    cell_ids, pick = np.unique(np.concatenate([own_ids, star_ids]), return_index=True)
    cells = np.concatenate([own_cells, star_cells])[pick]  # increasing input index
    vertices = np.unique(np.concatenate([cells.ravel(), own_vertices]))
    # every local vertex is a node here or a corner of a received cell
    known, first = np.unique(np.concatenate([node_vertex, star_cells.ravel()]), return_index=True)
    row = first[np.searchsorted(known, vertices)]
    owners = np.concatenate([node_owner, star_owner.ravel()])[row]
    points = np.concatenate([node_points, star_points.reshape(-1, 3)])[row]
    owned = owners == comm.rank
    ghosts, ghost_owner = vertices[~owned], owners[~owned]
    # the update plan: each ghost asks its owner, which sends its row from then on
    requester, (wanted,) = exchange(comm, ghost_owner, ghosts)
    num_cells = surface.num_input_cells
    halo = Halo(
        comm=comm,
        vertices=vertices,
        owned=owned,
        cell_ids=cell_ids,
        owned_cells=np.isin(cell_ids, own_ids, assume_unique=True),
        num_vertices=surface.num_input_vertices,
        num_cells=num_cells,
        _send=np.searchsorted(vertices, wanted),
        _send_counts=np.bincount(requester, minlength=comm.size).astype(np.int64),
        _recv=np.flatnonzero(~owned)[np.argsort(ghost_owner, kind="stable")],
        _recv_counts=np.bincount(ghost_owner, minlength=comm.size).astype(np.int64),
        triangle_ids=triangle_ids(cell_ids, num_cells, cells.shape[1] == 4),
    )
    return halo, points, np.searchsorted(vertices, cells)


# -- the passes' operations, in one process (``halo`` None) or on the ranks' parts ------
def update(halo: Halo | None, values: np.ndarray) -> np.ndarray:
    """:meth:`Halo.update` (``values`` itself without a halo)."""
    return values if halo is None else halo.update(values)


def anywhere(halo: Halo | None, flag: bool | np.bool_) -> bool:
    """Whether ``flag`` holds on some rank (``flag`` without a halo; collective)."""
    return bool(flag) if halo is None else halo.any(flag)


def count_owned(halo: Halo | None, mask: np.ndarray) -> int:
    """The number of vertices of ``mask`` (owned ones, over every rank, with a halo)."""
    return int(mask.sum()) if halo is None else halo.sum(int((mask & halo.owned).sum()))


def closest_on_input(
    halo: Halo | None,
    points: np.ndarray,
    source: np.ndarray,
    triangles: np.ndarray,
    tree: cKDTree | None,
    *,
    start: np.ndarray | None = None,
    within: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points on the input surface, distances and local triangles (-1: another
    rank's) of this rank's ``points`` (:func:`qcfem.geometry.projection.closest_points`;
    with a halo, on the whole surface, collective)."""
    if halo is None:
        found = closest_points(
            points,
            source,
            triangles,
            tree=tree,
            start=start,
            within=within,
            return_triangles=True,
        )
        return found[0], found[1], found[2]
    assert halo.surface is not None  # set with the passes' input
    q, d, t = halo.surface.closest_points(points, start=start, within=within)
    return q, d, t


def _image_surface(halo: Halo, image: np.ndarray, cells: np.ndarray) -> DistributedSurface:
    """The surface of ``image`` over every rank's part (collective)."""
    assert halo.triangle_ids is not None
    return DistributedSurface(halo.comm, image, triangulate(cells), halo.triangle_ids)


def distances_to_image(
    halo: Halo | None,
    source: np.ndarray,
    image: np.ndarray,
    cells: np.ndarray,
    within: float | np.ndarray | None,
) -> np.ndarray:
    """Distance of each input vertex to the surface of ``image``, exact above ``within``
    (:func:`qcfem.geometry.metrics.distance_to_surface` with ``near`` each vertex itself;
    with a halo: collective, every local row).  A vertex of no cell is no part of the
    input surface: its distance is 0 (it stays where it is).  ``within`` per vertex
    (a limit per component): exact above its smallest positive entry."""
    n = source.shape[0]
    within = _smallest(within)
    if halo is None:
        used = np.flatnonzero(np.bincount(cells.ravel(), minlength=n))
        out = np.zeros(n)
        out[used] = distance_to_surface(source[used], image, cells, near=used, within=within)
        return out
    surface = _image_surface(halo, image, cells)
    owned = np.flatnonzero(halo.owned)
    start = vertex_triangles(surface.triangles, n)[owned]
    out = np.zeros(n)
    out[owned] = surface.closest_points(source[owned], start=start, within=within)[1]
    return halo.update(out)


def _smallest(limit: float | np.ndarray | None) -> float | None:
    """The smallest positive entry of a per-vertex ``limit`` (a scalar itself; ``None``
    without one: every distance exact)."""
    if limit is None:
        return None
    if np.ndim(limit) == 0:
        return float(limit)
    values = np.asarray(limit)
    values = values[values > 0]
    return float(values.min()) if values.size else None


def largest_distance_to_image(
    halo: Halo,
    points: np.ndarray,
    surf_points: np.ndarray,
    cells: np.ndarray,
    surface: DistributedSurface | None = None,
) -> float:
    """The largest distance of the owned ``points`` (one per local vertex) to the surface
    of ``surf_points`` (collective; each point starts from its own vertex's triangle);
    ``surface``: that surface's search, if there is one already."""
    surface = _image_surface(halo, surf_points, cells) if surface is None else surface
    owned = np.flatnonzero(halo.owned)
    start = vertex_triangles(surface.triangles, surf_points.shape[0])[owned]
    return surface.largest_distance(points[owned], start=start)


def angle_statistics(halo: Halo | None, points: np.ndarray, cells: np.ndarray) -> dict[str, float]:
    """:func:`qcfem.geometry.metrics.angle_statistics` (with a halo: of every rank's
    owned cells, collective; the spread up to round-off, the rest exact)."""
    if halo is None:
        return metrics.angle_statistics(points, cells)
    comm = halo.comm
    angles = np.degrees(interior_angles(points, cells[halo.owned_cells]))
    smallest = angles.min(axis=1, initial=np.inf)
    count = comm.allreduce(angles.size, op=MPI.SUM)
    total = comm.allreduce(float(angles.sum()), op=MPI.SUM)
    mean = total / count
    square = comm.allreduce(float(((angles - mean) ** 2).sum()), op=MPI.SUM)
    sums = np.array(
        [
            np.count_nonzero(angles < metrics.BAD_ANGLE_DEG),
            np.count_nonzero(smallest < metrics.SLIVER_ANGLE_DEG),
            np.count_nonzero(smallest < metrics.BAD_ANGLE_DEG),
        ],
        dtype=np.int64,
    )
    comm.Allreduce(MPI.IN_PLACE, sums, op=MPI.SUM)
    return {
        "min_angle_deg": halo.min(float(smallest.min(initial=np.inf))),
        "max_angle_deg": halo.max(float(angles.max(initial=-np.inf))),
        "angle_std_deg": float(np.sqrt(square / count)),
        "share_below_30_deg": float(np.float64(sums[0]) / np.float64(count)),
        "cells_below_10_deg": int(sums[1]),
        "cells_below_30_deg": int(sums[2]),
    }


def crossing_pairs(
    halo: Halo | None, points: np.ndarray, cells: np.ndarray, among: np.ndarray | None = None
) -> np.ndarray:
    """The pairs of cells that cross (:func:`qcfem.geometry.intersections.self_intersections`;
    with a halo, the pairs of input cell indices with a local cell,
    :func:`~qcfem.geometry.intersections.distributed_self_intersections`, collective);
    ``among``: only pairs with one of these cells."""
    if halo is None:
        return self_intersections(points, cells, among=among)
    return distributed_self_intersections(
        halo.comm, points, cells, halo.cell_ids, halo.owned_cells, among=among
    )


def fold_count(halo: Halo | None, source: np.ndarray, image: np.ndarray, cells: np.ndarray) -> int:
    """The number of folded cells (:func:`qcfem.geometry.metrics.folds`; with a halo, of
    every rank's owned cells, collective)."""
    if halo is None:
        return int(folds(source, image, cells).size)
    return halo.sum(int(folds(source, image, cells[halo.owned_cells]).size))


def extent(halo: Halo | None, points: np.ndarray) -> float:
    """:func:`qcfem.geometry.metrics.extent` of the used ``points`` (with a halo: of every
    rank's owned rows, collective; the centroid up to round-off)."""
    if halo is None:
        return metrics.extent(points)
    comm = halo.comm
    mine = points[halo.owned]
    count = comm.allreduce(mine.shape[0], op=MPI.SUM)
    centroid = np.array(comm.allreduce(mine.sum(axis=0), op=MPI.SUM)) / count
    far = np.linalg.norm(mine - centroid, axis=1).max(initial=0.0)
    return 2.0 * halo.max(float(far))


def component_sizes(
    halo: Halo | None, points: np.ndarray, cells: np.ndarray, used: np.ndarray
) -> tuple[np.ndarray, int]:
    """Per vertex, the size (:func:`extent`) of its connected component of the input
    (collective with a halo; 0 for a vertex of no cell), and the number of components.

    The deviation limit of a remesh is relative to it: a part of an assembly is
    kept near itself whatever its distance to the others (with the size of the
    whole, a small component far from a large one could move by many times its
    own 0.5%).  One component: :func:`extent` of the used points, as before.
    """
    n = points.shape[0]
    labels = _component_labels(halo, cells, n)
    mine = used if halo is None else used & halo.owned
    comm = MPI.COMM_SELF if halo is None else halo.comm
    ids = np.unique(labels[mine])
    everyone = np.unique(np.concatenate(comm.allgather(ids)))
    out = np.zeros(n)
    if everyone.size <= 1:  # one component: the input's size
        out[used] = extent(halo, points[used] if halo is None else points)
        return out, int(everyone.size)
    k = everyone.size
    index = np.searchsorted(everyone, labels)
    index[~used] = 0
    sums, counts = np.zeros((k, 3)), np.zeros(k)
    np.add.at(sums, index[mine], points[mine])
    np.add.at(counts, index[mine], 1.0)
    comm.Allreduce(MPI.IN_PLACE, sums, op=MPI.SUM)
    comm.Allreduce(MPI.IN_PLACE, counts, op=MPI.SUM)
    centroids = sums / np.maximum(counts, 1.0)[:, None]
    far = np.zeros(k)
    np.maximum.at(far, index[mine], np.linalg.norm(points[mine] - centroids[index[mine]], axis=1))
    comm.Allreduce(MPI.IN_PLACE, far, op=MPI.MAX)
    out[used] = 2.0 * far[index[used]]
    return out, k


def _component_labels(halo: Halo | None, cells: np.ndarray, n: int) -> np.ndarray:
    """Per local vertex, a label of its connected component, the same on every rank
    (collective with a halo): each rank labels its part's components, then the
    smallest label of each spreads through the ghosts until none changes (as many
    rounds as parts a component crosses in a row)."""
    count, local = graph_components(cells.ravel(), np.roll(cells, -1, axis=1).ravel(), n)
    if halo is None:
        return local.astype(np.int64)
    offset = int(sum(halo.comm.allgather(int(count))[: halo.comm.rank]))
    labels = (local + offset).astype(np.int64)
    while True:
        seen = halo.update(labels.copy())
        smallest = np.full(count, np.iinfo(np.int64).max)
        np.minimum.at(smallest, local, seen)
        new = smallest[local]
        if not halo.any(bool((new != labels).any())):
            return labels
        labels = new
