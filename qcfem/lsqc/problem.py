"""The least-squares quasiconformal solve (paper, Algorithm 1).

:class:`LSQCProblem` is built once per mesh, reference structure, boundary
set-up and constraint: the UFL forms are compiled and the PETSc matrix,
vectors and KSP are created once.  :meth:`LSQCProblem.solve` can then be
called for many Beltrami coefficients.

The constraints act on the displacement ``v = f - x`` from the source
positions ``x``; the unknown solved for is the map ``f`` itself, so that the
right-hand side does not depend on ``mu`` and is assembled once:

* ``constraint="none"``: ``a(f, phi) = 0``;
* ``constraint="normal"`` (Section 4.1): with a P1 multiplier ``rho``,
  ``[[K, B^T], [B, -eps_abs M]] [f, rho] = [0, B x]``, i.e.
  ``B v = eps_abs M rho``;
* ``constraint="area"`` (Section 4.2): with one global multiplier ``lambda``
  in a Real space, ``[[K, c^T], [c, 0]] [f, lambda] = [0, c(x)]``, i.e.
  ``int <grad x, grad v> dS = 0``.

Dirichlet data prescribe any subset of the three coordinates of any vertex
(``fixed``) to the positions ``target``.

Units.  ``K`` is scale-free, ``B`` and ``M`` scale like length^2 and ``c``
like length, so for the map of a mesh scaled by ``s`` to be the scaled map,
``eps_abs`` must scale like ``s^2``.  The ``eps`` a user gives is therefore
relative to the mean cell area ``h2 = area(M) / #cells`` of the source:
``eps_abs = eps * h2``.  (The mean cell area rather than the total area: the
regulariser ``eps_abs M`` then has the size of the grid-scale part of the
Schur complement ``B K^-1 B^T``, as in Brezzi-Pitkaranta stabilisation of
equal-order P1/P1 pairs, so it damps the multiplier's grid-scale oscillations
at every resolution while the constraint becomes exact under refinement.)
The default ``eps = 1e-3`` gives ``eps_abs`` near the paper's 1e-5 (Remark
4.1) on meshes with cells of area about 0.01, such as a unit-size torus with
1000 cells.  The blocks are assembled nondimensionalised,
``[[K, B^T / h2], [B / h2, -eps M / h2]]`` and ``c / sqrt(h2)``, with the
multiplier unknowns scaled to match (``rho = multiplier / h2``,
``lambda = multiplier / sqrt(h2)``): the matrix of a uniformly scaled mesh is
the same matrix, so the solver's null-pivot detection and residual check
behave the same at every scale.

Departures from the paper's Algorithm 1:

* Lines 10-11 (area constraint) add ``lambda_hat int g^ij phi_i phi_j`` to the
  QC block, the second variation of the area term at a current multiplier
  ``lambda_hat``.  The system here is linear in ``(f, lambda)`` and solved from
  ``lambda_hat = 0`` (the paper's line 9 initialises it so), where that term
  is zero; it is therefore dropped.
* The sign of the regularisation: ``-eps M`` instead of the printed ``+eps M``
  (``docs/conventions.md``, constraints).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TypedDict

import basix.ufl
import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI

from qcfem.errors import InputError, format_indices
from qcfem.forms import constraints as cforms
from qcfem.forms import qc as qcforms
from qcfem.geometry.metrics import ROUND_OFF, corner_normals, round_off_mu
from qcfem.lsqc.beltrami import set_cell_values
from qcfem.lsqc.boundary import BoundaryData, PrescribedBoundary
from qcfem.lsqc.linear import Destroyable, LinearSystem, SolverStats
from qcfem.lsqc.structure import (
    QUADRATURE_DEGREE,
    CellFrames,
    NativeStructure,
    ReferenceStructure,
    kinv_expression,
    set_kinv_values,
)
from qcfem.mesh.surface import SurfaceMesh
from qcfem.options import CONSTRAINTS, SolverOptions


@dataclass
class Timings:
    """Seconds spent in each phase, summed over calls.

    Attributes:
        solver: What the linear solves did (factorisations, Krylov iterations,
            retries; :class:`qcfem.lsqc.linear.SolverStats`): the problem's
            system's counters, not part of :meth:`as_dict`.
    """

    assemble: float = 0.0
    solve: float = 0.0
    beltrami: float = 0.0
    smooth: float = 0.0
    line_search: float = 0.0
    setup: float = 0.0
    solver: SolverStats = field(default_factory=SolverStats)

    def as_dict(self) -> dict[str, float]:
        """Phase timings with their total (set-up excluded from the total)."""
        d = {
            k: getattr(self, k) for k in ("assemble", "solve", "beltrami", "smooth", "line_search")
        }
        d["total"] = sum(d.values())
        return d


def mean_cell_area(surface: SurfaceMesh, dx: ufl.Measure) -> float:
    """Area of the surface divided by its number of cells (collective)."""
    mesh = surface.mesh
    form = dolfinx.fem.form(dolfinx.fem.Constant(mesh, 1.0) * dx)
    area = surface.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)
    return float(area) / mesh.topology.index_map(mesh.topology.dim).size_global


def _bounding_box_centre(comm: MPI.Comm, points: np.ndarray) -> np.ndarray:
    """The centre of the bounding box of every rank's ``points`` (collective)."""
    lo, hi = points.min(axis=0, initial=np.inf), points.max(axis=0, initial=-np.inf)
    comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
    comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
    centre = 0.5 * (lo + hi)
    return np.where(np.isfinite(centre), centre, 0.0)


#: The penalty of :class:`LSQCProblem`'s ``slide`` relative to the QC block: a free
#: boundary vertex leaves the tangent line of the boundary by about its inverse
#: times its move along it.
SLIDE_PENALTY = 1e4

#: Integrate at the vertices: the ``slide`` penalty couples each vertex with itself only.
_VERTEX_RULE = {"quadrature_rule": "vertex", "quadrature_degree": 1}


class _SystemSettings(TypedDict):
    """The keyword arguments of :class:`LinearSystem` that every constraint's system shares."""

    constant_rhs: bool
    solver: SolverOptions
    petsc_options_prefix: str | None


class LSQCProblem(Destroyable):
    """Least-squares quasiconformal maps of a surface for many Beltrami coefficients.

    Holds PETSc objects: free them with :meth:`destroy`, or use the problem
    as a context manager (``with LSQCProblem(surface) as problem: ...``).

    Args:
        surface: The source surface.
        structure: Reference conformal structure (default: native).
        constraint: ``"none"``, ``"normal"`` or ``"area"``.
        boundary: The prescribed coordinates and their values
            (:class:`qcfem.lsqc.boundary.BoundaryData`); default
            ``PrescribedBoundary()``: every coordinate of every boundary vertex,
            at its source position.
        solver: How the linear systems are solved
            (:class:`qcfem.options.SolverOptions`; default ``SolverOptions()``:
            ``"reuse"``, keep the last MUMPS factor as the preconditioner of CG,
            FGMRES with a constraint, :mod:`qcfem.lsqc.linear`), and ``eps``,
            the regularisation of the normal-constraint multiplier relative to
            the mean cell area of the source: the solve uses
            ``eps_abs = eps * area / #cells`` in ``B v = eps_abs M rho``, so the
            map does not depend on the units of the input; smaller keeps the
            image closer to the tangent planes of the source.
        petsc_options_prefix: PETSc options prefix for the solver.
        slide: Hold every boundary vertex that is not prescribed on the tangent
            line of the boundary through it: a penalty ``SLIDE_PENALTY`` times
            the QC block's scale on its displacement along the surface's outward
            conormal (:func:`qcfem.forms.constraints.boundary_slip`), so that a
            free boundary slides along itself instead of bulging out or in
            (``qcfem remesh --slide-boundary``).

    Attributes:
        boundary: The boundary data strategy.
        num_prescribed: Number of prescribed coordinates (the pinned vertex
            included).
        pinned: A vertex was prescribed because nothing was (Remark 4.2).
        eps: The relative regularisation as given.
        cell_area: Mean cell area ``h2`` of the source surface.
        eps_absolute: ``eps * cell_area``, the regularisation in the units of
            the input.
        centre: The centre of the source's bounding box.  The linear system's
            unknown is ``f - centre`` (its prescribed values and right-hand sides
            alike), so that its round-off floor (``100 eps |b|``,
            :mod:`qcfem.lsqc.linear`) is that of the shape, not of its distance
            from the origin: with ``slide`` the right-hand side holds the
            positions times the penalty, and a unit square 1e8 away remeshed
            3.4e-2 of its size apart.  :attr:`f` is absolute, its prescribed
            coordinates the given values bit for bit.
        multiplier: The multiplier unknown (``None`` without a constraint), in
            the scaled units of the assembled system: ``rho = multiplier / h2``
            (normal) and ``lambda = multiplier / sqrt(h2)`` (area).

    Raises:
        InputError: When nothing is prescribed and no constraint is chosen (the
            minimiser is not unique: on a closed surface it collapses to a
            point), or when the boundary data do not fit the surface.
    """

    def __init__(
        self,
        surface: SurfaceMesh,
        structure: ReferenceStructure | None = None,
        *,
        constraint: str = "none",
        boundary: BoundaryData | None = None,
        solver: SolverOptions | None = None,
        petsc_options_prefix: str | None = None,
        slide: bool = False,
    ) -> None:
        t0 = time.perf_counter()
        self.slide = bool(slide)
        if constraint not in CONSTRAINTS:
            raise InputError(
                f"constraint must be one of {', '.join(CONSTRAINTS)}, got {constraint!r}"
            )
        self.solver_options = solver if solver is not None else SolverOptions()
        self.eps = self.solver_options.eps
        self.surface = surface
        self.structure = structure or NativeStructure()
        self.constraint = constraint
        self.boundary = boundary if boundary is not None else PrescribedBoundary()
        self.timings = Timings()
        # P1 map: source positions x, displacement v, result f = x + v.
        self.V = surface.p1_space((3,))
        self.num_prescribed = self.boundary.prepare(surface, self.V)
        self.pinned = self._pin_if_needed()

        # Per-cell data of the structure: DG0 kinv.
        self.frames: CellFrames = self.structure.frames(surface)
        self.W = surface.dg0_space((2,))
        # DG0 K^-1 on triangles; on Q1 cells an expression varying in the cell
        self.kinv, self._reference_map = kinv_expression(surface, self.frames)
        self.mu = dolfinx.fem.Function(self.W, name="mu")
        self.x = dolfinx.fem.Function(self.V, name="x")
        self.x.interpolate(lambda X: X)
        # the linear system's unknown is f - centre (see _centred)
        self.centre = _bounding_box_centre(surface.comm, self.x.x.array.reshape(-1, 3))
        self._x_centred = dolfinx.fem.Function(self.V, name="x_centred")
        self._x_centred.x.array[:] = (self.x.x.array.reshape(-1, 3) - self.centre).ravel()
        self._f_centred = dolfinx.fem.Function(self.V, name="f_centred")
        self.v = dolfinx.fem.Function(self.V, name="v")
        self.f = dolfinx.fem.Function(self.V, name="f")
        self.dof_input = surface.dof_input_index(self.V)

        # P1 triangles: every integrand is constant per cell; Q1 cells need more.
        degree = QUADRATURE_DEGREE[surface.cell_type]
        self.dx = ufl.Measure("dx", domain=surface.mesh, metadata={"quadrature_degree": degree})
        # The constraint blocks pair two P1 functions: a one-point rule would make
        # the multiplier mass matrix singular.
        dx2 = ufl.Measure("dx", domain=surface.mesh, metadata={"quadrature_degree": degree + 1})
        bcs = self._create_bcs()
        self.cell_area = mean_cell_area(surface, self.dx)
        self.eps_absolute = self.eps * self.cell_area
        self.multiplier: dolfinx.fem.Function | None = None
        self.system = self._create_system(bcs, dx2, petsc_options_prefix)
        self.timings.solver = self.system.stats
        self.qc_form = dolfinx.fem.form(qcforms.qc_distortion(self.f, self.mu, self.kinv, self.dx))
        # squares of P1 functions: integrated exactly by the degree-2 rule
        self._normal_forms = [dolfinx.fem.form(g) for g in cforms.normal_residual(self.v, dx2)]
        self.timings.setup = time.perf_counter() - t0

    # -- set-up helpers ------------------------------------------------------------------
    def _pin_if_needed(self) -> bool:
        """With nothing prescribed: an error, or pin a vertex (Remark 4.2) when needed."""
        surface, constraint = self.surface, self.constraint
        if self.num_prescribed > 0:
            return False
        if constraint == "none":
            what = "closed surface" if surface.is_closed else "surface"
            raise InputError(
                f"{surface.name}: nothing is prescribed on this {what}, so the "
                "least-squares QC map is not unique (it collapses to a point); prescribe "
                "boundary coordinates or choose a constraint (normal or area)"
            )
        components = int(surface.summary.get("components", 1))
        if constraint == "area" and components > 1:
            raise InputError(
                f"{surface.name}: nothing is prescribed on its {components} separate "
                "components, and the area constraint keeps only their total area: how "
                "the area is shared among them (and where each one sits) is not "
                "determined; map each component on its own, prescribe a vertex on each, "
                "or use the normal constraint"
            )
        if constraint == "area" or not surface.is_closed:
            self.boundary.pin(surface, self.V)
            self.num_prescribed = 3
            return True
        return False

    def _create_system(
        self, bcs: list[dolfinx.fem.DirichletBC], dx2: ufl.Measure, prefix: str | None
    ) -> LinearSystem:
        """The linear system of the constraint (module docstring; dimensionless blocks)."""
        mesh, dx = self.surface.mesh, self.dx
        u, phi = ufl.TrialFunction(self.V), ufl.TestFunction(self.V)
        a = qcforms.qc_bilinear(u, phi, self.mu, self.kinv, dx)
        L = ufl.inner(dolfinx.fem.Constant(mesh, np.zeros(3)), phi) * dx
        if self.slide:
            nu = self._boundary_conormal()
            # K is dimensionless, the lumped boundary mass a length: divide by one
            ds = ufl.Measure("ds", domain=mesh, metadata=_VERTEX_RULE)
            penalty = dolfinx.fem.Constant(mesh, SLIDE_PENALTY / np.sqrt(self.cell_area))
            a = a + cforms.boundary_slip(u, phi, nu, ds, penalty)
            L = L + cforms.boundary_slip(self._x_centred, phi, nu, ds, penalty)
        common: _SystemSettings = {
            "constant_rhs": True,
            "solver": self.solver_options,
            "petsc_options_prefix": prefix,
        }
        if self.constraint == "none":
            return LinearSystem(a, L, self._f_centred, bcs, reference=self._x_centred, **common)
        if self.constraint == "normal":
            Q = self.surface.p1_space()
            # Dimensionless blocks (module docstring, "Units").
            scale = dolfinx.fem.Constant(mesh, 1.0 / self.cell_area)
            eps_scaled = dolfinx.fem.Constant(mesh, self.eps / self.cell_area)
            rho, psi = ufl.TrialFunction(Q), ufl.TestFunction(Q)
            a01 = cforms.normal_coupling(phi, rho, dx2, scale)
            a10 = cforms.normal_coupling(u, psi, dx2, scale)
            a11 = cforms.normal_regularisation(rho, psi, eps_scaled, dx2)
            L1 = cforms.normal_coupling(self._x_centred, psi, dx2, scale)
            self.multiplier = dolfinx.fem.Function(Q, name="rho")
        else:
            R = dolfinx.fem.functionspace(
                mesh, basix.ufl.real_element(mesh.basix_cell(), value_shape=())
            )
            scale = dolfinx.fem.Constant(mesh, 1.0 / np.sqrt(self.cell_area))
            lam, psi = ufl.TrialFunction(R), ufl.TestFunction(R)
            a01 = cforms.area_variation(phi, lam, dx, scale)
            a10 = cforms.area_variation(u, psi, dx, scale)
            a11 = None
            L1 = cforms.area_variation(self._x_centred, psi, dx, scale)
            self.multiplier = dolfinx.fem.Function(R, name="lambda")
        return LinearSystem(
            [[a, a01], [a10, a11]],
            [L, L1],
            [self._f_centred, self.multiplier],
            bcs,
            kind="mpi",
            # the identity map: its residual is translation invariant
            reference=[self._x_centred, dolfinx.fem.Function(self.multiplier.function_space)],
            varying_blocks=[(0, 0)],  # the constraint blocks do not depend on mu
            symmetric=True,
            **common,
        )

    def _boundary_conormal(self) -> dolfinx.fem.Function:
        """The unit outward conormal of the boundary at its vertices (a P1 field, 0
        inside): the sum of the adjacent boundary edges' ``int phi_i n ds``, normalised
        (collective)."""
        phi = ufl.TestFunction(self.V)
        n = ufl.FacetNormal(self.surface.mesh)
        b = dolfinx.fem.assemble_vector(dolfinx.fem.form(ufl.inner(n, phi) * ufl.ds))
        b.scatter_reverse(dolfinx.la.InsertMode.add)
        values = b.array.reshape(-1, 3)
        length = np.linalg.norm(values, axis=1, keepdims=True)
        nu = dolfinx.fem.Function(self.V, name="conormal")
        nu.x.array[:] = np.divide(
            values, length, out=np.zeros_like(values), where=length > 0
        ).ravel()
        nu.x.scatter_forward()
        return nu

    def _create_bcs(self) -> list[dolfinx.fem.DirichletBC]:
        """One Dirichlet condition per coordinate of the map ``f``."""
        local_fixed, local = self.boundary.local(self.surface, self.V)
        bcs, gs = [], []
        for i in range(3):
            Vi, collapsed = self.V.sub(i).collapse()
            parent = np.asarray(collapsed, dtype=np.int32).reshape(-1)
            # parent[j] is the unrolled dof (3 * block + i) of collapsed dof j.
            blocks = parent // 3
            sel = np.flatnonzero(local_fixed[blocks, i]).astype(np.int32)
            g = dolfinx.fem.Function(Vi)
            # the (V dofs, Vi dofs) pair of a sub-space condition; the stub takes one array
            dofs = [parent[sel], sel]
            bcs.append(dolfinx.fem.dirichletbc(g, dofs, self.V.sub(i)))  # type: ignore[arg-type]
            gs.append((g, blocks))
        self._bc_values = gs
        self._prescribed = local_fixed.ravel()
        self._set_local_bc_values(local)
        return bcs

    def _set_local_bc_values(self, local: np.ndarray) -> None:
        """Boundary values from ``(num_local_dofs, 3)`` values per local block dof (the
        system's are relative to :attr:`centre`; the map gets them as they are)."""
        self._prescribed_values = np.asarray(local, dtype=np.float64).ravel()[self._prescribed]
        for i, (g, blocks) in enumerate(self._bc_values):
            g.x.array[:] = local[blocks, i] - self.centre[i]

    def set_target(self, target: np.ndarray | None) -> None:
        """New prescribed positions (rank 0) for the same prescribed coordinates.

        Only the boundary values change; forms, matrix and solver are reused.

        Raises:
            InputError: When the boundary data take no rank-0 positions (see
                :meth:`qcfem.lsqc.boundary.BoundaryData.set_target`) or
                ``target`` does not fit.
        """
        self.boundary.set_target(self.surface, target)
        self._set_local_bc_values(self.boundary.local(self.surface, self.V)[1])

    # -- public API ----------------------------------------------------------------------
    def set_structure(self, structure: ReferenceStructure) -> None:
        """Map relative to another reference structure, with the same forms, matrices
        and solver (collective).

        The frames and ``K^{-1}`` are those of ``structure``, the solver starts again
        as a new problem's would (:meth:`~qcfem.lsqc.linear.LinearSystem.restart`),
        and :attr:`timings` are new: the results are those of
        ``LSQCProblem(surface, structure, ...)`` (to round-off, as of two problems
        built alike), without building it (the blends of a remesh,
        :mod:`qcfem.remeshing.driver`; at 1.28M cells building takes 12 s).
        """
        t0 = time.perf_counter()
        self.structure = structure
        self.frames = structure.frames(self.surface)
        set_kinv_values(self._reference_map, self.frames)
        self.system.restart()
        self.timings = Timings(solver=self.system.stats)
        self.timings.setup = time.perf_counter() - t0

    def set_mu(self, mu_local: np.ndarray) -> None:
        """Set the Beltrami coefficient from per-local-cell values.

        Args:
            mu_local: ``(num_local_cells,)`` complex or ``(num_local_cells, 2)``
                real values, relative to each cell's first edge in dolfinx's
                (reoriented) cell frame.

        Raises:
            InputError: When ``|mu| >= 1`` or ``mu`` is not finite on some cell
                (a Beltrami coefficient has ``|mu| < 1``); collective, raised on
                every rank, naming the input cells.
        """
        mu_local = np.asarray(mu_local)
        if np.iscomplexobj(mu_local) or mu_local.ndim == 1:
            mu_local = np.stack([mu_local.real, mu_local.imag], axis=1)
        n = self.surface.num_owned_cells
        modulus = np.hypot(mu_local[:n, 0], mu_local[:n, 1])
        bad = self.surface.cell_input_index[:n][~(modulus < 1.0)]
        bad = np.sort(np.concatenate(self.surface.comm.allgather(bad)))
        if bad.size:
            raise InputError(
                f"mu of cells {format_indices(bad)} is not finite or has |mu| >= 1 "
                "(a Beltrami coefficient has |mu| < 1)"
            )
        set_cell_values(self.mu, mu_local)
        self.mu.x.scatter_forward()

    def solve(self) -> dolfinx.fem.Function:
        """Solve for the least-squares QC map with the current ``mu``.

        Returns:
            The map ``f`` (a P1 vector function; ``f = x + v``).

        Raises:
            SolverError: When the linear solve fails.
        """
        t0 = time.perf_counter()
        self.system.assemble()
        t1 = time.perf_counter()
        self.system.solve()
        t2 = time.perf_counter()
        self._uncentre()
        self.timings.assemble += t1 - t0
        self.timings.solve += t2 - t1
        return self.f

    def _uncentre(self) -> None:
        """``f`` from the system's ``f - centre``, the prescribed coordinates exactly
        (bit for bit, not to the round-off of the centring), and ``v = f - x``."""
        f = self.f.x.array
        f.reshape(-1, 3)[:] = self._f_centred.x.array.reshape(-1, 3) + self.centre
        f[self._prescribed] = self._prescribed_values
        self.v.x.array[:] = f - self.x.x.array

    def data_magnitude(self) -> float:
        """The largest coordinate magnitude of the source and of the prescribed
        values, over all ranks: the ``X`` of :func:`qcfem.geometry.metrics.round_off_mu`."""
        values = [self.x.x.array, self._prescribed_values]
        local = max(float(np.abs(v).max(initial=0.0)) for v in values)
        return float(self.surface.comm.allreduce(local, op=MPI.MAX))

    def round_off_level(self) -> float:
        """The ``QC / E`` that round-off in the positions alone can give, over all
        ranks: the area-weighted mean of ``(ROUND_OFF * eps X / h)^2`` over the cells
        (:func:`qcfem.geometry.metrics.round_off_mu`; the area of a cell's first
        corner triangle).  Positions 1e7 from the origin hold the source's shape to
        1e-9 of its size only, and no map of them is conformal to better than that:
        the QC Iteration's "exact" stop allows for it."""
        n = self.surface.num_owned_cells
        corners = self.surface.local_cell_points()[:n]
        r = ROUND_OFF * round_off_mu(corners, self.data_magnitude())
        area = 0.5 * np.linalg.norm(corner_normals(corners[:, :3]), axis=1)
        ok = np.isfinite(r)
        local = np.array([np.sum(area[ok] * r[ok] ** 2), np.sum(area[ok])])
        total = self.surface.comm.allreduce(local, op=MPI.SUM)
        return float(total[0] / total[1]) if total[1] > 0 else 0.0

    def qc_distortion(self) -> float:
        """``QC_mu(f)`` of the current map and coefficient, summed over all ranks."""
        local = dolfinx.fem.assemble_scalar(self.qc_form)
        return float(self.surface.comm.allreduce(local, op=MPI.SUM))

    def normal_residual(self) -> float:
        """``|<v, N>|_L2 / |v|_L2`` of the displacement (0 when ``v = 0``)."""
        comm = self.surface.comm
        num, den = (
            comm.allreduce(dolfinx.fem.assemble_scalar(g), op=MPI.SUM) for g in self._normal_forms
        )
        return float(np.sqrt(num / den)) if den > 0 else 0.0

    def set_map(self, image: np.ndarray | None) -> dolfinx.fem.Function:
        """Set ``f`` (and ``v = f - x``) from input-ordered positions on rank 0."""
        local = self.surface.local_vertex_values(self.V, image)
        self.f.x.array[:] = np.asarray(local, dtype=np.float64).ravel()
        self.v.x.array[:] = self.f.x.array - self.x.x.array
        return self.f

    def image(self) -> np.ndarray | None:
        """Positions of ``f`` in input vertex order on rank 0 (``None`` elsewhere).

        Vertices no cell references keep their input positions.
        """
        source = self.surface.source  # rank 0, with input; else unreferenced ones are 0
        fill = source.points if source is not None else None
        return self.surface.gather_vertex_values(self.V, self.f.x.array, fill=fill)

    def local_image(self) -> np.ndarray:
        """``(num_local_nodes, 3)`` the position of ``f`` at every local geometry node
        (owned and ghost): the map on this rank's part of the mesh, nothing gathered."""
        geometry = self.surface.mesh.geometry
        out = np.zeros_like(geometry.x)
        out[geometry.dofmaps[0]] = self.f.x.array.reshape(-1, 3)[self.V.dofmap.list]
        return out

    def destroy(self) -> None:
        """Destroy the PETSc objects of the linear system (collective; idempotent).

        The problem's Functions (``f``, ``mu``, ``x``, ...) stay valid; solving
        again raises ``RuntimeError``.
        """
        self.system.destroy()
