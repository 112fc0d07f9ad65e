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

Requirements on the mesh: triangles, geometric dimension 3, affine (P1)
geometry, consistently oriented, and **ghosted across shared edges** (the
phase smoothing of the QC Iteration needs both cells of every edge of an
owned cell on the same rank).  Create it with::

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

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import dolfinx.fem
import dolfinx.la
import dolfinx.mesh
import numpy as np
from mpi4py import MPI

from qcfem.beltrami import BeltramiEvaluator, as_complex, cell_values, set_cell_values
from qcfem.errors import InputError
from qcfem.iteration import IterationRecord, QCIteration
from qcfem.mesh import SurfaceMesh
from qcfem.output import dilatation, stretch_vectors
from qcfem.problem import DEFAULT_EPS, LSQCProblem
from qcfem.structure import ReferenceStructure

__all__ = [
    "DolfinxSurface",
    "MapFunctions",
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


@dataclass
class DolfinxSurface(SurfaceMesh):
    """A :class:`SurfaceMesh` made from an existing distributed dolfinx mesh.

    Its "input" numbering is dolfinx's global numbering of cells and geometry
    nodes; nothing of it is held on rank 0 (``source`` is ``None``).  Made by
    :func:`surface_from_mesh`.

    Attributes:
        boundary_edges: Local indices of the edges on the surface's boundary
            (owned and ghost).
        closed: Whether the surface has no boundary (all ranks).
    """

    boundary_edges: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    closed: bool = False

    @property
    def is_closed(self) -> bool:
        """Whether the surface has no boundary."""
        return self.closed

    @cached_property
    def cell_input_index(self) -> np.ndarray:
        """Global index of each local cell (owned and ghost)."""
        imap = self.mesh.topology.index_map(2)
        return np.asarray(
            imap.local_to_global(np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)),
            dtype=np.int64,
        )

    @cached_property
    def node_input_index(self) -> np.ndarray:
        """Global index of each local geometry node."""
        imap = self.mesh.geometry.index_map()
        return np.asarray(
            imap.local_to_global(np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)),
            dtype=np.int64,
        )

    @cached_property
    def local_flipped(self) -> np.ndarray:
        """No cell is reoriented: a dolfinx mesh must be consistently oriented."""
        return np.zeros(self.cell_input_index.size, dtype=bool)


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


def surface_from_mesh(mesh: dolfinx.mesh.Mesh, name: str = "mesh") -> DolfinxSurface:
    """Check a distributed dolfinx mesh and wrap it as a :class:`DolfinxSurface` (collective).

    Args:
        mesh: Triangle mesh, gdim 3, P1 geometry, consistently oriented,
            ghosted across shared edges (see the module docstring).
        name: A name for messages.

    Raises:
        InputError: On every rank, naming what is wrong (wrong cell type or
            dimension, no ghost cells across shared edges, non-manifold or
            inconsistently oriented edges, degenerate cells).
    """
    comm = mesh.comm
    topology = mesh.topology
    if topology.dim != 2 or mesh.geometry.dim != 3:
        raise InputError(
            f"{name}: a surface mesh has topological dimension 2 and geometric dimension 3, "
            f"got {topology.dim} and {mesh.geometry.dim}"
        )
    if topology.cell_type != dolfinx.mesh.CellType.triangle:
        raise InputError(f"{name}: qcfem solves on triangle meshes, got {topology.cell_type.name}")
    if mesh.geometry.cmaps[0].degree != 1:
        raise InputError(
            f"{name}: the geometry must be affine (P1), got degree {mesh.geometry.cmaps[0].degree}"
        )
    topology.create_connectivity(2, 1)
    topology.create_connectivity(1, 2)
    topology.create_connectivity(2, 0)
    cells_imap = topology.index_map(2)
    num_owned = cells_imap.size_local
    cell_edges = np.asarray(topology.connectivity(2, 1).array, dtype=np.int64).reshape(-1, 3)
    num_edges = topology.index_map(1).size_local + topology.index_map(1).num_ghosts
    local_count = np.bincount(cell_edges.ravel(), minlength=num_edges)
    global_count = _global_edge_counts(mesh, cell_edges)
    owned_edges = np.unique(cell_edges[:num_owned])

    def fail_everywhere(local_bad: int, message: str) -> None:
        if comm.allreduce(int(local_bad), op=MPI.SUM):
            raise InputError(f"{name}: {message}")

    fail_everywhere(
        np.count_nonzero(global_count[owned_edges] > 2),
        "non-manifold edges (more than two cells at an edge)",
    )
    fail_everywhere(
        np.count_nonzero(local_count[owned_edges] < global_count[owned_edges]),
        f"the mesh is not ghosted across shared edges; {_GHOST_ADVICE}",
    )
    # Orientation: the two cells at an interior edge traverse it in opposite directions.
    c2v = np.asarray(topology.connectivity(2, 0).array, dtype=np.int32).reshape(-1, 3)
    vglobal = np.asarray(topology.index_map(0).local_to_global(c2v.ravel())).reshape(-1, 3)
    # edge i of a triangle is opposite vertex i: (1, 2), (2, 0), (0, 1) in traversal order
    start, stop = vglobal[:, [1, 2, 0]], vglobal[:, [2, 0, 1]]
    sign = np.where(start < stop, 1, -1)
    total = np.bincount(cell_edges.ravel(), weights=sign.ravel(), minlength=num_edges)
    interior = owned_edges[global_count[owned_edges] == 2]
    fail_everywhere(
        np.count_nonzero(total[interior] != 0),
        "cells are not consistently oriented (two cells traverse a shared edge in the same "
        "direction); reorient them, e.g. with gmsh.model.mesh.reverse on the offending surfaces",
    )
    x = mesh.geometry.x[mesh.geometry.dofmaps[0]]
    area2 = np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    fail_everywhere(np.count_nonzero(area2[:num_owned] <= 0), "degenerate (zero-area) cells")

    boundary_edges = np.flatnonzero(global_count == 1).astype(np.int32)
    closed = comm.allreduce(np.count_nonzero(global_count[owned_edges] == 1), op=MPI.SUM) == 0
    num_nodes = mesh.geometry.index_map().size_global
    return DolfinxSurface(
        mesh=mesh,
        num_input_vertices=num_nodes,
        num_input_cells=cells_imap.size_global,
        cell_type="triangle",
        flipped=np.zeros(0, dtype=bool),
        boundary_vertices=np.zeros(0, dtype=bool),
        used_vertices=np.zeros(0, dtype=np.int64),
        source=None,
        name=name,
        summary={"closed": closed},
        boundary_edges=boundary_edges,
        closed=closed,
    )


class _FunctionBoundaryProblem(LSQCProblem):
    """An :class:`LSQCProblem` whose boundary data are distributed, not rank-0 arrays."""

    def __init__(
        self,
        surface: DolfinxSurface,
        boundary: Boundary | None,
        marker: Marker | None,
        **kwargs: object,
    ) -> None:
        self._boundary, self._marker, self._pin = boundary, marker, None
        super().__init__(surface, **kwargs)
        self.pinned = self._pin is not None

    def _local_fixed(self, V: dolfinx.fem.FunctionSpace) -> np.ndarray:
        """``(num_local_dofs, 3)`` bool: the prescribed coordinates of the local dofs."""
        coords = V.tabulate_dof_coordinates()
        fixed = np.zeros((coords.shape[0], 3), dtype=bool)
        if self._marker is not None:
            marked = np.asarray(self._marker(coords.T), dtype=bool)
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
            dofs = dolfinx.fem.locate_dofs_topological(V, 1, self.surface.boundary_edges)
            fixed[dofs] = True
        if self._pin is not None:
            fixed[np.all(coords == self._pin, axis=1)] = True
        return fixed

    def _boundary_input(self, fixed: None, target: None) -> tuple[None, None, int]:
        comm = self.surface.comm
        V = self.surface.p1_space((3,))
        n = V.dofmap.index_map.size_local
        num_fixed = comm.allreduce(int(self._local_fixed(V)[:n].sum()), op=MPI.SUM)
        if num_fixed == 0 and (self.constraint == "area" or not self.surface.is_closed):
            if self.constraint != "none":  # Remark 4.2: fix one vertex
                first = V.tabulate_dof_coordinates()[0] if comm.rank == 0 and n else None
                self._pin = comm.bcast(first, root=0)
                num_fixed = 3
        return None, None, num_fixed

    def _local_boundary(self, fixed: None, target: None) -> tuple[np.ndarray, np.ndarray]:
        local_fixed = self._local_fixed(self.V)
        source = self.V.tabulate_dof_coordinates()
        g = dolfinx.fem.Function(self.V)
        if self._boundary is None:
            g.x.array[:] = source.ravel()
        else:
            g.interpolate(self._boundary)
            g.x.scatter_forward()
        values = g.x.array.reshape(-1, 3)
        bad = local_fixed & ~np.isfinite(values)
        if self.surface.comm.allreduce(int(bad.sum()), op=MPI.SUM):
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
            (:func:`qcfem.output.stretch_vectors`).
        problem: The LSQC problem, reusable for further solves.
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
    history: list[IterationRecord] = field(default_factory=list)
    stop_reason: str | None = None


def _problem(
    mesh: dolfinx.mesh.Mesh | DolfinxSurface,
    boundary: Boundary | None,
    fixed: Marker | None,
    structure: ReferenceStructure | None,
    constraint: str,
    eps: float,
    petsc_options: dict | None,
) -> _FunctionBoundaryProblem:
    surface = mesh if isinstance(mesh, DolfinxSurface) else surface_from_mesh(mesh)
    return _FunctionBoundaryProblem(
        surface,
        boundary,
        fixed,
        structure=structure,
        constraint=constraint,
        eps=eps,
        petsc_options=petsc_options,
    )


def _functions(problem: LSQCProblem, **extra: object) -> MapFunctions:
    """The result Functions of a solved problem."""
    surface = problem.surface
    f = problem.f
    image = dolfinx.fem.Function(problem.V, name="map")
    image.x.array[:] = f.x.array
    displacement = dolfinx.fem.Function(problem.V, name="displacement")
    displacement.x.array[:] = f.x.array - problem.x.x.array
    mu = dolfinx.fem.Function(problem.W, name="mu")
    mu.x.array[:] = BeltramiEvaluator(f, problem.kinv, problem.W).compute().x.array
    values = as_complex(cell_values(mu))
    scalars = {}
    for key, data in (("mu_abs", np.abs(values)), ("K", dilatation(values))):
        scalars[key] = dolfinx.fem.Function(surface.dg0_space(), name=key)
        set_cell_values(scalars[key], data[:, None])
    dofs = problem.V.dofmap.list
    k = dofs.shape[1]
    source = surface.local_cell_points().reshape(-1, 3)
    mapped = f.x.array.reshape(-1, 3)[dofs].reshape(-1, 3)
    stretch = dolfinx.fem.Function(surface.dg0_space((3,)), name="stretch")
    set_cell_values(
        stretch, stretch_vectors(source, mapped, np.arange(source.shape[0]).reshape(-1, k))
    )
    return MapFunctions(
        image, displacement, mu, scalars["mu_abs"], scalars["K"], stretch, problem, **extra
    )


def lsqc_map_functions(
    mesh: dolfinx.mesh.Mesh | DolfinxSurface,
    boundary: Boundary | None = None,
    *,
    mu: dolfinx.fem.Function | None = None,
    fixed: Marker | None = None,
    constraint: str = "none",
    structure: ReferenceStructure | None = None,
    eps: float = DEFAULT_EPS,
    petsc_options: dict | None = None,
) -> MapFunctions:
    """The least-squares quasiconformal map of a distributed dolfinx mesh (Algorithm 1).

    Args:
        mesh: The source surface (see the module docstring), or a
            :class:`DolfinxSurface` of it (to check it once for many maps).
        boundary: Positions for the prescribed coordinates: a Function
            (interpolated into P1 vectors) or a callable ``x -> (3, N)``;
            default the source positions.
        mu: Beltrami coefficient, a Function interpolable into DG0 2-vectors
            (frame of the module docstring); default 0.
        fixed: Which coordinates are prescribed: ``x -> (N,)`` bool (all
            three coordinates of the marked vertices) or ``(3, N)``; default
            all coordinates of the boundary vertices.
        constraint, structure, eps, petsc_options: As
            :func:`qcfem.lsqc_map`.

    Returns:
        The map and its coefficient as Functions on ``mesh``.

    Raises:
        InputError: On every rank: a mesh qcfem cannot use, nothing
            prescribed on a surface without a constraint, ``|mu| >= 1``.
    """
    problem = _problem(mesh, boundary, fixed, structure, constraint, eps, petsc_options)
    if mu is not None:
        values = dolfinx.fem.Function(problem.W)
        values.interpolate(mu)
        values.x.scatter_forward()
        problem.set_mu(as_complex(cell_values(values)))
    problem.solve()
    return _functions(problem)


def teichmuller_map_functions(
    mesh: dolfinx.mesh.Mesh | DolfinxSurface,
    boundary: Boundary | None = None,
    *,
    fixed: Marker | None = None,
    constraint: str = "none",
    structure: ReferenceStructure | None = None,
    max_iter: int = 200,
    tol: float = 5e-3,
    window: int = 5,
    clip: bool = False,
    area_weighted: bool = False,
    eps: float = DEFAULT_EPS,
    petsc_options: dict | None = None,
    callback: Callable[[IterationRecord], None] | None = None,
) -> MapFunctions:
    """A Teichmüller-type map of a distributed dolfinx mesh by the QC Iteration.

    Arguments as :func:`lsqc_map_functions` and :func:`qcfem.teichmuller_map`.

    Returns:
        The best iterate and its coefficient as Functions on ``mesh``, with
        the iteration history and stop reason.
    """
    problem = _problem(mesh, boundary, fixed, structure, constraint, eps, petsc_options)
    outcome = QCIteration(
        problem,
        max_iter=max_iter,
        tol=tol,
        window=window,
        clip=clip,
        area_weighted=area_weighted,
        callback=callback,
    ).run()
    return _functions(problem, history=outcome.history, stop_reason=outcome.reason)
