"""FEniCSx in and out: a distributed dolfinx mesh in, dolfinx Functions out.

For a user who already has a :class:`dolfinx.mesh.Mesh` (e.g. from
:func:`dolfinx.io.gmsh.model_to_mesh`) and wants to go on solving PDEs on
the mapped surface::

    from qcfem import fenicsx
    result = fenicsx.teichmuller_map_functions(mesh, boundary=lambda x: target(x))
    result.map      # P1 vector Function: the mapped positions
    result.mu_abs   # DG0 Function |mu|, result.K the dilatation

Everything stays distributed: the mesh is used as it is (no copy on rank 0,
no gathering), boundary data are a dolfinx Function or a callable of the
coordinates, and the results are Functions on the same mesh.

Requirements on the mesh: triangles or quadrilaterals, geometric dimension
3, affine (P1) or bilinear (Q1) geometry, consistently oriented. The phase
smoothing of the QC Iteration needs both cells of every edge of an owned
cell on the same rank, i.e. a mesh **ghosted across shared edges**. A mesh
without those ghosts (dolfinx's default, ``GhostMode.none``) is copied,
distributed, into a ghosted mesh for the solve, and the results are sent
back to the ranks and the numbering of your mesh (no rank holds more than
its part; the ``problem`` of the result lives on the copy). To avoid the
copy, create the mesh ghosted::

    partitioner = dolfinx.mesh.create_cell_partitioner(dolfinx.mesh.GhostMode.shared_facet)
    mesh = dolfinx.io.gmsh.model_to_mesh(gmsh.model, comm, 0, gdim=3,
                                         partitioner=partitioner).mesh

Frame of ``mu``: the DG0 2-vector ``(mu1, mu2)`` of a cell is the complex
number ``mu1 + i mu2`` relative to the edge from the cell's first to its
second vertex in dolfinx's vertex order of the cell (``mesh.geometry.dofmap``;
qcfem does not reorder them), measured in the reference structure (for the
native structure: in the cell's own plane, oriented by the normal
``(x1 - x0) x (x2 - x0)``).  ``mu_abs``, ``K`` and ``stretch`` do not depend
on that frame.  See the conventions page of the documentation.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import dolfinx.fem
import dolfinx.la
import dolfinx.mesh
import numpy as np
from mpi4py import MPI

from qcfem.errors import InputError, format_indices
from qcfem.iteration.history import check_history_path
from qcfem.iteration.qc import IterationRecord, IterationResult, run_iteration
from qcfem.lsqc.beltrami import BeltramiEvaluator, as_complex, cell_values, set_cell_values
from qcfem.lsqc.boundary import BoundaryData
from qcfem.lsqc.problem import LSQCProblem
from qcfem.lsqc.structure import ReferenceStructure
from qcfem.mesh.surface import (
    SurfaceMesh,
    cell_partitioner,
    coordinate_element,
    global_indices,
)
from qcfem.mesh.validate import (
    DEGENERATE_RATIO,
    LENGTH_RANGE,
    degenerate_cells,
    graph_components,
    out_of_range_cells,
)
from qcfem.options import IterationOptions, SolverOptions, with_overrides
from qcfem.post.output import dilatation, stretch_vectors
from qcfem.post.report import map_report
from qcfem.reports import MapReport

__all__ = [
    "FunctionBoundary",
    "MapFunctions",
    "boundary_edges",
    "ghosted_copy",
    "is_ghosted",
    "lsqc_map_functions",
    "surface_from_mesh",
    "teichmuller_map_functions",
]

#: Boundary data: positions as a dolfinx Function or ``x -> (3, N)`` values.
Boundary = dolfinx.fem.Function | Callable[[np.ndarray], np.ndarray]
#: Prescribed vertices: ``x -> (N,)`` bool (all three coordinates) or ``(3, N)`` bool.
Marker = Callable[[np.ndarray], np.ndarray]

_GHOST_ADVICE = (
    "create the mesh with partitioner=dolfinx.mesh.create_cell_partitioner("
    "dolfinx.mesh.GhostMode.shared_facet) (e.g. in dolfinx.io.gmsh.model_to_mesh)"
)


def _global_edge_counts(mesh: dolfinx.mesh.Mesh, cell_edges: np.ndarray) -> np.ndarray:
    """Number of cells of the whole mesh at each local edge (owned and ghost edges).

    Each rank counts its owned cells only; the counts are summed at the edge's
    owner and sent back to the ranks that have it as a ghost.
    """
    imap = mesh.topology.index_map(1)
    num_owned = mesh.topology.index_map(2).size_local
    counts = dolfinx.la.vector(imap, dtype=np.float64)
    counts.array[:] = np.bincount(
        cell_edges[:num_owned].ravel(), minlength=counts.array.size
    ).astype(np.float64)
    counts.scatter_reverse(dolfinx.la.InsertMode.add)
    counts.scatter_forward()
    return np.rint(counts.array).astype(np.int64)


#: Per cell type: its name in qcfem, corners, and the start and end corner of
#: each local edge (dolfinx's numbering) when the cell is traversed
#: counter-clockwise: a triangle's edge ``i`` is opposite vertex ``i``; a
#: quadrilateral (tensor order ``a, b, d, c``) has edges ``(0, 1), (0, 2),
#: (1, 3), (2, 3)``, traversed ``0 -> 1 -> 3 -> 2 -> 0``.
_CELLS = {
    dolfinx.mesh.CellType.triangle: ("triangle", 3, [1, 2, 0], [2, 0, 1]),
    dolfinx.mesh.CellType.quadrilateral: ("quadrilateral", 4, [0, 2, 1, 3], [1, 0, 3, 2]),
}


def _corners(mesh: dolfinx.mesh.Mesh) -> int:
    """Vertices per cell: 3 or 4."""
    return _CELLS[mesh.topology.cell_type][1]


def _check_cells(mesh: dolfinx.mesh.Mesh, name: str) -> None:
    """InputError unless the mesh has P1 triangles or Q1 quadrilaterals in R^3 (every rank)."""
    topology = mesh.topology
    if topology.dim != 2 or mesh.geometry.dim != 3:
        raise InputError(
            f"{name}: a surface mesh has topological dimension 2 and geometric dimension 3, "
            f"got {topology.dim} and {mesh.geometry.dim}"
        )
    if topology.cell_type not in _CELLS:
        raise InputError(
            f"{name}: qcfem solves on triangle or quadrilateral meshes, got "
            f"{topology.cell_type.name}"
        )
    if mesh.geometry.cmaps[0].degree != 1:
        raise InputError(
            f"{name}: the geometry must be of degree 1 (P1 or Q1), got degree "
            f"{mesh.geometry.cmaps[0].degree}"
        )


def is_ghosted(mesh: dolfinx.mesh.Mesh) -> bool:
    """Whether every edge of every owned cell has all its cells on the rank (collective).

    :func:`ghosted_copy` makes one that is.
    """
    topology = mesh.topology
    topology.create_connectivity(2, 1)
    k = _corners(mesh)
    cell_edges = np.asarray(topology.connectivity(2, 1).array, dtype=np.int64).reshape(-1, k)
    num_edges = topology.index_map(1).size_local + topology.index_map(1).num_ghosts
    local_count = np.bincount(cell_edges.ravel(), minlength=num_edges)
    owned = np.unique(cell_edges[: topology.index_map(2).size_local])
    missing = np.count_nonzero(local_count[owned] < _global_edge_counts(mesh, cell_edges)[owned])
    return mesh.comm.allreduce(int(missing), op=MPI.SUM) == 0


def ghosted_copy(mesh: dolfinx.mesh.Mesh) -> dolfinx.mesh.Mesh:
    """A copy of a surface mesh, distributed with ghosts across shared edges (collective).

    Each rank hands dolfinx its owned cells and nodes, numbered as in ``mesh``
    (so the copy's ``topology.original_cell_index`` and
    ``geometry.input_global_indices`` are global indices of ``mesh``); the
    cells keep their vertex order.
    """
    gmap, cmap = mesh.geometry.index_map(), mesh.topology.index_map(2)
    dofmap = mesh.geometry.dofmaps[0][: cmap.size_local]
    cells = np.asarray(gmap.local_to_global(dofmap.ravel().astype(np.int32)), dtype=np.int64)
    x = np.ascontiguousarray(mesh.geometry.x[: gmap.size_local], dtype=np.float64)
    partitioner = cell_partitioner()
    name, k = _CELLS[mesh.topology.cell_type][:2]
    return dolfinx.mesh.create_mesh(
        mesh.comm, cells.reshape(-1, k), coordinate_element(name), x, partitioner
    )


def _node_of_dof(V: dolfinx.fem.FunctionSpace) -> np.ndarray:
    """Local geometry node of each local (block) dof of a P1 space."""
    mesh = V.mesh
    out = np.empty(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts, np.int64)
    out[V.dofmap.list] = mesh.geometry.dofmaps[0]
    return out


class _Transfer:
    """Per-cell and per-vertex values between a user's mesh and its ghosted copy.

    Point-to-point (``alltoall`` of each rank's part): values go to the rank
    that owns the cell or node in the other mesh; nothing is gathered.
    """

    def __init__(self, user: dolfinx.mesh.Mesh, copy: dolfinx.mesh.Mesh) -> None:
        self.comm = user.comm
        self.user, self.copy = user, copy
        self.cell_ranges = np.array(self.comm.allgather(user.topology.index_map(2).local_range))
        self.node_ranges = np.array(self.comm.allgather(user.geometry.index_map().local_range))
        self.cells = np.asarray(copy.topology.original_cell_index, dtype=np.int64)
        self.nodes = np.asarray(copy.geometry.input_global_indices, dtype=np.int64)

    def _groups(self, ids: np.ndarray, ranges: np.ndarray) -> tuple[np.ndarray, list]:
        owner = np.searchsorted(ranges[:, 1], ids, side="right")
        order = np.argsort(owner, kind="stable")
        bounds = np.searchsorted(owner[order], np.arange(self.comm.size + 1))
        return order, [order[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]

    def _push(self, ids: np.ndarray, values: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """Rows for the owned items of the user's mesh, from ``values`` at global ``ids``."""
        _, groups = self._groups(ids, ranges)
        received = self.comm.alltoall([(ids[g], values[g]) for g in groups])
        lo, hi = ranges[self.comm.rank]
        out = np.zeros((hi - lo, *values.shape[1:]), dtype=values.dtype)
        for index, vals in received:
            out[index - lo] = vals
        return out

    def _pull(self, ids: np.ndarray, owned: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """Rows for global ``ids`` of the user's mesh, from their owners' ``owned`` rows."""
        order, groups = self._groups(ids, ranges)
        requests = self.comm.alltoall([ids[g] for g in groups])
        lo = ranges[self.comm.rank, 0]
        replies = self.comm.alltoall([owned[r - lo] for r in requests])
        out = np.zeros((ids.size, *owned.shape[1:]), dtype=owned.dtype)
        for g, vals in zip(groups, replies, strict=True):
            out[g] = vals
        return out

    def cells_to_user(self, values: np.ndarray) -> np.ndarray:
        """Per-cell rows of the copy's local cells -> rows of the user's owned cells."""
        n = self.copy.topology.index_map(2).size_local
        return self._push(self.cells[:n], values[:n], self.cell_ranges)

    def cells_from_user(self, owned: np.ndarray) -> np.ndarray:
        """Rows of the user's owned cells -> rows of the copy's local cells."""
        return self._pull(self.cells, owned, self.cell_ranges)

    def dofs_to_user(
        self, values: np.ndarray, V: dolfinx.fem.FunctionSpace, U: dolfinx.fem.FunctionSpace
    ) -> np.ndarray:
        """Per-dof rows of a P1 space ``V`` of the copy -> rows of the user's P1 space ``U``."""
        n = V.dofmap.index_map.size_local
        owned = self._push(self.nodes[_node_of_dof(V)[:n]], values[:n], self.node_ranges)
        gmap = self.user.geometry.index_map()
        wanted = np.asarray(gmap.local_to_global(_node_of_dof(U).astype(np.int32)), np.int64)
        return self._pull(wanted, owned, self.node_ranges)

    def dofs_from_user(
        self, values: np.ndarray, U: dolfinx.fem.FunctionSpace, V: dolfinx.fem.FunctionSpace
    ) -> np.ndarray:
        """Per-dof rows of the user's P1 space ``U`` -> rows of the copy's P1 space ``V``."""
        nodes = _node_of_dof(U)
        size = self.user.geometry.index_map().size_local
        owned = np.zeros((size, *values.shape[1:]), dtype=values.dtype)
        mine = nodes < size
        owned[nodes[mine]] = values[mine]
        return self._pull(self.nodes[_node_of_dof(V)], owned, self.node_ranges)


def _cells_of_edges(mesh: dolfinx.mesh.Mesh, edges: np.ndarray) -> np.ndarray:
    """The local cells at the local ``edges``."""
    e2c = mesh.topology.connectivity(1, 2)
    offsets, links = np.asarray(e2c.offsets), np.asarray(e2c.array)
    edges = np.asarray(edges, dtype=np.int64)
    counts = offsets[edges + 1] - offsets[edges]
    starts = np.repeat(offsets[edges], counts)
    within = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.unique(links[starts + within])


def _check_surface(mesh: dolfinx.mesh.Mesh, name: str, file_numbering: bool = False) -> np.ndarray:
    """The checks of :func:`surface_from_mesh` (collective); the number of cells of the
    whole mesh at each local edge (:func:`_global_edge_counts`).

    A failed check is an InputError on every rank naming the first cells at fault,
    numbered as the file (``file_numbering``) or by dolfinx's global indices.
    """
    _check_cells(mesh, name)
    comm = mesh.comm
    topology = mesh.topology
    topology.create_connectivity(2, 1)
    topology.create_connectivity(1, 2)
    topology.create_connectivity(2, 0)
    cells_imap = topology.index_map(2)
    num_owned = cells_imap.size_local
    cell_name, k, first, last = _CELLS[topology.cell_type]
    cell_edges = np.asarray(topology.connectivity(2, 1).array, dtype=np.int64).reshape(-1, k)
    num_edges = topology.index_map(1).size_local + topology.index_map(1).num_ghosts
    local_count = np.bincount(cell_edges.ravel(), minlength=num_edges)
    global_count = _global_edge_counts(mesh, cell_edges)
    owned_edges = np.unique(cell_edges[:num_owned])

    if file_numbering:
        numbers = np.asarray(topology.original_cell_index, dtype=np.int64)
    else:
        numbers = global_indices(cells_imap)

    def fail_everywhere(bad_cells: np.ndarray, message: str) -> None:
        found = comm.allgather(np.sort(numbers[bad_cells])[:10].tolist())
        every = sorted(set(i for part in found for i in part))
        if every:
            raise InputError(f"{name}: {message} (cells {format_indices(every)})")

    fail_everywhere(
        _cells_of_edges(mesh, owned_edges[global_count[owned_edges] > 2]),
        "non-manifold edges (more than two cells at an edge)",
    )
    fail_everywhere(
        _cells_of_edges(mesh, owned_edges[local_count[owned_edges] < global_count[owned_edges]]),
        f"the mesh is not ghosted across shared edges; {_GHOST_ADVICE} (the functions of "
        "this module make a ghosted copy themselves)",
    )
    # Orientation: the two cells at an interior edge traverse it in opposite directions.
    c2v = np.asarray(topology.connectivity(2, 0).array, dtype=np.int32).reshape(-1, k)
    vglobal = np.asarray(topology.index_map(0).local_to_global(c2v.ravel())).reshape(-1, k)
    start, stop = vglobal[:, first], vglobal[:, last]  # each local edge, traversal order
    sign = np.where(start < stop, 1, -1)
    total = np.bincount(cell_edges.ravel(), weights=sign.ravel(), minlength=num_edges)
    interior = owned_edges[global_count[owned_edges] == 2]
    fail_everywhere(
        _cells_of_edges(mesh, interior[total[interior] != 0]),
        "cells are not consistently oriented (two cells traverse a shared edge in the same "
        "direction); reorient them, e.g. with gmsh.model.mesh.reverse on the offending surfaces",
    )
    x = mesh.geometry.x[mesh.geometry.dofmaps[0]][:num_owned]
    corners = x if k == 3 else x[:, [0, 1, 3, 2]]  # cyclic from the tensor order
    low, high = LENGTH_RANGE
    fail_everywhere(
        out_of_range_cells(corners),
        f"cells of a size outside {low:g} to {high:g}, whose squared areas underflow or "
        "overflow double precision; scale the mesh",
    )
    fail_everywhere(
        degenerate_cells(corners),
        f"zero-area or needle-thin (degenerate) cells, area / longest edge^2 < "
        f"{DEGENERATE_RATIO:g}, too thin for the surface finite elements",
    )
    return global_count


def _topology(mesh: dolfinx.mesh.Mesh, edge_counts: np.ndarray) -> dict[str, int | None]:
    """Components, Euler characteristic, boundary loops and genus of a distributed
    surface mesh (collective), as :func:`qcfem.mesh.validate.validate_surface` gives
    them for arrays: the QC Iteration's smoothing has its edge stage on a surface
    that is not a disk (before, a dolfinx mesh's summary had none of these, and a
    torus remeshed as a disk would).  ``edge_counts``: the cells of the whole mesh at
    each local edge (:func:`_check_surface`'s).

    Components: each rank's own (cells joined across local edges), joined across the
    ranks by the ghost cells, whose pairs of labels go to every rank (the partition
    interfaces, not the mesh).  Boundary loops: the boundary edges, by global vertex
    index, on every rank (the boundary, not the mesh).
    """
    comm, topology = mesh.comm, mesh.topology
    cells_imap = topology.index_map(2)
    num_local = cells_imap.size_local + cells_imap.num_ghosts
    topology.create_connectivity(1, 2)
    f2c = topology.connectivity(1, 2)
    links = np.diff(f2c.offsets)
    inner = np.flatnonzero(links == 2)
    pairs = f2c.array[f2c.offsets[inner][:, None] + np.arange(2)].astype(np.int64)
    _, labels = graph_components(pairs[:, 0], pairs[:, 1], num_local)
    ids = global_indices(cells_imap)
    first = np.full(int(labels.max(initial=-1)) + 1, np.iinfo(np.int64).max)
    np.minimum.at(first, labels, ids)  # a local component's name: its lowest cell id
    here = first[labels]
    name = dolfinx.la.vector(cells_imap, dtype=np.float64)
    name.array[:] = here.astype(np.float64)  # exact below 2^53 cells
    name.scatter_forward()  # each ghost gets its owner's name
    owner_name = np.rint(name.array).astype(np.int64)
    ghost = np.arange(cells_imap.size_local, num_local)
    joins = np.concatenate(comm.allgather(np.stack([here[ghost], owner_name[ghost]], axis=1)))
    names = np.unique(np.concatenate(comm.allgather(np.unique(first))))
    index = np.searchsorted(names, joins)
    components = graph_components(index[:, 0], index[:, 1], names.size)[0]
    chi = (
        topology.index_map(0).size_global
        - topology.index_map(1).size_global
        + cells_imap.size_global
    )
    boundary = np.flatnonzero(edge_counts == 1)
    topology.create_connectivity(1, 0)
    e2v = topology.connectivity(1, 0)
    vertex_ids = global_indices(topology.index_map(0))
    mine = boundary[boundary < topology.index_map(1).size_local]  # each edge once
    ends = vertex_ids[e2v.array[e2v.offsets[mine][:, None] + np.arange(2)]]
    every = np.concatenate(comm.allgather(ends.reshape(-1, 2)))
    loops = 0
    if every.size:
        used, local = np.unique(every, return_inverse=True)
        local = local.reshape(-1, 2)
        loops = graph_components(local[:, 0], local[:, 1], used.size)[0]
    genus = (2 - chi - loops) // 2 if components == 1 else None
    return {
        "components": int(components),
        "euler_characteristic": int(chi),
        "boundary_loops": int(loops),
        "genus": genus,
    }


def surface_from_mesh(
    mesh: dolfinx.mesh.Mesh, name: str = "mesh", numbering: tuple[int, int] | None = None
) -> SurfaceMesh:
    """Check a distributed dolfinx mesh and wrap it as a :class:`SurfaceMesh` (collective).

    The surface has no rank-0 input copy.  Its "input" numbering is the one the
    mesh was made from (``mesh.geometry.input_global_indices`` and
    ``mesh.topology.original_cell_index``, when they number every node and cell
    once: a mesh made by ``dolfinx.mesh.create_mesh`` or read from a file), else
    dolfinx's global numbering of cells and geometry nodes (see
    :class:`SurfaceMesh`).  The first does not depend on the partition, so neither
    does a remesh's order of moves (before, on 1 and 2 ranks a dolfinx mesh of
    ``gpp-eight.open.off`` remeshed to 24.21 and 23.67 degrees; now both 24.26, as
    its arrays do).

    Args:
        mesh: Triangle or quadrilateral mesh, gdim 3, geometry of degree 1,
            consistently oriented, ghosted across shared edges (see the
            module docstring).
        name: A name for messages.
        numbering: ``(vertices, cells)`` of the file the mesh was read from: number
            them as the file (``mesh.geometry.input_global_indices`` and
            ``mesh.topology.original_cell_index``) instead of by dolfinx's global
            indices (:func:`qcfem.mesh.parallel_io.read_distributed`).

    Raises:
        InputError: On every rank, naming what is wrong (wrong cell type or
            dimension, no ghost cells across shared edges, non-manifold or
            inconsistently oriented edges, degenerate cells).
    """
    if numbering is None:
        numbering = _input_numbering(mesh)
    edge_counts = _check_surface(mesh, name, file_numbering=numbering is not None)
    topology = _topology(mesh, edge_counts)
    closed = topology["boundary_loops"] == 0
    cells_imap = mesh.topology.index_map(2)
    cell_name = _CELLS[mesh.topology.cell_type][0]
    vertices, cells = (mesh.geometry.index_map().size_global, cells_imap.size_global)
    if numbering is not None:
        vertices, cells = numbering
    return SurfaceMesh(
        mesh=mesh,
        num_input_vertices=int(vertices),
        num_input_cells=int(cells),
        cell_type=cell_name,
        is_closed=closed,
        name=name,
        summary={"closed": closed, **topology},
        file_numbering=numbering is not None,
    )


def _input_numbering(mesh: dolfinx.mesh.Mesh) -> tuple[int, int] | None:
    """``(nodes, cells)`` when the owned entries of ``mesh.geometry.input_global_indices``
    and ``mesh.topology.original_cell_index`` each number every node and cell once
    (collective), else ``None``."""
    nodes = mesh.geometry.index_map()
    cells = mesh.topology.index_map(2)
    node_index = np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)
    cell_index = np.asarray(mesh.topology.original_cell_index, dtype=np.int64)
    if node_index.size < nodes.size_local or cell_index.size < cells.size_local:
        return None
    comm = mesh.comm
    n, m = int(nodes.size_global), int(cells.size_global)
    if _numbers_once(comm, node_index[: nodes.size_local], n) and _numbers_once(
        comm, cell_index[: cells.size_local], m
    ):
        return n, m
    return None


def _numbers_once(comm: MPI.Comm, values: np.ndarray, n: int) -> bool:
    """Whether the ranks' ``values`` together are ``0 .. n - 1``, each once (collective;
    each value is checked on the rank of its block of ``n / size``, no rank gathers
    them all)."""
    inside = values.size == 0 or (int(values.min()) >= 0 and int(values.max()) < n)
    if not comm.allreduce(bool(inside), op=MPI.LAND):
        return False
    if comm.allreduce(int(values.size), op=MPI.SUM) != n:
        return False
    block = max(-(-n // comm.size), 1)
    dest = values // block
    order = np.argsort(dest, kind="stable")
    send_counts = np.bincount(dest, minlength=comm.size).astype(np.int64)
    recv_counts = np.empty(comm.size, dtype=np.int64)
    comm.Alltoall(send_counts, recv_counts)
    received = np.empty(int(recv_counts.sum()), dtype=np.int64)
    comm.Alltoallv(
        [np.ascontiguousarray(values[order]), send_counts.tolist()],
        [received, recv_counts.tolist()],
    )
    return bool(comm.allreduce(np.unique(received).size == received.size, op=MPI.LAND))


def boundary_edges(mesh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Local indices of the edges on the boundary of a surface mesh (owned and ghost;
    collective): the edges with one cell in the whole mesh."""
    topology = mesh.topology
    topology.create_connectivity(2, 1)
    cell_edges = np.asarray(topology.connectivity(2, 1).array, dtype=np.int64)
    counts = _global_edge_counts(mesh, cell_edges.reshape(-1, _corners(mesh)))
    return np.flatnonzero(counts == 1).astype(np.int32)


class FunctionBoundary(BoundaryData):
    """Boundary data of a distributed dolfinx mesh: Functions and callables, not arrays.

    Args:
        positions: Positions for the prescribed coordinates: a Function
            (interpolated into P1 vectors) or a callable ``x -> (3, N)``;
            default the source positions.
        fixed: Which coordinates are prescribed: ``x -> (N,)`` bool (all three
            coordinates of the marked vertices) or ``(3, N)``; default all
            coordinates of the vertices on the surface's boundary.
        also: ``x -> (N,)`` bool, vertices prescribed besides those of ``fixed`` (or
            of the boundary): a remesh's crease vertices (:mod:`qcfem.geometry.creases`).
    """

    def __init__(
        self,
        positions: Boundary | None = None,
        fixed: Marker | None = None,
        also: Marker | None = None,
    ) -> None:
        self.positions, self.marker, self.also = positions, fixed, also
        self._pin: np.ndarray | None = None
        self._edges: np.ndarray | None = None

    def prepare(self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace) -> int:
        """The number of prescribed coordinates of the owned dofs, summed over the ranks."""
        self._pin = None
        self._edges = boundary_edges(surface.mesh) if self.marker is None else None
        n = V.dofmap.index_map.size_local
        return int(surface.comm.allreduce(int(self._fixed(V)[:n].sum()), op=MPI.SUM))

    def pin(self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace) -> None:
        """Prescribe the vertex of rank 0's first dof."""
        comm = surface.comm
        first = None
        if comm.rank == 0 and V.dofmap.index_map.size_local:
            first = V.tabulate_dof_coordinates()[0]
        self._pin = comm.bcast(first, root=0)

    def _fixed(self, V: dolfinx.fem.FunctionSpace) -> np.ndarray:
        """``(num_local_dofs, 3)`` bool: the prescribed coordinates of the local dofs."""
        coords = V.tabulate_dof_coordinates()
        fixed = np.zeros((coords.shape[0], 3), dtype=bool)
        if self.marker is not None:
            marked = np.asarray(self.marker(coords.T), dtype=bool)
            if marked.shape == (coords.shape[0],):
                marked = np.repeat(marked[:, None], 3, axis=1)
            elif marked.shape == (3, coords.shape[0]):
                marked = marked.T
            else:
                raise InputError(
                    f"fixed(x) must return a bool array of shape (N,) or (3, N) for N = "
                    f"{coords.shape[0]} points, got {marked.shape}"
                )
            fixed |= marked
        else:
            assert self._edges is not None  # prepare() found them: there is no marker
            fixed[dolfinx.fem.locate_dofs_topological(V, 1, self._edges)] = True
        if self.also is not None:
            fixed[np.asarray(self.also(coords.T), dtype=bool)] = True
        if self._pin is not None:
            fixed[np.all(coords == self._pin, axis=1)] = True
        return fixed

    def local(
        self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace
    ) -> tuple[np.ndarray, np.ndarray]:
        """The marked coordinates and the interpolated positions of the local dofs."""
        local_fixed = self._fixed(V)
        source = V.tabulate_dof_coordinates()
        g = dolfinx.fem.Function(V)
        if self.positions is None:
            g.x.array[:] = source.ravel()
        else:
            g.interpolate(self.positions)
            g.x.scatter_forward()
        values = g.x.array.reshape(-1, 3)
        bad = local_fixed & ~np.isfinite(values)
        if surface.comm.allreduce(int(bad.sum()), op=MPI.SUM):
            raise InputError("the boundary positions of some prescribed vertices are not finite")
        return local_fixed, np.where(local_fixed, values, source)


@dataclass
class MapFunctions:
    """A computed map as dolfinx Functions on the source mesh.

    Attributes:
        map: P1 vector Function ``"map"``: the mapped positions.
        displacement: P1 vector Function ``"displacement"``: map minus source.
        mu: DG0 2-vector Function ``"mu"``: the Beltrami coefficient, frame of
            the module docstring.
        mu_abs: DG0 Function ``"mu_abs"``: ``|mu|``.
        K: DG0 Function ``"K"``: the dilatation ``(1 + |mu|) / |1 - |mu||``.
        stretch: DG0 3-vector Function ``"stretch"``: direction of maximal
            stretch scaled by the stretch factor
            (:func:`qcfem.post.output.stretch_vectors`).
        problem: The LSQC problem the map was solved with, its PETSc objects
            destroyed once the results were copied out (its Functions ``mu``,
            ``x`` and ``f`` and its surface remain; solving again raises
            ``RuntimeError``).
        report: The figures of the map, the same :class:`qcfem.reports.MapReport`
            as the numpy API's (``report.as_dict()``, ``report.summary(...)``),
            computed from the distributed data
            (:func:`qcfem.post.report.distributed_figures`); ``fold_cells``
            are global cell indices of ``mesh``.
        history: Per-iteration records (Teichmüller maps).
        stop_reason: Why the QC Iteration stopped (``None`` for LSQC maps).
    """

    map: dolfinx.fem.Function
    displacement: dolfinx.fem.Function
    mu: dolfinx.fem.Function
    mu_abs: dolfinx.fem.Function
    K: dolfinx.fem.Function
    stretch: dolfinx.fem.Function
    problem: LSQCProblem
    report: MapReport
    history: list[IterationRecord] = field(default_factory=list)
    stop_reason: str | None = None


def _prepare(mesh: dolfinx.mesh.Mesh | SurfaceMesh) -> tuple[SurfaceMesh, _Transfer | None]:
    """The surface to solve on: the mesh itself, or a ghosted copy and the way back."""
    if isinstance(mesh, SurfaceMesh):
        return mesh, None
    _check_cells(mesh, "mesh")
    if mesh.comm.size > 1 and not is_ghosted(mesh):
        copy = ghosted_copy(mesh)
        return surface_from_mesh(copy), _Transfer(mesh, copy)
    return surface_from_mesh(mesh), None


def _on_copy(u: dolfinx.fem.Function, transfer: _Transfer, element: tuple) -> dolfinx.fem.Function:
    """A Function of the user's mesh, interpolated into ``element`` and moved to the copy."""
    here = dolfinx.fem.Function(dolfinx.fem.functionspace(transfer.user, element))
    here.interpolate(u)
    there = dolfinx.fem.Function(dolfinx.fem.functionspace(transfer.copy, element))
    bs = here.function_space.dofmap.index_map_bs
    if element[0] == "DG":
        owned = cell_values(here)[: transfer.user.topology.index_map(2).size_local]
        set_cell_values(there, transfer.cells_from_user(owned))
    else:
        values = here.x.array.reshape(-1, bs)
        there.x.array[:] = transfer.dofs_from_user(
            values, here.function_space, there.function_space
        ).ravel()
    return there


def _problem(
    mesh: dolfinx.mesh.Mesh | SurfaceMesh,
    boundary: Boundary | None,
    fixed: Marker | None,
    structure: ReferenceStructure | None,
    constraint: str,
    solver: SolverOptions | None,
) -> tuple[LSQCProblem, _Transfer | None]:
    """The problem on the surface of ``mesh`` (or its ghosted copy), with the way back."""
    surface, transfer = _prepare(mesh)
    if transfer is not None and isinstance(boundary, dolfinx.fem.Function):
        boundary = _on_copy(boundary, transfer, ("Lagrange", 1, (3,)))
    problem = LSQCProblem(
        surface,
        structure,
        constraint=constraint,
        boundary=FunctionBoundary(boundary, fixed),
        solver=solver,
    )
    return problem, transfer


def _functions(
    problem: LSQCProblem,
    transfer: _Transfer | None,
    method: str,
    t0: float,
    iteration: IterationResult | None = None,
) -> MapFunctions:
    """The result Functions and report of a solved problem, on the user's mesh.

    ``method``, ``t0`` (the start, :func:`time.perf_counter`) and ``iteration``
    go to the report (:func:`qcfem.post.report.map_report`).
    """
    problem.system.release()  # the solves are done: free the factor first
    surface, f = problem.surface, problem.f
    mu = as_complex(cell_values(BeltramiEvaluator(f, problem.kinv, problem.W).compute()))
    cell_ids = None
    if transfer is not None:  # fold_cells in the numbering of the user's mesh
        cell_ids = transfer.cells[: surface.num_owned_cells]
    report = map_report(
        problem,
        None,
        None,
        method,
        time.perf_counter() - t0,
        iteration,
        local_mu=mu,
        cell_ids=cell_ids,
    )
    dofs = problem.V.dofmap.list
    source = surface.local_cell_points().reshape(-1, 3)
    mapped = f.x.array.reshape(-1, 3)[dofs].reshape(-1, 3)
    corners = np.arange(source.shape[0]).reshape(dofs.shape)
    if corners.shape[1] == 4:  # dolfinx's tensor order (a, b, d, c) -> cyclic (a, b, c, d)
        corners = corners[:, [0, 1, 3, 2]]
    stretch = stretch_vectors(source, mapped, corners)
    cells = {
        "mu": (np.c_[mu.real, mu.imag], (2,)),
        "mu_abs": (np.abs(mu)[:, None], ()),
        "K": (dilatation(mu)[:, None], ()),
        "stretch": (stretch, (3,)),
    }
    image = f.x.array.reshape(-1, 3)
    vertices = {"map": image, "displacement": image - problem.x.x.array.reshape(-1, 3)}
    mesh = surface.mesh if transfer is None else transfer.user
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (3,)))
    out = {}
    for name, values in vertices.items():
        out[name] = dolfinx.fem.Function(V, name=name)
        if transfer is not None:
            values = transfer.dofs_to_user(values, problem.V, V)
        out[name].x.array[:] = values.ravel()
    for name, (values, shape) in cells.items():
        out[name] = dolfinx.fem.Function(
            dolfinx.fem.functionspace(mesh, ("DG", 0, shape)), name=name
        )
        if transfer is None:
            set_cell_values(out[name], values)
            continue
        owned = transfer.cells_to_user(values)
        space = out[name].function_space
        bs = space.dofmap.index_map_bs
        out[name].x.array.reshape(-1, bs)[space.dofmap.list[: owned.shape[0], 0]] = owned
        out[name].x.scatter_forward()
    return MapFunctions(
        map=out["map"],
        displacement=out["displacement"],
        mu=out["mu"],
        mu_abs=out["mu_abs"],
        K=out["K"],
        stretch=out["stretch"],
        problem=problem,
        report=report,
        history=[] if iteration is None else iteration.history,
        stop_reason=None if iteration is None else iteration.reason,
    )


def _local_mu(
    mu: dolfinx.fem.Function, problem: LSQCProblem, transfer: _Transfer | None
) -> np.ndarray:
    """``mu`` (a Function on the user's mesh) as complex values per local cell of ``problem``."""
    if transfer is not None:
        values = _on_copy(mu, transfer, ("DG", 0, (2,)))
    else:
        values = dolfinx.fem.Function(problem.W)
        values.interpolate(mu)
    values.x.scatter_forward()
    return as_complex(cell_values(values))


def lsqc_map_functions(
    mesh: dolfinx.mesh.Mesh | SurfaceMesh,
    boundary: Boundary | None = None,
    *,
    mu: dolfinx.fem.Function | None = None,
    fixed: Marker | None = None,
    constraint: str = "none",
    structure: ReferenceStructure | None = None,
    solver: SolverOptions | None = None,
) -> MapFunctions:
    """The least-squares quasiconformal map of a distributed dolfinx mesh (Algorithm 1).

    Args:
        mesh: The source surface (see the module docstring), or a
            :class:`~qcfem.mesh.surface.SurfaceMesh` of it made by
            :func:`surface_from_mesh` (to check it once for many maps).
        boundary: Positions for the prescribed coordinates: a Function
            (interpolated into P1 vectors) or a callable ``x -> (3, N)``;
            default the source positions.
        mu: Beltrami coefficient, a Function interpolable into DG0 2-vectors
            (frame of the module docstring); default 0.
        fixed: Which coordinates are prescribed: ``x -> (N,)`` bool (all
            three coordinates of the marked vertices) or ``(3, N)``; default
            all coordinates of the boundary vertices.
        constraint, structure, solver: As :func:`qcfem.lsqc_map`.

    Returns:
        The map and its coefficient as Functions on ``mesh``, and its report.

    Raises:
        InputError: On every rank: a mesh qcfem cannot use, nothing
            prescribed on a surface without a constraint, ``|mu| >= 1``.
    """
    t0 = time.perf_counter()
    problem, transfer = _problem(mesh, boundary, fixed, structure, constraint, solver)
    with problem:  # the results are copied out: the PETSc objects go on every path
        if mu is not None:
            problem.set_mu(_local_mu(mu, problem, transfer))
        problem.solve()
        return _functions(problem, transfer, "lsqc", t0)


def teichmuller_map_functions(
    mesh: dolfinx.mesh.Mesh | SurfaceMesh,
    boundary: Boundary | None = None,
    *,
    fixed: Marker | None = None,
    constraint: str = "none",
    structure: ReferenceStructure | None = None,
    mu0: dolfinx.fem.Function | None = None,
    iteration: IterationOptions | None = None,
    solver: SolverOptions | None = None,
    callback: Callable[[IterationRecord], None] | None = None,
    history_file: str | os.PathLike | None = None,
    **overrides: object,
) -> MapFunctions:
    """A Teichmüller-type map of a distributed dolfinx mesh by the QC Iteration.

    Arguments as :func:`lsqc_map_functions` and :func:`qcfem.teichmuller_map`
    (``iteration`` and ``**overrides`` the same iteration options), with
    ``mu0`` a Function as ``mu`` of :func:`lsqc_map_functions`.  The history
    file is written on the mesh the iteration runs on (the ghosted copy, if
    one is made).

    Returns:
        The best iterate and its coefficient as Functions on ``mesh``, with
        the iteration history, stop reason and report.

    Raises:
        InputError: For a keyword that is not an iteration option, and as
            :func:`lsqc_map_functions`.
    """
    t0 = time.perf_counter()
    options = with_overrides(iteration or IterationOptions(), overrides)
    if history_file is not None:
        history_file = check_history_path(history_file)
    problem, transfer = _problem(mesh, boundary, fixed, structure, constraint, solver)
    with problem:  # the results are copied out: the PETSc objects go on every path
        start = None if mu0 is None else _local_mu(mu0, problem, transfer)
        outcome = run_iteration(
            problem, start, options, callback=callback, history_file=history_file
        )
        return _functions(problem, transfer, "teichmuller", t0, outcome)
