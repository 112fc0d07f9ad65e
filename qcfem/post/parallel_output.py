"""Writing a map's or a remesh's result from every rank: XDMF/HDF5 and ADIOS2 VTX.

:func:`write_distributed` writes the mapped mesh with the fields of
:func:`qcfem.post.output.write_map` (point data ``source`` and ``displacement``;
cell data ``mu_re``, ``mu_im``, ``mu_abs``, ``K``, ``stretch``, ``min_angle``,
``max_angle``, ``quality``), each rank its own cells and nodes: nothing is
gathered.  The geometry written is the image, as in ``qcfem map``'s other
outputs.  Two formats, by suffix:

* ``NAME.xdmf``: XDMF with ``NAME.h5`` beside it, written by
  ``dolfinx.io.XDMFFile``; its XML is then made one grid with every field as an
  attribute (dolfinx writes a time series per Function), so that ParaView shows one
  dataset and ``meshio.read`` (with h5py) reads it; the mesh is read back in
  parallel by :func:`qcfem.mesh.parallel_io.read_distributed`;
* ``NAME.bp``: ADIOS2 VTX (``dolfinx.io.VTXWriter``), read by ParaView's ADIOS2
  VTX reader: ``NAME.bp`` holds the point data, ``NAME-cells.bp`` the cell data.

The files are written under a temporary name agreed by all ranks and moved into
place only when every rank has written its part (:func:`move_into_place`), so a
failed run leaves no half-written file.  ``mu`` is relative to the edge from each
cell's first to its second vertex as the file lists them (quadrilaterals in
dolfinx's tensor order ``(a, b, d, c)``).
"""

from __future__ import annotations

import os
import shutil
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING

import dolfinx.fem
import dolfinx.io
import numpy as np
from mpi4py import MPI

from qcfem.errors import MeshError
from qcfem.lsqc.beltrami import set_cell_values
from qcfem.post.output import map_fields

if TYPE_CHECKING:  # pragma: no cover
    from qcfem.mesh.surface import SurfaceMesh

__all__ = [
    "PARALLEL_SUFFIXES",
    "companions",
    "local_fields",
    "move_into_place",
    "single_grid",
    "temporary_name",
    "write_distributed",
    "write_result",
]

#: The formats :func:`write_distributed` writes, by suffix.
PARALLEL_SUFFIXES = (".xdmf", ".bp")


def companions(path: Path) -> list[Path]:
    """The files an output at ``path`` consists of (XDMF and its HDF5 file; the point
    and the cell VTX folders)."""
    if path.suffix.lower() == ".xdmf":
        return [path, path.with_suffix(".h5")]
    return [path, path.with_name(path.stem + "-cells.bp")]


def temporary_name(comm: MPI.Comm, path: Path) -> Path:
    """A hidden name beside ``path``, the same on every rank of ``comm`` (collective)."""
    tag = comm.bcast(uuid.uuid4().hex[:8] if comm.rank == 0 else None, root=0)
    return path.with_name(f".{path.stem}.{tag}{path.suffix}")


def move_into_place(comm: MPI.Comm, tmp: Path, path: Path, keep: bool = True) -> None:
    """Move the :func:`companions` of ``tmp`` to those of ``path`` if ``keep``, else
    delete them (collective; rank 0 moves, after every rank has closed its files).

    The XDMF file names its HDF5 file: it is pointed at the final name.
    """
    comm.barrier()
    if comm.rank == 0:
        for old, new in zip(companions(tmp), companions(path), strict=True):
            if not old.exists():
                continue
            if not keep:
                shutil.rmtree(old) if old.is_dir() else old.unlink()
                continue
            if new.is_dir():
                shutil.rmtree(new)
            os.replace(old, new)
        if keep and path.suffix.lower() == ".xdmf":
            text = path.read_text()
            path.write_text(text.replace(tmp.with_suffix(".h5").name, path.with_suffix(".h5").name))
    comm.barrier()


def single_grid(text: str) -> str:
    """The XDMF ``text`` that dolfinx writes for a mesh and Functions at one time,
    made one uniform grid: each Function's attribute moved into the mesh's grid."""
    root = ET.fromstring(text)
    domain = root.find("Domain")
    assert domain is not None  # dolfinx writes one
    grids = domain.findall("Grid")
    mesh = next(g for g in grids if g.get("GridType") == "Uniform")
    for grid in grids:
        if grid.get("GridType") != "Collection":
            continue
        for attribute in grid.iter("Attribute"):
            mesh.append(attribute)
        domain.remove(grid)
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def local_fields(
    surface: SurfaceMesh, image: np.ndarray, mu: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The fields of :func:`qcfem.post.output.map_fields` on this rank's part of the mesh.

    Args:
        surface: The distributed surface.
        image: ``(num_local_nodes, 3)`` the image of every local geometry node.
        mu: ``(num_local_cells,)`` complex, per local cell.

    Returns:
        ``(point_data, cell_data)``: per local geometry node and per local cell.
    """
    geometry = surface.mesh.geometry
    dofmap = geometry.dofmaps[0]
    cyclic = dofmap[:, [0, 1, 3, 2]] if dofmap.shape[1] == 4 else dofmap
    return map_fields(geometry.x, image, cyclic, mu)


def _functions(
    surface: SurfaceMesh, point_data: dict[str, np.ndarray], cell_data: dict[str, np.ndarray]
) -> tuple[list[dolfinx.fem.Function], list[dolfinx.fem.Function]]:
    """P1 vector Functions of the point data and DG0 Functions of the cell data."""
    mesh = surface.mesh
    V = surface.p1_space((3,))
    nodes = mesh.geometry.dofmaps[0]
    points = []
    for name, values in point_data.items():
        u = dolfinx.fem.Function(V, name=name)
        u.x.array.reshape(-1, 3)[V.dofmap.list] = values[nodes]
        points.append(u)
    cells = []
    for name, values in cell_data.items():
        shape = values.shape[1:]
        u = dolfinx.fem.Function(surface.dg0_space(shape), name=name)
        set_cell_values(u, values.reshape(values.shape[0], -1))
        u.x.scatter_forward()
        cells.append(u)
    return points, cells


def write_distributed(
    path: str | os.PathLike[str], surface: SurfaceMesh, image: np.ndarray, mu: np.ndarray
) -> list[Path]:
    """Write the mapped mesh and its fields from every rank (collective; module docstring).

    Args:
        path: ``NAME.xdmf`` or ``NAME.bp``.
        surface: The distributed source surface.
        image: ``(num_local_nodes, 3)`` the image of every local geometry node.
        mu: ``(num_local_cells,)`` complex Beltrami coefficient per local cell.

    Returns:
        The files written.

    Raises:
        MeshError: On every rank: the files could not be written (nothing is left).
    """
    path = Path(path)
    if path.suffix.lower() not in PARALLEL_SUFFIXES:
        raise MeshError(f"{path}: written in parallel as .xdmf or .bp only")
    comm, mesh = surface.comm, surface.mesh
    points, cells = _functions(surface, *local_fields(surface, image, mu))
    tmp = temporary_name(comm, path)
    x = mesh.geometry.x
    source = x.copy()
    failed = None
    try:
        x[:] = image  # the file's geometry is the image
        if path.suffix.lower() == ".xdmf":
            with dolfinx.io.XDMFFile(comm, str(tmp), "w") as xdmf:
                xdmf.write_mesh(mesh)
                for u in points + cells:
                    xdmf.write_function(u)
        else:
            for name, functions in zip(companions(tmp), (points, cells), strict=True):
                with dolfinx.io.VTXWriter(comm, str(name), functions) as vtx:
                    vtx.write(0.0)
    except RuntimeError as exc:
        failed = str(exc).splitlines()[0]
    finally:
        x[:] = source
    failed = comm.allreduce([failed] if failed else [], op=MPI.SUM)
    if not failed and comm.rank == 0 and path.suffix.lower() == ".xdmf":
        tmp.write_text(single_grid(tmp.read_text()))
    move_into_place(comm, tmp, path, keep=not failed)
    if failed:
        raise MeshError(f"could not write {path}: {failed[0]}")
    return companions(path)


def write_result(
    path: str | os.PathLike[str],
    surface: SurfaceMesh,
    image: np.ndarray,
    mu: np.ndarray | None,
    points: np.ndarray | None = None,
    mu_input: np.ndarray | None = None,
) -> list[Path]:
    """Write a map's or a remesh's result where its format says (collective).

    ``.bp``, and ``.xdmf`` of a distributed surface (read in parallel, a dolfinx
    mesh) or of a result that was not gathered, from every rank
    (:func:`write_distributed`); the other formats from rank 0 in the input's
    order (:func:`qcfem.post.output.write_map`), gathering the result first if
    it was not gathered.

    Args:
        path: The output file.
        surface: The distributed source surface.
        image: ``(num_local_nodes, 3)`` the image at every local geometry node.
        mu: ``(num_local_cells,)`` complex per local cell, dolfinx's orientation.
        points, mu_input: The gathered result in input order (rank 0), if it was
            gathered (``None`` everywhere if not).

    Raises:
        MeshError: On every rank: the file could not be written.
    """
    from qcfem.lsqc.beltrami import mu_to_input
    from qcfem.parallel import run_on_root
    from qcfem.post.output import input_cells, write_map

    comm = surface.comm
    gathered = comm.bcast(points is not None if comm.rank == 0 else None, root=0)
    suffix = Path(path).suffix.lower()
    if mu is None:
        raise ValueError("write_result needs the local mu")
    if suffix == ".bp" or (suffix == ".xdmf" and not (gathered and surface.has_input)):
        return write_distributed(path, surface, image, mu)
    if not gathered:  # a single-file format asks for it
        points, mu_input = surface.gather_node_values(image), mu_to_input(surface, mu)
    source = cells = None
    if not surface.has_input:  # read in parallel, or a dolfinx mesh
        both = surface.gather_input()
        source, cells = both if both is not None else (None, None)
    elif surface.source is not None:  # rank 0
        source = surface.source.points
        cells = input_cells(surface.source.cells, surface.source.flipped)
    return run_on_root(comm, write_map, path, source, points, cells, mu_input, broadcast=True)
