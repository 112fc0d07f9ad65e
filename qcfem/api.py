"""The public API: one function per operation, numpy in and out.

Every function takes a surface as a :class:`~qcfem.mesh.surface.SurfaceMesh`, a mesh
file name, or ``(points, cells)`` numpy arrays, and returns numpy arrays in
the input's vertex and cell order.  Beltrami coefficients are complex numbers,
one per cell, relative to the edge from the cell's first to its second vertex
as listed in the input.  Under MPI, arrays are given and returned on rank 0.

Gathering is asked for, never imposed: a surface given on rank 0 (arrays, or a
single-file mesh) gets its results gathered there by default; a distributed one
(an XDMF/HDF5 file read in parallel, :func:`qcfem.load`, or a dolfinx mesh) does
not, and with ``gather=False`` neither does the first kind.  A result that was not
gathered keeps its map on the ranks (:meth:`MapResult.local_image`,
:attr:`MapResult.local_mu`), measures its report with MPI reductions, and writes
``.xdmf`` or ``.bp`` from every rank (:meth:`MapResult.save`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI

from qcfem.errors import InputError, format_indices
from qcfem.forms import qc as qcforms
from qcfem.iteration.history import check_history_path
from qcfem.iteration.qc import IterationRecord, IterationResult, run_iteration
from qcfem.lsqc.beltrami import (
    BeltramiEvaluator,
    as_complex,
    as_pairs,
    cell_values,
    mu_from_input,
    mu_to_input,
    set_cell_values,
)
from qcfem.lsqc.boundary import BoundaryData, PrescribedBoundary
from qcfem.lsqc.linear import Destroyable
from qcfem.lsqc.problem import LSQCProblem
from qcfem.lsqc.structure import (
    QUADRATURE_DEGREE,
    NativeStructure,
    ReferenceStructure,
    kinv_expression,
)
from qcfem.mesh.surface import SurfaceMesh, create_surface_mesh, load
from qcfem.options import IterationOptions, SolverOptions, with_overrides
from qcfem.parallel import run_on_root
from qcfem.post.parallel_output import write_result
from qcfem.post.report import map_report
from qcfem.reports import MapReport

__all__ = [
    "MapResult",
    "as_surface",
    "beltrami_coefficient",
    "lsqc_map",
    "qc_distortion",
    "teichmuller_map",
]

Surface = SurfaceMesh | str | os.PathLike | np.ndarray | dolfinx.mesh.Mesh


def as_surface(
    surface: Surface, cells: np.ndarray | None = None, comm: MPI.Comm = MPI.COMM_WORLD
) -> SurfaceMesh:
    """A :class:`SurfaceMesh` from a surface mesh, a file name, or arrays.

    Args:
        surface: A SurfaceMesh (returned as is), a dolfinx mesh (checked by
            :func:`qcfem.fenicsx.surface_from_mesh`: ghosted across shared edges), a
            mesh file (:func:`qcfem.load`), or ``(n, 3)`` points (with ``cells``) on
            rank 0.
        cells: ``(m, 3)`` cells when ``surface`` is an array.
        comm: Communicator for a new mesh.
    """
    if isinstance(surface, SurfaceMesh):
        return surface
    if isinstance(surface, dolfinx.mesh.Mesh):
        from qcfem.fenicsx import surface_from_mesh

        return surface_from_mesh(surface)
    if isinstance(surface, str | os.PathLike):
        return load(surface, comm)
    return create_surface_mesh(surface, cells, comm)


@dataclass
class MapResult(Destroyable):
    """A computed map.

    Attributes:
        points: ``(n, 3)`` mapped positions in input vertex order (rank 0;
            ``None`` everywhere when not gathered, see the module docstring).
        mu: ``(m,)`` complex Beltrami coefficient of the map, per input cell
            (rank 0; ``None`` everywhere when not gathered).
        report: Figures of the map (:class:`qcfem.reports.MapReport`), on
            every rank.
        history: Per-iteration records (Teichmüller maps).
        problem: The LSQC problem, reusable for further solves.  It holds
            PETSc objects until ``result.destroy()`` (or
            ``result.problem.destroy()``), or the end of a ``with`` block:
            ``with qcfem.lsqc_map(...) as result: ...``.
        local_mu: ``(num_local_cells,)`` complex, the coefficient on this rank's
            cells (owned and ghost), relative to each cell's first edge in
            dolfinx's vertex order (every rank).
    """

    points: np.ndarray | None
    mu: np.ndarray | None
    report: MapReport
    problem: LSQCProblem
    history: list[IterationRecord] = field(default_factory=list)
    local_mu: np.ndarray | None = None

    def local_image(self) -> np.ndarray:
        """``(num_local_nodes, 3)`` the map at this rank's geometry nodes (every rank)."""
        return self.problem.local_image()

    @property
    def surface(self) -> SurfaceMesh:
        """The source surface."""
        return self.problem.surface

    def save(self, path: str | os.PathLike[str]) -> list[Path]:
        """Write the mapped mesh with every field ``qcfem map`` writes (collective).

        Cell data ``mu_re``, ``mu_im``, ``mu_abs``, ``K``, ``stretch``,
        ``min_angle``, ``max_angle``, ``quality`` and point data ``source``,
        ``displacement`` (:func:`qcfem.post.output.write_map`).  ``.bp``, and
        ``.xdmf`` of a distributed surface or of a result not gathered, from every rank
        (:func:`qcfem.post.parallel_output.write_distributed`: HDF5 or ADIOS2, in
        dolfinx's order); the other formats by rank 0 in the input's vertex and
        cell order (in the file for ``.vtu``, ``.vtk``, ``.xdmf``, ``.msh``, in a
        sidecar ``.npz`` for the others), gathering first if need be; rank 0's
        errors are raised on every rank.

        Returns:
            The files written (every rank).

        Raises:
            MeshError: The file could not be written.
        """
        return write_result(
            path, self.surface, self.local_image(), self.local_mu, self.points, self.mu
        )

    def destroy(self) -> None:
        """Free the PETSc objects of :attr:`problem` (collective; idempotent)."""
        self.problem.destroy()


def map_result(
    problem: LSQCProblem,
    method: str,
    t0: float,
    iteration: IterationResult | None = None,
    gather: bool | None = None,
) -> MapResult:
    """The result of the solved ``problem``: map and ``mu``, gathered in input order
    if ``gather`` (default: if the surface came from rank 0), and the report."""
    # the solves are done: the report's figures need the map, not the factor
    problem.system.release()
    surface = problem.surface
    beltrami = BeltramiEvaluator(problem.f, problem.kinv, problem.W)
    mu_local = as_complex(cell_values(beltrami.compute()))
    image = mu = None
    gathered = surface.has_input if gather is None else gather
    if gathered:
        image, mu = problem.image(), mu_to_input(surface, mu_local)
    seconds = time.perf_counter() - t0
    if gathered and surface.has_input:  # measured on rank 0, with the input
        report = map_report(problem, image, mu, method, seconds, iteration)
    else:  # by MPI reductions: no input on rank 0, or nothing gathered
        report = map_report(problem, None, None, method, seconds, iteration, local_mu=mu_local)
    history = iteration.history if iteration is not None else []
    return MapResult(image, mu, report, problem, history, mu_local)


def lsqc_map(
    surface: Surface,
    cells: np.ndarray | None = None,
    *,
    mu: np.ndarray | None = None,
    target: np.ndarray | None = None,
    fixed: np.ndarray | None = None,
    constraint: str = "none",
    structure: ReferenceStructure | None = None,
    solver: SolverOptions | None = None,
    gather: bool | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> MapResult:
    """The least-squares quasiconformal map for a Beltrami coefficient (Algorithm 1).

    Args:
        surface: Source surface (SurfaceMesh, file name, or points).
        cells: Cells, when ``surface`` is an array of points.
        mu: ``(m,)`` complex per input cell; default 0 (least-squares
            conformal map).
        target: ``(n, 3)`` positions giving the prescribed coordinates.
        fixed: ``(n, 3)`` or ``(n,)`` bool, prescribed coordinates; default all
            coordinates of boundary vertices.
        constraint: ``"none"``, ``"normal"`` (Section 4.1) or ``"area"`` (4.2).
        structure: Reference conformal structure; default native.
        solver: The linear solves (:class:`qcfem.options.SolverOptions`: the
            strategy, its reuse policy, PETSc options and the normal
            constraint's ``eps``); default ``SolverOptions()``.
        gather: Gather ``points`` and ``mu`` on rank 0; default: if the surface
            was given on rank 0 (module docstring).
        comm: Communicator, when a new mesh is made.

    Returns:
        The map, its Beltrami coefficient and report.
    """
    t0 = time.perf_counter()
    problem = map_problem(
        as_surface(surface, cells, comm), structure, constraint, fixed, target, solver
    )
    with _destroyed_on_error(problem):
        mine = local_mu(problem.surface, mu)
        if mine is not None:
            problem.set_mu(mine)
        problem.solve()
        result = map_result(problem, "lsqc", t0, gather=gather)
        assert result.local_mu is not None  # map_result sets it
        _check_defined_everywhere(problem.surface, result.local_mu, result.mu)
        return result


def map_problem(
    surface: SurfaceMesh,
    structure: ReferenceStructure | None,
    constraint: str,
    fixed: np.ndarray | None,
    target: np.ndarray | None,
    solver: SolverOptions | None,
    slide: bool = False,
) -> LSQCProblem:
    """The LSQC problem of the numpy API: rank-0 ``fixed`` and ``target`` arrays
    (``slide``: see :class:`qcfem.lsqc.problem.LSQCProblem`).

    A surface without input on rank 0 (read in parallel, a dolfinx mesh) keeps its
    boundary vertices where they are (:class:`qcfem.fenicsx.FunctionBoundary`);
    arrays for it are an InputError.
    """
    boundary: BoundaryData = PrescribedBoundary(fixed, target)
    if not surface.has_input:
        from qcfem.fenicsx import FunctionBoundary

        given = [name for name, a in (("fixed", fixed), ("target", target)) if a is not None]
        if surface.comm.allreduce(len(given), op=MPI.MAX):
            raise InputError(
                f"{' and '.join(given) or 'fixed or target'}: {surface.name} is distributed "
                "(read in parallel, or a dolfinx mesh), with no rank holding its vertex order; "
                "give the boundary data as a dolfinx Function or callable to "
                "qcfem.fenicsx.lsqc_map_functions or teichmuller_map_functions"
            )
        boundary = FunctionBoundary()
    return LSQCProblem(
        surface, structure, constraint=constraint, boundary=boundary, solver=solver, slide=slide
    )


def local_mu(surface: SurfaceMesh, mu: np.ndarray | None) -> np.ndarray | None:
    """A user's ``mu`` given on rank 0 (checked), for the local cells; ``None`` if not given."""
    comm = surface.comm
    if comm.bcast(mu is not None if comm.rank == 0 else None, root=0):
        return _checked_mu(surface, mu)
    return None


@contextmanager
def _destroyed_on_error(problem: LSQCProblem) -> Iterator[LSQCProblem]:
    """Destroy ``problem`` if the block raises (a result keeps it alive otherwise)."""
    try:
        yield problem
    except BaseException:
        problem.destroy()
        raise


def _checked_mu(surface: SurfaceMesh, mu: np.ndarray | None) -> np.ndarray:
    """Check a user's ``mu`` on rank 0; return it for the local cells."""

    def check() -> np.ndarray:
        m = np.asarray(mu)
        if m.shape != (surface.num_input_cells,):
            raise InputError(
                f"mu must have one complex value per cell ({surface.num_input_cells}) for "
                f"{surface.name}, got shape {m.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(m) | (np.abs(m) >= 1.0))
        if bad.size:
            raise InputError(
                f"mu of cells {format_indices(bad)} is not finite or has |mu| >= 1 (a Beltrami "
                "coefficient has |mu| < 1)"
            )
        return m.astype(np.complex128)

    return mu_from_input(surface, run_on_root(surface.comm, check))


def teichmuller_map(
    surface: Surface,
    cells: np.ndarray | None = None,
    *,
    target: np.ndarray | None = None,
    fixed: np.ndarray | None = None,
    constraint: str = "none",
    structure: ReferenceStructure | None = None,
    mu0: np.ndarray | None = None,
    iteration: IterationOptions | None = None,
    solver: SolverOptions | None = None,
    callback: Callable[[IterationRecord], None] | None = None,
    history_file: str | os.PathLike | None = None,
    gather: bool | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
    **overrides: object,
) -> MapResult:
    """A Teichmüller-type map by the quaternionic QC Iteration (Algorithm 2).

    Arguments as :func:`lsqc_map`, and:

    Args:
        mu0: Starting coefficient ``(m,)`` per input cell (rank 0), as ``mu``
            of :func:`lsqc_map`; default 0 (the paper's start).
        iteration: The QC Iteration's options
            (:class:`qcfem.options.IterationOptions`: ``max_iter``, the stop
            rule's ``tol`` and ``window``, ``clip``, ``area_weighted``,
            ``anderson``, ...); default ``IterationOptions()``.
        callback: Called after each iteration with its record (all ranks).
        history_file: Write every iterate (displacement, ``|mu|``, K, folds)
            as a time series to this ``.xdmf`` or ``.bp`` file
            (:class:`qcfem.iteration.history.HistoryWriter`), for ParaView.
        overrides: Fields of :class:`~qcfem.options.IterationOptions` replacing
            those of ``iteration``: ``teichmuller_map(P, C, target=T,
            max_iter=1000)``.

    Raises:
        InputError: For a keyword that is not an iteration option.
    """
    t0 = time.perf_counter()
    options = with_overrides(iteration or IterationOptions(), overrides)
    if history_file is not None:
        history_file = check_history_path(history_file)
    problem = map_problem(
        as_surface(surface, cells, comm), structure, constraint, fixed, target, solver
    )
    with _destroyed_on_error(problem):
        problem.boundary.check_unfolded(problem.surface)
        start = local_mu(problem.surface, mu0)
        outcome = run_iteration(
            problem, start, options, callback=callback, history_file=history_file
        )
        return map_result(problem, "teichmuller", t0, outcome, gather=gather)


def _map_functions(
    surface: SurfaceMesh,
    structure: ReferenceStructure | None,
    image: np.ndarray | None,
    nodes: np.ndarray | None = None,
) -> tuple[dolfinx.fem.Function, ufl.core.expr.Expr]:
    """The P1 (Q1) map to ``image`` (rank 0, input order), or to ``nodes`` (every rank: the
    ``(num_local_nodes, 3)`` positions of its geometry nodes, owned and ghost), and the
    structure's ``K^-1`` (:func:`qcfem.lsqc.structure.kinv_expression`: DG0 on triangles,
    varying on quadrilaterals).

    Raises:
        InputError: When ``image`` does not have one position per vertex or a
            position of a vertex in a cell is not finite.
    """
    if nodes is None:
        image = run_on_root(surface.comm, _checked_image, surface, image)
    frames = (structure or NativeStructure()).frames(surface)
    kinv, _ = kinv_expression(surface, frames)
    V = surface.p1_space((3,))
    f = dolfinx.fem.Function(V, name="f")
    if nodes is not None:
        values = f.x.array.reshape(-1, 3)
        geometry_dofs = surface.mesh.geometry.dofmaps[0]
        values[V.dofmap.list] = np.asarray(nodes, dtype=np.float64)[geometry_dofs]
    else:
        f.x.array[:] = np.asarray(surface.local_vertex_values(V, image), dtype=np.float64).ravel()
    f.x.scatter_forward()
    return f, kinv


def _checked_image(surface: SurfaceMesh, image: np.ndarray | None) -> np.ndarray:
    """A user's mapped positions, checked on rank 0: ``(n, 3)``, finite where used."""
    n = surface.num_input_vertices
    try:
        array = np.asarray(image, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(
            f"image must be an array of shape ({n}, 3) (one position per vertex of "
            f"{surface.name}), got {type(image).__name__}"
        ) from None
    if array.shape != (n, 3):
        raise InputError(
            f"image must have shape ({n}, 3) (one position per vertex of {surface.name}), "
            f"got {array.shape}"
        )
    used = surface.source.used if surface.source is not None else True  # else all rows
    bad = np.flatnonzero(used & ~np.all(np.isfinite(array), axis=1))
    if bad.size:
        raise InputError(f"image positions of vertices {format_indices(bad)} are not finite")
    return array


def _check_defined(mu: np.ndarray) -> None:
    """InputError naming the cells whose Beltrami coefficient is not a number."""
    bad = np.flatnonzero(~np.isfinite(mu))
    if bad.size:
        raise InputError(
            f"the image of cells {format_indices(bad)} is degenerate (|v+| = 0: collapsed "
            "to a point, or mapped anticonformally onto its own plane), so their Beltrami "
            "coefficient is undefined"
        )


def _check_defined_everywhere(
    surface: SurfaceMesh, mu_local: np.ndarray, mu: np.ndarray | None
) -> None:
    """:func:`_check_defined` of a map's coefficient (collective): naming the cells when
    it is gathered on rank 0 (``mu``), else counting them."""
    n = surface.num_owned_cells
    count = surface.comm.allreduce(int((~np.isfinite(mu_local[:n])).sum()), op=MPI.SUM)
    if count == 0:
        return
    if surface.comm.bcast(mu is not None if surface.comm.rank == 0 else None, root=0):
        run_on_root(surface.comm, _check_defined, mu)
    raise InputError(
        f"the image of {count} cells is degenerate (|v+| = 0: collapsed to a point), so "
        "their Beltrami coefficient is undefined"
    )


def beltrami_coefficient(
    surface: Surface,
    cells: np.ndarray | None = None,
    *,
    image: np.ndarray | None,
    structure: ReferenceStructure | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> np.ndarray | None:
    """The Beltrami coefficient of the map taking the surface to ``image`` (Algorithm 3).

    Args:
        surface: Source surface (SurfaceMesh, file name, or points).
        cells: Cells, when ``surface`` is an array of points.
        image: ``(n, 3)`` mapped positions, same vertices (rank 0).
        structure: Reference structure; default native.

    Returns:
        ``(m,)`` complex per input cell (rank 0; ``None`` elsewhere).

    Raises:
        InputError: When ``image`` has the wrong shape, non-finite positions
            (naming the vertices), or cells where the coefficient is undefined
            (``|v+| = 0``, e.g. a cell collapsed to a point; naming the cells).
    """
    s = as_surface(surface, cells, comm)
    gathered = mu_to_input(s, local_beltrami(s, image, structure))
    run_on_root(s.comm, _check_defined, gathered)
    return gathered


def local_beltrami(
    surface: SurfaceMesh,
    image: np.ndarray | None,
    structure: ReferenceStructure | None,
    *,
    nodes: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`beltrami_coefficient` on this rank's cells, not gathered: ``(num_local_cells,)``
    complex, relative to each cell's first edge in dolfinx's vertex order (collective;
    ``image`` on rank 0, input order; or ``nodes``, the positions of this rank's geometry
    nodes, owned and ghost)."""
    f, kinv = _map_functions(surface, structure, image, nodes)
    return as_complex(cell_values(BeltramiEvaluator(f, kinv, surface.dg0_space((2,))).compute()))


def qc_distortion(
    surface: Surface,
    cells: np.ndarray | None = None,
    *,
    image: np.ndarray,
    mu: np.ndarray | None = None,
    structure: ReferenceStructure | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> float:
    """``QC_mu(f)`` of the map taking the surface to ``image`` (Section 4.3).

    Args:
        image: ``(n, 3)`` mapped positions (rank 0).
        mu: ``(m,)`` complex per input cell (rank 0); default 0.

    Raises:
        InputError: When ``image`` has the wrong shape or non-finite positions
            (naming the vertices).  A collapsed image is not an error: its
            ``QC_mu`` is finite (``0`` for cells collapsed to a point).
    """
    s = as_surface(surface, cells, comm)
    f, kinv = _map_functions(s, structure, image)
    m = dolfinx.fem.Function(s.dg0_space((2,)))
    mine = local_mu(s, mu)
    if mine is not None:
        set_cell_values(m, as_pairs(mine))
    dx = ufl.Measure(
        "dx", domain=s.mesh, metadata={"quadrature_degree": QUADRATURE_DEGREE[s.cell_type]}
    )
    form = dolfinx.fem.form(qcforms.qc_distortion(f, m, kinv, dx))
    return float(s.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM))
