"""Reading a surface mesh on every rank at once: XDMF with HDF5 data, by dolfinx.

``qcfem map`` and ``qcfem remesh`` read the single-file formats (OFF, OBJ, VTU,
...) on rank 0 (:mod:`qcfem.mesh.io`), which then holds the whole mesh.  An
XDMF file whose arrays are in an HDF5 file (as :class:`dolfinx.io.XDMFFile`,
meshio and gmsh write it) is instead read by :func:`read_distributed`: every
rank reads its block of the cells and nodes (``dolfinx.io.XDMFFile.read_mesh``),
dolfinx partitions them with ghosts across shared edges, and no rank ever holds
the whole mesh.  That is the format to use on a cluster.

The mesh's "input" numbering is the file's (:class:`qcfem.mesh.surface.SurfaceMesh`
with ``file_numbering``): ``mesh.geometry.input_global_indices`` and
``mesh.topology.original_cell_index``, so the per-vertex and per-cell arrays a
user gathers are in the file's order, as for a mesh read on rank 0.  A planar
file (``GeometryType="XY"``) gets ``z = 0``.

Checks: those of :func:`qcfem.fenicsx.surface_from_mesh`, collectively (cell
type, non-manifold edges, orientation, zero-area cells).  Reorienting cells
and splitting non-manifold vertices, which the rank-0 validation does, need the
whole mesh: such a file is an error naming the problem.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import dolfinx.io
import dolfinx.mesh
import numpy as np
from mpi4py import MPI

from qcfem.errors import InputError, MeshError
from qcfem.mesh.surface import SurfaceMesh, cell_partitioner, coordinate_element

__all__ = ["XdmfGrid", "is_parallel_file", "read_distributed", "xdmf_grid"]


class XdmfGrid:
    """What the XML of an XDMF file says about its first uniform grid.

    Attributes:
        name: The grid's name (``read_mesh(name=...)``).
        cell_type: ``"triangle"`` or ``"quadrilateral"`` (``None``: another type).
        num_cells, num_nodes: The sizes of its Topology and Geometry.
        gdim: 2 (``XY``) or 3 (``XYZ``).
        hdf5: Whether both arrays are in an HDF5 file.
    """

    def __init__(self, grid: ET.Element, name: str) -> None:
        topology, geometry = grid.find("Topology"), grid.find("Geometry")
        if topology is None or geometry is None:
            raise MeshError(f"{name}: the XDMF grid has no Topology or Geometry")
        cells, nodes = topology.find("DataItem"), geometry.find("DataItem")
        if cells is None or nodes is None:
            raise MeshError(f"{name}: the XDMF Topology or Geometry has no DataItem")
        self.name = grid.get("Name", "mesh")
        kind = topology.get("TopologyType", topology.get("Type", "")).lower()
        self.cell_type = {"triangle": "triangle", "quadrilateral": "quadrilateral"}.get(kind)
        self.num_cells = int(cells.get("Dimensions", "0").split()[0])
        self.num_nodes = int(nodes.get("Dimensions", "0").split()[0])
        self.gdim = len(geometry.get("GeometryType", geometry.get("Type", "XYZ")))
        self.hdf5 = all(item.get("Format", "XML").upper() == "HDF" for item in (cells, nodes))
        #: ``file.h5:/dataset`` of the cells and the nodes
        self.datasets = [(item.text or "").strip() for item in (cells, nodes)]

    def compressed(self, folder: Path) -> bool:
        """Whether h5py (if installed) finds a compressed dataset: dolfinx's HDF5 (in the
        wheel) cannot read one (no deflate filter), and in parallel it aborts."""
        try:
            import h5py
        except ImportError:  # pragma: no cover - the test extra has it
            return False
        for dataset in self.datasets:
            file, _, key = dataset.partition(":")
            try:
                with h5py.File(folder / file, "r") as h5:
                    if h5[key].compression is not None:
                        return True
            except (OSError, KeyError):
                return False  # dolfinx gives the error
        return False


def xdmf_grid(path: str | os.PathLike) -> XdmfGrid:
    """The first uniform grid of the XDMF file ``path`` (its XML only; every rank).

    Raises:
        MeshError: The file cannot be read or parsed, or has no uniform grid.
    """
    name = str(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        raise MeshError(f"{name}: cannot read it ({exc.strerror})") from None
    except ET.ParseError as exc:
        raise MeshError(f"{name}: not an XDMF (XML) file ({exc})") from None
    for grid in root.iter("Grid"):
        if grid.get("GridType", "Uniform") == "Uniform" and grid.find("Topology") is not None:
            return XdmfGrid(grid, name)
    raise MeshError(f"{name}: no uniform <Grid> with a Topology in the XDMF file")


def is_parallel_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is read by :func:`read_distributed`: an existing ``.xdmf`` file
    whose cells and nodes are in HDF5, uncompressed (a file of inline XML data, or of
    compressed HDF5, as meshio writes by default, is read on rank 0 by
    :mod:`qcfem.mesh.io`)."""
    if Path(path).suffix.lower() != ".xdmf" or not os.path.isfile(path):
        return False
    try:
        grid = xdmf_grid(path)
    except MeshError:
        return False  # the rank-0 reader gives the error
    return grid.hdf5 and not grid.compressed(Path(path).parent)


def read_distributed(path: str | os.PathLike, comm: MPI.Comm = MPI.COMM_WORLD) -> SurfaceMesh:
    """Read an XDMF/HDF5 surface mesh in parallel and check it (collective).

    Args:
        path: An ``.xdmf`` file with HDF5 data (:func:`is_parallel_file`).
        comm: The ranks that read it and share the mesh.

    Returns:
        The distributed surface, numbered as the file (module docstring).

    Raises:
        MeshError: On every rank: the file cannot be read, holds no triangle or
            quadrilateral grid, or is not a surface qcfem can use.
    """
    name = os.path.basename(os.fspath(path))
    grid = xdmf_grid(path)  # every rank parses the XML: the same verdict everywhere
    if grid.cell_type is None:
        raise MeshError(f"{name}: qcfem reads triangle or quadrilateral XDMF grids")
    failed = None
    try:
        with dolfinx.io.XDMFFile(comm, os.fspath(path), "r") as xdmf:
            mesh = xdmf.read_mesh(ghost_mode=dolfinx.mesh.GhostMode.shared_facet, name=grid.name)
    except RuntimeError as exc:  # dolfinx's HDF5 errors, on the ranks that met them
        failed = str(exc).splitlines()[0]
    failed = comm.allreduce([failed] if failed else [], op=MPI.SUM)
    if failed:
        raise MeshError(
            f"{name}: dolfinx could not read it ({failed[0]}); if its HDF5 data are "
            "compressed (meshio compresses by default), write it uncompressed "
            "(meshio.write(..., compression=None), or dolfinx.io.XDMFFile): the HDF5 of "
            "the dolfinx-solver-real wheel has no deflate filter"
        )
    reversed_cells = None
    if mesh.geometry.dim == 2:
        mesh, reversed_cells = _in_3d(mesh, grid)
    from qcfem.fenicsx import surface_from_mesh  # it imports the solver stack

    try:
        surface = surface_from_mesh(mesh, name, numbering=(grid.num_nodes, grid.num_cells))
    except InputError as exc:
        raise MeshError(str(exc)) from None
    if reversed_cells is not None and comm.allreduce(int(reversed_cells.sum()), op=MPI.SUM):
        surface.reversed_cells = reversed_cells
        surface.summary["notes"] = [
            "cells reoriented counterclockwise (the plane's one orientation)"
        ]
    return surface


def _to_blocks(comm: MPI.Comm, index: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """The rows with global ``index`` (each given by one rank) in contiguous blocks of
    ``0..n-1``, one block per rank, as :func:`dolfinx.mesh.create_mesh` takes them."""
    starts = np.array([n * r // comm.size for r in range(comm.size + 1)])
    dest = np.searchsorted(starts, index, side="right") - 1
    order = np.argsort(dest, kind="stable")
    send_counts = np.bincount(dest, minlength=comm.size)
    recv_counts = np.array(comm.alltoall(send_counts.tolist()))
    width = int(np.prod(rows.shape[1:], dtype=np.int64))
    received = []
    for values, dtype in ((index, np.int64), (rows.reshape(-1, max(width, 1)), rows.dtype)):
        data = np.ascontiguousarray(np.asarray(values, dtype=dtype)[order])
        w = 1 if data.ndim == 1 else data.shape[1]
        out = np.empty((int(recv_counts.sum()), *data.shape[1:]), dtype=dtype)
        comm.Alltoallv(
            [data, (send_counts * w).tolist()],
            [out, (recv_counts * w).tolist()],
        )
        received.append(out)
    got_index, got_rows = received
    block = np.empty((starts[comm.rank + 1] - starts[comm.rank], *rows.shape[1:]), rows.dtype)
    block[got_index - starts[comm.rank]] = got_rows.reshape(-1, *rows.shape[1:])
    return block


def _fetch(comm: MPI.Comm, block: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Rows ``index`` of an array of ``n`` rows held in :func:`_to_blocks` blocks."""
    starts = np.array([n * r // comm.size for r in range(comm.size + 1)])
    owner = np.searchsorted(starts, index, side="right") - 1
    order = np.argsort(owner, kind="stable")
    send_counts = np.bincount(owner, minlength=comm.size)
    recv_counts = np.array(comm.alltoall(send_counts.tolist()))
    asked = np.empty(int(recv_counts.sum()), dtype=np.int64)
    comm.Alltoallv(
        [np.ascontiguousarray(index[order], dtype=np.int64), send_counts.tolist()],
        [asked, recv_counts.tolist()],
    )
    answer = np.ascontiguousarray(block[asked - starts[comm.rank]])
    got = np.empty(index.size, dtype=block.dtype)
    comm.Alltoallv([answer, recv_counts.tolist()], [got, send_counts.tolist()])
    out = np.empty_like(got)
    out[order] = got
    return out


def _in_3d(mesh: dolfinx.mesh.Mesh, grid: XdmfGrid) -> tuple[dolfinx.mesh.Mesh, np.ndarray]:
    """A planar mesh (gdim 2) again in R^3 at ``z = 0``, with the file's numbering and its
    cells counterclockwise; and which local cells were reversed for that (the one
    orientation of a plane needs no neighbours)."""
    comm = mesh.comm
    geometry, topology = mesh.geometry, mesh.topology
    owned_nodes = geometry.index_map().size_local
    node_ids = np.asarray(geometry.input_global_indices, dtype=np.int64)
    num_nodes = comm.allreduce(int(node_ids.max(initial=-1)) + 1, op=MPI.MAX)
    points = _to_blocks(comm, node_ids[:owned_nodes], geometry.x[:owned_nodes], num_nodes)
    points[:, 2] = 0.0
    owned_cells = topology.index_map(2).size_local
    tensor = geometry.dofmaps[0][:owned_cells]
    corners = geometry.x[tensor][:, [0, 1, 3, 2] if tensor.shape[1] == 4 else [0, 1, 2]]
    x, y = corners[..., 0], corners[..., 1]
    area = np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
    reverse = area < 0.0  # (a, b, c) -> (b, a, c); (a, b, c, d) -> (b, a, d, c)
    swap = [1, 0, 3, 2] if tensor.shape[1] == 4 else [1, 0, 2]  # the same in tensor order
    tensor = np.where(reverse[:, None], tensor[:, swap], tensor)
    cells = np.c_[node_ids[tensor], reverse]
    cell_ids = np.asarray(topology.original_cell_index, dtype=np.int64)[:owned_cells]
    block = _to_blocks(comm, cell_ids, cells, grid.num_cells)
    planar = dolfinx.mesh.create_mesh(
        comm,
        np.ascontiguousarray(block[:, :-1]),
        coordinate_element(grid.cell_type or "triangle"),
        points,
        cell_partitioner(),
    )
    index = np.asarray(planar.topology.original_cell_index, dtype=np.int64)
    return planar, _fetch(comm, np.ascontiguousarray(block[:, -1]), index, grid.num_cells) > 0
