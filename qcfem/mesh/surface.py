"""Surface meshes: from numpy arrays or a file to a validated dolfinx mesh.

This is the one place where input data become a dolfinx manifold mesh
(geometric dimension 3, topological dimension 2).  The input is read and
validated on rank 0 (:func:`qcfem.mesh.validate.validate_surface`), then
partitioned by dolfinx with ghost cells across shared edges (the edge phase
smoothing needs both cells of every edge of an owned cell).

dolfinx renumbers vertices and cells and distributes them, but keeps each
cell's vertex order.  :class:`SurfaceMesh` keeps the maps between dolfinx's
local numbering and the input numbering, so that everything a user sees
(positions, per-cell values) is in the input's vertex and cell order.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import basix.ufl
import dolfinx.common
import dolfinx.fem
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI

from qcfem.errors import InputError
from qcfem.mesh.validate import ValidSurface, validate_surface
from qcfem.parallel import run_on_root

_CELL_TYPES = {3: "triangle", 4: "quadrilateral"}


@dataclass
class SurfaceMesh:
    """A validated surface mesh distributed by dolfinx, with input numbering.

    Made in one of two ways:

    * from input on rank 0 (:func:`create_surface_mesh`, :func:`load`): the
      "input" numbering is the order of the input's vertices and cells, and
      rank 0 keeps the validated input (``source``) with the per-vertex and
      per-cell arrays below;
    * from a distributed dolfinx mesh (:func:`qcfem.fenicsx.surface_from_mesh`):
      there is no input copy on rank 0 (:attr:`has_input` is false, and
      ``source``, ``flipped``, ``boundary_vertices`` and ``used_vertices`` are
      ``None``); the "input" numbering is the one the mesh was made from
      (``input_global_indices``, ``original_cell_index``: ``file_numbering``)
      when it numbers every node and cell once, else dolfinx's global numbering
      of cells and geometry nodes, and no cell is reoriented;
    * read in parallel from a file (:func:`qcfem.mesh.parallel_io.read_distributed`):
      as from a dolfinx mesh, but numbered as the file (``file_numbering``:
      ``mesh.geometry.input_global_indices``, ``mesh.topology.original_cell_index``).

    Attributes:
        mesh: The dolfinx mesh (gdim 3, tdim 2), consistently oriented.
        num_input_vertices: Number of vertices of the input (unreferenced ones
            included).
        num_input_cells: Number of cells of the input.
        cell_type: ``"triangle"`` or ``"quadrilateral"``.
        is_closed: Whether the surface has no boundary (every rank).
        flipped: ``(num_input_cells,)`` bool, cells whose orientation was
            reversed to make the surface consistently oriented (their first
            edge is kept, so per-cell frames are the same line).
        boundary_vertices: ``(num_input_vertices,)`` bool.
        used_vertices: Input indices of the vertices that cells reference, in
            the order they were given to dolfinx (its "input global indices").
        source: The validated input (rank 0 only, ``None`` elsewhere).
        name: A name for messages (the file name, or ``"mesh"``).
        summary: Topology of the input (components, genus, notes, ...).
        file_numbering: Without input on rank 0: number vertices and cells as
            the file or arrays the mesh was made from, not by dolfinx's global
            indices.
        reversed_cells: Without input on rank 0: which local cells were reversed
            (as ``flipped``) when the mesh was read (a planar file's cells made
            counterclockwise); ``None``: none.
    """

    mesh: dolfinx.mesh.Mesh
    num_input_vertices: int
    num_input_cells: int
    cell_type: str
    is_closed: bool
    flipped: np.ndarray | None = None
    boundary_vertices: np.ndarray | None = None
    used_vertices: np.ndarray | None = None
    source: ValidSurface | None = None
    name: str = "mesh"
    summary: dict = field(default_factory=dict)
    file_numbering: bool = False
    reversed_cells: np.ndarray | None = None

    @property
    def comm(self) -> MPI.Comm:
        """The mesh communicator."""
        return self.mesh.comm

    @property
    def has_input(self) -> bool:
        """Whether the surface was made from input on rank 0 (see the class docstring)."""
        return self.used_vertices is not None

    # -- local <-> input numbering ---------------------------------------------------
    @cached_property
    def num_owned_cells(self) -> int:
        """Number of cells owned by this rank."""
        return self.mesh.topology.index_map(2).size_local

    @cached_property
    def cell_input_index(self) -> np.ndarray:
        """Input cell index of each local cell (owned and ghost)."""
        if not self.has_input and not self.file_numbering:
            return global_indices(self.mesh.topology.index_map(2))
        return np.asarray(self.mesh.topology.original_cell_index, dtype=np.int64)

    @cached_property
    def node_input_index(self) -> np.ndarray:
        """Input vertex index of each local geometry node."""
        used = self.used_vertices
        if used is None and not self.file_numbering:  # a dolfinx mesh
            return global_indices(self.mesh.geometry.index_map())
        index = np.asarray(self.mesh.geometry.input_global_indices, dtype=np.int64)
        return index if used is None else used[index]

    def dof_input_index(self, V: dolfinx.fem.FunctionSpace) -> np.ndarray:
        """Input vertex index of each local (block) dof of a P1 space ``V``.

        The P1 dof numbering differs from the geometry node numbering in
        parallel; both cell dofmaps list the cell's vertices in the same order.
        """
        dofs = V.dofmap.list
        index_map = V.dofmap.index_map
        out = np.full(index_map.size_local + index_map.num_ghosts, -1, dtype=np.int64)
        out[dofs] = self.node_input_index[self.mesh.geometry.dofmaps[0]]
        return out

    def local_cell_values(self, values: np.ndarray | None) -> np.ndarray:
        """Local (owned and ghost) rows of an input-ordered per-cell array (collective).

        Args:
            values: ``(num_input_cells, ...)`` array on rank 0 (ignored on
                other ranks, which may pass ``None``).
        """
        values = self.comm.bcast(values if self.comm.rank == 0 else None, root=0)
        return np.asarray(values)[self.cell_input_index]

    def local_vertex_values(
        self, V: dolfinx.fem.FunctionSpace, values: np.ndarray | None
    ) -> np.ndarray:
        """Rows of an input-ordered per-vertex array for the local dofs of ``V`` (collective).

        Args:
            V: A P1 space (scalar or blocked).
            values: ``(num_input_vertices, ...)`` array on rank 0 (ignored on
                other ranks, which may pass ``None``).

        Returns:
            ``(num_local_dofs, ...)``, one row per local (block) dof, ghosts included.
        """
        values = self.comm.bcast(values if self.comm.rank == 0 else None, root=0)
        return np.asarray(values)[self.dof_input_index(V)]

    def _gather(
        self,
        index: np.ndarray,
        values: np.ndarray,
        size: int,
        fill: np.ndarray | None = None,
        everywhere: bool = False,
    ) -> np.ndarray | None:
        """Rows ``values`` of every rank put at their input ``index`` in ``(size, ...)``
        (``fill`` elsewhere, default 0), on rank 0 (every rank with ``everywhere``;
        collective)."""
        values = np.asarray(values)
        mine = (index, values)
        parts = self.comm.allgather(mine) if everywhere else self.comm.gather(mine, root=0)
        if parts is None:  # not the root
            return None
        out = np.zeros((size, *values.shape[1:]), dtype=values.dtype)
        if fill is not None:
            out[:] = np.reshape(fill, out.shape)
        for where, rows in parts:
            out[where] = rows
        return out

    def gather_cell_values(self, local: np.ndarray) -> np.ndarray | None:
        """Gather per-cell values of the owned cells into input cell order (collective).

        Args:
            local: ``(num_local_cells, ...)`` values of local cells (ghost rows
                are ignored).

        Returns:
            ``(num_input_cells, ...)`` on rank 0, ``None`` elsewhere.
        """
        n = self.num_owned_cells
        return self._gather(self.cell_input_index[:n], np.asarray(local)[:n], self.num_input_cells)

    def gather_vertex_values(
        self, V: dolfinx.fem.FunctionSpace, array: np.ndarray, fill: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Gather owned dof values of a P1 space into input vertex order (collective).

        Args:
            V: The P1 space (scalar or blocked) of ``array``.
            array: Local dof values, ``(num_local_dofs * bs,)``.
            fill: Values for vertices no cell references (rank 0); default 0.

        Returns:
            ``(num_input_vertices, bs)`` on rank 0, ``None`` elsewhere.
        """
        bs = V.dofmap.index_map_bs
        n = V.dofmap.index_map.size_local
        values = np.asarray(array, dtype=np.float64).reshape(-1, bs)[:n]
        index = self.dof_input_index(V)[:n]
        return self._gather(index, values, self.num_input_vertices, fill)

    def gather_node_values(
        self, local: np.ndarray, fill: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Gather per-node values of the owned geometry nodes into input vertex order
        (collective).

        Args:
            local: ``(num_local_nodes, ...)`` values of the local geometry nodes
                (ghost rows are ignored).
            fill: Values for the vertices no cell references (rank 0); default 0.

        Returns:
            ``(num_input_vertices, ...)`` on rank 0, ``None`` elsewhere.
        """
        n = self.mesh.geometry.index_map().size_local
        local = np.asarray(local)[:n]
        return self._gather(self.node_input_index[:n], local, self.num_input_vertices, fill)

    def gather_input(self, everywhere: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
        """The mesh's positions and cells in input numbering, gathered (collective).

        For a surface without input on rank 0 (read in parallel, or a dolfinx
        mesh): what a single-file output or the rank-0 passes need.  Cells are
        listed cyclically (quadrilaterals ``(a, b, c, d)``) in the input's
        orientation (a reversal on reading undone).

        Args:
            everywhere: On every rank (``MPI_Allgather``), not only rank 0.

        Returns:
            ``(num_input_vertices, 3)`` positions (zero for vertices of no cell)
            and ``(num_input_cells, k)`` cells, on rank 0 (every rank with
            ``everywhere``); ``None`` elsewhere.
        """
        geometry = self.mesh.geometry
        nodes = geometry.index_map().size_local
        n = self.num_owned_cells
        dofmap = geometry.dofmaps[0][:n]
        cyclic = dofmap[:, [0, 1, 3, 2]] if dofmap.shape[1] == 4 else dofmap
        swap = [1, 0, 3, 2] if cyclic.shape[1] == 4 else [1, 0, 2]  # undo a reversal
        cyclic = np.where(self.local_flipped[:n, None], cyclic[:, swap], cyclic)
        x = np.asarray(geometry.x[:nodes], dtype=np.float64)
        points = self._gather(
            self.node_input_index[:nodes], x, self.num_input_vertices, everywhere=everywhere
        )
        cells = self._gather(
            self.cell_input_index[:n],
            self.node_input_index[cyclic],
            self.num_input_cells,
            everywhere=everywhere,
        )
        if points is None or cells is None:
            return None
        return points, cells

    def local_cell_points(self) -> np.ndarray:
        """Vertex positions of every local cell, ``(num_local_cells, k, 3)``.

        In dolfinx's vertex order: the input's (reoriented) order for
        triangles, tensor-product order ``(a, b, d, c)`` for a quadrilateral
        listed cyclically as ``(a, b, c, d)``.
        """
        return self.mesh.geometry.x[self.mesh.geometry.dofmaps[0]]

    @cached_property
    def local_flipped(self) -> np.ndarray:
        """Whether each local cell was reoriented (see :attr:`flipped`)."""
        if self.flipped is None:  # a dolfinx mesh must be consistently oriented
            if self.reversed_cells is not None:  # as read (a planar file)
                return self.reversed_cells
            return np.zeros(self.cell_input_index.size, dtype=bool)
        return self.flipped[self.cell_input_index]

    def p1_space(self, shape: tuple[int, ...] = ()) -> dolfinx.fem.FunctionSpace:
        """A continuous P1 (Q1 on quads) space on this mesh."""
        return dolfinx.fem.functionspace(self.mesh, ("Lagrange", 1, shape))

    def dg0_space(self, shape: tuple[int, ...] = ()) -> dolfinx.fem.FunctionSpace:
        """A DG0 space on this mesh."""
        return dolfinx.fem.functionspace(self.mesh, ("DG", 0, shape))


def global_indices(imap: dolfinx.common.IndexMap) -> np.ndarray:
    """Global index of each local (owned and ghost) entry of an index map."""
    local = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
    return np.asarray(imap.local_to_global(local), dtype=np.int64)


def _prescribed_partitioner(
    cell_ranks: np.ndarray | None, cells: np.ndarray | None
) -> Callable[..., object]:
    """A dolfinx partitioner sending input cell ``i`` to rank ``cell_ranks[i]``.

    Cells sharing an edge with a cell of another rank are ghosted there (as
    ``GhostMode.shared_facet`` does), so the edge smoothing sees both cells of
    every edge.  For tests and studies of partition effects.
    """
    import dolfinx.graph

    dest = offsets = None
    if cells is not None:
        m, k = cells.shape
        owner = np.asarray(cell_ranks, dtype=np.int32)
        edges = np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2)
        edges = np.sort(edges, axis=1)
        _, inverse = np.unique(edges, axis=0, return_inverse=True)
        order = np.argsort(inverse.ravel(), kind="stable")
        e_sorted = inverse.ravel()[order]
        cell_of = order // k
        pair = np.flatnonzero(e_sorted[1:] == e_sorted[:-1])
        a, b = cell_of[pair], cell_of[pair + 1]
        cross = owner[a] != owner[b]
        ghost_cell = np.concatenate([a[cross], b[cross]])
        ghost_rank = np.concatenate([owner[b[cross]], owner[a[cross]]])
        pairs = np.unique(np.stack([ghost_cell, ghost_rank], axis=1), axis=0)
        cell_all = np.concatenate([np.arange(m), pairs[:, 0]])
        rank_all = np.concatenate([owner, pairs[:, 1]]).astype(np.int32)
        first = np.concatenate([np.zeros(m, dtype=np.int8), np.ones(pairs.shape[0], dtype=np.int8)])
        order = np.lexsort((first, cell_all))  # owner first, then ghosts
        dest = rank_all[order]
        offsets = np.concatenate([[0], np.cumsum(np.bincount(cell_all, minlength=m))]).astype(
            np.int32
        )

    def partition(comm: MPI.Comm, nparts: int, cell_types: object, topology: list) -> object:
        n = np.asarray(topology[0]).size
        if n == 0:
            return dolfinx.graph.adjacencylist(
                np.zeros(0, dtype=np.int32), np.zeros(1, dtype=np.int32)
            )._cpp_object
        # cells are given on rank 0 only, where dest and offsets were computed
        assert dest is not None and offsets is not None
        if int(np.max(dest)) >= nparts:
            raise ValueError("cell_ranks names a rank beyond the communicator size")
        return dolfinx.graph.adjacencylist(dest, offsets)._cpp_object

    return partition


def cell_partitioner(
    mode: dolfinx.mesh.GhostMode = dolfinx.mesh.GhostMode.shared_facet,
) -> Callable[..., object]:
    """dolfinx's graph partitioner of a surface mesh (2 cells per facet) with ``mode`` ghosts."""
    # singledispatch: the stub shows the (part, mode, max_facet_to_cell_links) overload
    return dolfinx.mesh.create_cell_partitioner(mode, 2)  # type: ignore[call-arg]


def coordinate_element(cell_type: str) -> ufl.Mesh:
    """The P1 (Q1) coordinate element in R^3 of a ``"triangle"`` or ``"quadrilateral"`` mesh."""
    return ufl.Mesh(basix.ufl.element("Lagrange", cell_type, 1, shape=(3,)))


def create_surface_mesh(
    points: np.ndarray | None,
    cells: np.ndarray | None,
    comm: MPI.Comm = MPI.COMM_WORLD,
    *,
    name: str = "mesh",
    validated: ValidSurface | None = None,
    cell_ranks: np.ndarray | None = None,
) -> SurfaceMesh:
    """Validate a surface given on rank 0 and build the distributed dolfinx mesh.

    Args:
        points: ``(n, 3)`` (or ``(n, 2)``) vertex positions on rank 0; other
            ranks pass ``None``.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals, indices into
            ``points``, on rank 0.
        comm: Communicator of the mesh.
        name: Name used in messages.
        validated: An already validated surface (rank 0) instead of
            ``points`` and ``cells``.
        cell_ranks: Optional owner rank of every input cell (rank 0),
            instead of dolfinx's graph partitioner.

    Returns:
        The distributed surface mesh.

    Raises:
        MeshError: On every rank, when the input is not a valid surface.
    """

    def check() -> ValidSurface:
        if validated is not None:
            return validated
        if points is None or cells is None:
            raise InputError("create_surface_mesh: points and cells are required on rank 0")
        return validate_surface(points, cells, name=name)

    surface = run_on_root(comm, check)
    header = comm.bcast(_header(surface) if comm.rank == 0 else None, root=0)
    cell_type = header["cell_type"]
    x, topo = _dolfinx_input(surface if comm.rank == 0 else None, cell_type)
    if comm.bcast(cell_ranks is not None if comm.rank == 0 else None, root=0):
        partitioner = _prescribed_partitioner(cell_ranks, topo if comm.rank == 0 else None)
    else:
        partitioner = cell_partitioner()
    mesh = dolfinx.mesh.create_mesh(comm, topo, coordinate_element(cell_type), x, partitioner)
    mesh.topology.create_connectivity(2, 1)
    mesh.topology.create_connectivity(1, 2)

    return SurfaceMesh(
        mesh=mesh,
        num_input_vertices=header["num_vertices"],
        num_input_cells=header["num_cells"],
        cell_type=cell_type,
        is_closed=not bool(np.any(header["boundary"])),
        flipped=np.asarray(header["flipped"], dtype=bool),
        boundary_vertices=np.asarray(header["boundary"], dtype=bool),
        used_vertices=header["used"],
        source=surface if comm.rank == 0 else None,
        name=name,
        summary=header["summary"],
    )


def _header(surface: ValidSurface) -> dict[str, Any]:
    """What every rank keeps of the validated input (rank 0; broadcast)."""
    return {
        "num_vertices": int(surface.points.shape[0]),
        "num_cells": int(surface.cells.shape[0]),
        "cell_type": surface.cell_type,
        "flipped": surface.flipped,
        "boundary": surface.boundary_vertices,
        "used": np.flatnonzero(surface.used).astype(np.int64),
        "summary": {
            "components": surface.num_components,
            "euler_characteristic": surface.euler_characteristic,
            "boundary_loops": surface.num_boundary_loops,
            "genus": surface.genus,
            "notes": list(surface.notes),
        },
    }


def _dolfinx_input(surface: ValidSurface | None, cell_type: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions and cells for dolfinx: the referenced vertices only, renumbered (rank 0;
    empty arrays elsewhere)."""
    k = 3 if cell_type == "triangle" else 4
    if surface is None:
        return np.zeros((0, 3), dtype=np.float64), np.zeros((0, k), dtype=np.int64)
    used = np.flatnonzero(surface.used)
    renumber = np.full(surface.points.shape[0], -1, dtype=np.int64)
    renumber[used] = np.arange(used.size)
    x = np.ascontiguousarray(surface.points[used], dtype=np.float64)
    topo = renumber[surface.cells]
    if k == 4:  # cyclic (a, b, c, d) -> dolfinx's tensor-product order (a, b, d, c)
        topo = topo[:, [0, 1, 3, 2]]
    return x, np.ascontiguousarray(topo, dtype=np.int64)


def load(path: str | os.PathLike, comm: MPI.Comm = MPI.COMM_WORLD) -> SurfaceMesh:
    """Read a mesh file, validate it and distribute it.

    Supported formats: see :data:`qcfem.mesh.io.SUPPORTED_SUFFIXES`.  An XDMF file
    with HDF5 data is read on every rank at once
    (:func:`qcfem.mesh.parallel_io.read_distributed`: no rank holds the whole
    mesh); the others are read and validated on rank 0.

    Raises:
        MeshError: On every rank, when the file cannot be read or the surface
            is invalid.
    """
    from qcfem.mesh.io import read_surface
    from qcfem.mesh.parallel_io import is_parallel_file, read_distributed

    if is_parallel_file(path):
        return read_distributed(path, comm)
    name = os.path.basename(os.fspath(path))

    def read_and_validate() -> ValidSurface:
        data = read_surface(path)
        return validate_surface(data.points, data.cells, cell_type=data.cell_type, name=name)

    surface = run_on_root(comm, read_and_validate)
    return create_surface_mesh(None, None, comm, name=name, validated=surface)
