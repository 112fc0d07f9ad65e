"""Surface meshes made with gmsh, with a mesh size: as arrays or as dolfinx meshes.

Each shape is a gmsh OpenCASCADE model meshed with triangles of size about
``size`` (:data:`SHAPES`): ``sphere`` (unit sphere, closed), ``torus``
(radii 1 and 0.4, closed, genus 1), ``cylinder`` (open, radius 1, height 2,
two boundary circles), ``disk-with-holes`` (unit disk with three holes, in
the plane z = 0), ``square`` (the unit square in z = 0).

:func:`surface` gives ``(points, cells)`` numpy arrays (for the numpy API,
``qcfem example NAME --size H`` and files); :func:`dolfinx_mesh` gives a
distributed dolfinx mesh, ghosted across shared edges as
:mod:`qcfem.fenicsx` needs, made by :func:`dolfinx.io.gmsh.model_to_mesh`
from the same model.  gmsh runs on rank 0 only.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from qcfem.errors import InputError

__all__ = ["SHAPES", "dolfinx_mesh", "surface"]


def _sphere(occ) -> None:
    occ.addSphere(0, 0, 0, 1.0)


def _torus(occ) -> None:
    occ.addTorus(0, 0, 0, 1.0, 0.4)


def _cylinder(occ) -> Callable[[list[float]], bool]:
    occ.addCylinder(0, 0, 0, 0, 0, 2.0, 1.0)
    return lambda box: box[5] - box[2] > 0.5  # keep the lateral surface, not the flat disks


def _disk_with_holes(occ) -> None:
    disk = occ.addDisk(0, 0, 0, 1.0, 1.0)
    holes = [occ.addDisk(0.5 * np.cos(t), 0.5 * np.sin(t), 0, 0.15, 0.15) for t in (0, 2.1, 4.2)]
    occ.cut([(2, disk)], [(2, h) for h in holes])


def _square(occ) -> None:
    occ.addRectangle(0, 0, 0, 1.0, 1.0)


#: Shape name -> gmsh OCC builder (returns ``keep(bounding box)`` for its surfaces, or None).
SHAPES: dict[str, Callable] = {
    "sphere": _sphere,
    "torus": _torus,
    "cylinder": _cylinder,
    "disk-with-holes": _disk_with_holes,
    "square": _square,
}


def _build(name: str, size: float) -> list[int]:
    """Mesh shape ``name`` in the current gmsh model; one physical group of its surfaces.

    Returns:
        The tags of the surfaces of the shape.
    """
    import gmsh

    if name not in SHAPES:
        raise InputError(f"no gmsh shape {name!r}; available: {', '.join(SHAPES)}")
    if not (np.isfinite(size) and size > 0):
        raise InputError(f"the mesh size must be a positive number, got {size}")
    gmsh.model.add(name)
    occ = gmsh.model.occ
    keep = SHAPES[name](occ) or (lambda box: True)
    occ.synchronize()
    entities = gmsh.model.getEntities(2)
    surfaces = [tag for dim, tag in entities if keep(gmsh.model.getBoundingBox(dim, tag))]
    dropped = [(2, tag) for dim, tag in entities if tag not in surfaces]
    if dropped:  # e.g. the cylinder's disks: out of the model, so nothing meshes them
        gmsh.model.removeEntities(gmsh.model.getEntities(3))
        gmsh.model.removeEntities(dropped)
    gmsh.model.addPhysicalGroup(2, surfaces, 1)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size)
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.model.mesh.generate(2)
    return surfaces


class _Session:
    """A gmsh session on rank 0 (quiet), finalised on exit unless one was already open."""

    def __enter__(self):
        import gmsh

        self.owner = not gmsh.isInitialized()
        if self.owner:
            gmsh.initialize(interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        return gmsh

    def __exit__(self, *exc: object) -> None:
        import gmsh

        gmsh.model.remove()
        if self.owner:
            gmsh.finalize()


def surface(name: str, size: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The gmsh mesh of a shape as arrays.

    Args:
        name: A key of :data:`SHAPES`.
        size: Target edge length.

    Returns:
        ``(n, 3)`` points and ``(m, 3)`` triangles (only the vertices the
        triangles use, numbered in gmsh's order).

    Raises:
        InputError: Unknown shape or a size that is not positive.
    """
    with _Session() as gmsh:
        surfaces = _build(name, size)
        tags, x, _ = gmsh.model.mesh.getNodes()
        nodes = [gmsh.model.mesh.getElements(2, tag)[2][0] for tag in surfaces]
    points = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    cells = np.concatenate(nodes).astype(np.int64).reshape(-1, 3)
    index = np.full(int(np.max(tags)) + 1, -1, dtype=np.int64)
    index[np.asarray(tags, dtype=np.int64)] = np.arange(len(tags))
    cells = index[cells]
    used = np.unique(cells)
    renumber = np.full(points.shape[0], -1, dtype=np.int64)
    renumber[used] = np.arange(used.size)
    return points[used], renumber[cells]


def dolfinx_mesh(name: str, size: float = 0.1, comm=None, *, ghosted: bool = True):
    """The gmsh mesh of a shape as a distributed dolfinx mesh (collective).

    The mesh is ghosted across shared edges (``GhostMode.shared_facet``), as
    :mod:`qcfem.fenicsx` needs; ``ghosted=False`` gives dolfinx's default
    partitioning without ghosts (which :mod:`qcfem.fenicsx` copies).

    Args:
        name: A key of :data:`SHAPES`.
        size: Target edge length.
        comm: Communicator (default ``MPI.COMM_WORLD``).
        ghosted: Ghost cells across shared edges.

    Returns:
        A :class:`dolfinx.mesh.Mesh` (triangles, gdim 3).
    """
    import dolfinx.io.gmsh
    import dolfinx.mesh
    from mpi4py import MPI

    from qcfem.mesh import run_on_root

    comm = MPI.COMM_WORLD if comm is None else comm
    mode = dolfinx.mesh.GhostMode.shared_facet if ghosted else dolfinx.mesh.GhostMode.none
    partitioner = dolfinx.mesh.create_cell_partitioner(mode, 2)
    if comm.rank == 0:
        session = _Session()
        gmsh = session.__enter__()
    try:
        run_on_root(comm, _build, name, size)
        data = dolfinx.io.gmsh.model_to_mesh(
            gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3, partitioner=partitioner
        )
    finally:
        if comm.rank == 0:
            session.__exit__()
    return data.mesh
