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
from typing import TYPE_CHECKING, Any

import numpy as np

from qcfem.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    import dolfinx.mesh
    from mpi4py import MPI

__all__ = ["SHAPES", "dolfinx_mesh", "surface"]


def _sphere(occ: Any) -> None:
    occ.addSphere(0, 0, 0, 1.0)


def _torus(occ: Any) -> None:
    occ.addTorus(0, 0, 0, 1.0, 0.4)


def _cylinder(occ: Any) -> Callable[[list[float]], bool]:
    occ.addCylinder(0, 0, 0, 0, 0, 2.0, 1.0)
    return lambda box: box[5] - box[2] > 0.5  # keep the lateral surface, not the flat disks


def _disk_with_holes(occ: Any) -> None:
    disk = occ.addDisk(0, 0, 0, 1.0, 1.0)
    holes = [occ.addDisk(0.5 * np.cos(t), 0.5 * np.sin(t), 0, 0.15, 0.15) for t in (0, 2.1, 4.2)]
    occ.cut([(2, disk)], [(2, h) for h in holes])


def _square(occ: Any) -> None:
    occ.addRectangle(0, 0, 0, 1.0, 1.0)


#: Shape name -> gmsh OCC builder (returns ``keep(bounding box)`` for its surfaces, or None).
SHAPES: dict[str, Callable] = {
    "sphere": _sphere,
    "torus": _torus,
    "cylinder": _cylinder,
    "disk-with-holes": _disk_with_holes,
    "square": _square,
}


#: gmsh 2D algorithm before recombination (5: Delaunay; unstructured, so the quads
#: have vertices in 3 to 6 cells).
_QUAD_ALGORITHM = 5


def _build(name: str, size: float, quads: bool = False, structured: bool = False) -> list[int]:
    """Mesh shape ``name`` in the current gmsh model; one physical group of its surfaces.

    ``quads`` recombines the triangles into quadrilaterals (Blossom, then
    gmsh subdivides once, so the cells are about ``size / 2``); ``structured``
    makes the square a transfinite grid of ``round(1 / size)`` cells a side.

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
    if structured:
        if name != "square":
            raise InputError(f"a structured gmsh mesh is available for the square, not {name!r}")
        n = max(1, int(round(1.0 / size)))
        for _, curve in gmsh.model.getEntities(1):
            gmsh.model.mesh.setTransfiniteCurve(curve, n + 1)
        for tag in surfaces:
            gmsh.model.mesh.setTransfiniteSurface(tag)
            if quads:
                gmsh.model.mesh.setRecombine(2, tag)
    elif quads:
        gmsh.option.setNumber("Mesh.Algorithm", _QUAD_ALGORITHM)
        gmsh.option.setNumber("Mesh.RecombineAll", 1)
        gmsh.option.setNumber("Mesh.RecombinationAlgorithm", 1)  # Blossom
        gmsh.option.setNumber("Mesh.SubdivisionAlgorithm", 1)  # all quadrilaterals
    gmsh.model.mesh.generate(2)
    return surfaces


class _Session:
    """A gmsh session on rank 0 (quiet), finalised on exit unless one was already open."""

    def __enter__(self) -> Any:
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


def surface(
    name: str, size: float = 0.1, *, quads: bool = False, structured: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The gmsh mesh of a shape as arrays.

    Args:
        name: A key of :data:`SHAPES`.
        size: Target edge length.
        quads: Recombine into quadrilaterals (every cell a quadrilateral).
        structured: A transfinite grid (the square only).

    Returns:
        ``(n, 3)`` points and ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals
        (only the vertices the cells use, numbered in gmsh's order).

    Raises:
        InputError: Unknown shape, a size that is not positive, or a
            recombination that left triangles.
    """
    k = 4 if quads else 3
    with _Session() as gmsh:
        surfaces = _build(name, size, quads=quads, structured=structured)
        tags, x, _ = gmsh.model.mesh.getNodes()
        blocks = [gmsh.model.mesh.getElements(2, tag) for tag in surfaces]
    nodes = []
    for types, _, block_nodes in blocks:
        for kind, data in zip(types, block_nodes, strict=True):
            corners = {2: 3, 3: 4}.get(int(kind))
            if corners != k:
                raise InputError(
                    f"gmsh meshed {name} with cells of type {int(kind)}, not only "
                    f"{'quadrilaterals' if quads else 'triangles'}"
                )
            nodes.append(data)
    points = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    cells = np.concatenate(nodes).astype(np.int64).reshape(-1, k)
    index = np.full(int(np.max(tags)) + 1, -1, dtype=np.int64)
    index[np.asarray(tags, dtype=np.int64)] = np.arange(len(tags))
    cells = index[cells]
    used = np.unique(cells)
    renumber = np.full(points.shape[0], -1, dtype=np.int64)
    renumber[used] = np.arange(used.size)
    return points[used], renumber[cells]


def dolfinx_mesh(
    name: str,
    size: float = 0.1,
    comm: MPI.Comm | None = None,
    *,
    ghosted: bool = True,
    quads: bool = False,
) -> dolfinx.mesh.Mesh:
    """The gmsh mesh of a shape as a distributed dolfinx mesh (collective).

    The mesh is ghosted across shared edges (``GhostMode.shared_facet``), as
    :mod:`qcfem.fenicsx` needs; ``ghosted=False`` gives dolfinx's default
    partitioning without ghosts (which :mod:`qcfem.fenicsx` copies).

    Args:
        name: A key of :data:`SHAPES`.
        size: Target edge length.
        comm: Communicator (default ``MPI.COMM_WORLD``).
        ghosted: Ghost cells across shared edges.
        quads: Recombine into quadrilaterals (as :func:`surface`).

    Returns:
        A :class:`dolfinx.mesh.Mesh` (triangles or quadrilaterals, gdim 3).
    """
    import dolfinx.io.gmsh
    import dolfinx.mesh
    from mpi4py import MPI

    from qcfem.mesh.surface import cell_partitioner
    from qcfem.parallel import run_on_root

    comm = MPI.COMM_WORLD if comm is None else comm
    mode = dolfinx.mesh.GhostMode.shared_facet if ghosted else dolfinx.mesh.GhostMode.none
    partitioner = cell_partitioner(mode)
    if comm.rank == 0:
        session = _Session()
        gmsh = session.__enter__()
    try:
        run_on_root(comm, _build, name, size, quads)
        data = dolfinx.io.gmsh.model_to_mesh(
            gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3, partitioner=partitioner
        )
    finally:
        if comm.rank == 0:
            session.__exit__()
    return data.mesh
