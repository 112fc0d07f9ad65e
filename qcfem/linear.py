"""A linear variational problem that is assembled and solved many times.

Modelled on :class:`dolfinx.fem.petsc.LinearProblem`, with what the QC
Iteration needs on top: forms are compiled and PETSc objects are created
once; :meth:`LinearSystem.assemble` and :meth:`LinearSystem.solve` are timed
separately; the matrix keeps its nonzero pattern between assemblies, so that
MUMPS reuses its symbolic analysis; a failed solve raises
:class:`qcfem.errors.SolverError` instead of returning garbage.
"""

from __future__ import annotations

from collections.abc import Sequence

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
from petsc4py import PETSc

from qcfem.errors import SolverError

#: The default direct solver: MUMPS symmetric LDL^T (all qcfem systems are
#: symmetric; about 20% faster than LU), with null-pivot detection (ICNTL(24)) so
#: that a singular system is reported instead of solved for one of many answers.
DEFAULT_PETSC_OPTIONS: dict[str, object] = {
    "ksp_type": "preonly",
    "pc_type": "cholesky",
    "pc_factor_mat_solver_type": "mumps",
    "mat_mumps_icntl_24": 1,
}

_counter = 0


def _unique_prefix(base: str) -> str:
    global _counter
    _counter += 1
    return f"{base}{_counter}_"


def _petsc_message(exc: PETSc.Error) -> str:
    """The last line of a PETSc error, e.g. 'Unable to find requested PC type bogus'."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[-1].removeprefix("[0] ") if lines else f"PETSc error code {exc.ierr}"


def _ghost_update(x: PETSc.Vec, addv: PETSc.InsertMode, mode: PETSc.ScatterMode) -> None:
    if x.getType() == PETSc.Vec.Type.NEST:
        for xi in x.getNestSubVecs():
            xi.ghostUpdate(addv=addv, mode=mode)
    else:
        x.ghostUpdate(addv=addv, mode=mode)


class LinearSystem:
    """``a(u, v) = L(v)``, single or blocked, reassembled and solved on demand.

    Args:
        a: Bilinear form, or a nested list of forms for a blocked system.
        L: Linear form, or a list of forms.
        u: Solution function (or list of functions for a blocked system).
        bcs: Dirichlet conditions.
        kind: PETSc matrix kind for blocked systems (``"mpi"`` or ``"nest"``).
        petsc_options: Options for the KSP; default :data:`DEFAULT_PETSC_OPTIONS`.
        petsc_options_prefix: Options prefix (a unique one is made if
            ``None``); options already in the PETSc database under this
            prefix, e.g. from the command line, are honoured.
        residual_tolerance: A solve whose relative residual
            ``|A x - b| / |b|`` exceeds this raises :class:`SolverError`.
            Like MUMPS's null-pivot test (relative to the matrix norm) it is
            scale-free only if ``A`` is: :class:`qcfem.problem.LSQCProblem`
            assembles dimensionless blocks, so that a uniformly scaled mesh
            gives the same ``A`` and a scaled ``b``.
        constant_rhs: ``L`` does not change between solves: it is assembled
            once and only the boundary conditions are applied each time.
    """

    def __init__(
        self,
        a,
        L,
        u: dolfinx.fem.Function | Sequence[dolfinx.fem.Function],
        bcs: Sequence[dolfinx.fem.DirichletBC] = (),
        *,
        kind: str | None = None,
        petsc_options: dict | None = None,
        petsc_options_prefix: str | None = None,
        residual_tolerance: float = 1e-6,
        constant_rhs: bool = False,
    ) -> None:
        self.a = dolfinx.fem.form(a)
        self.L = dolfinx.fem.form(L)
        self.u = u
        self.bcs = list(bcs)
        self.blocked = isinstance(self.L, Sequence)
        self.residual_tolerance = residual_tolerance

        self.A = dolfinx.fem.petsc.create_matrix(self.a, kind=kind)
        kind_vec = "nest" if self.A.getType() == PETSc.Mat.Type.NEST else kind
        spaces = dolfinx.fem.extract_function_spaces(self.L)
        self.b = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
        self.x = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
        self.r = self.b.duplicate()
        self._b0: PETSc.Vec | None = None
        if constant_rhs:
            self._b0 = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
            self._assemble_rhs(self._b0)
        if self.blocked:
            self._bcs0 = dolfinx.fem.bcs_by_block(spaces, self.bcs)
            self._bcs1 = dolfinx.fem.bcs_by_block(
                dolfinx.fem.extract_function_spaces(self.a, 1), self.bcs
            )

        prefix = petsc_options_prefix or _unique_prefix("qcfem_")
        self.ksp = PETSc.KSP().create(self.A.comm)
        self.ksp.setOperators(self.A)
        self.ksp.setOptionsPrefix(prefix)
        self.A.setOptionsPrefix(f"{prefix}A_")
        options = dict(DEFAULT_PETSC_OPTIONS if petsc_options is None else petsc_options)
        # Options under this prefix (e.g. given on the command line) take precedence.
        # Ours stay in the database until the first solve, where the factorisation
        # reads the mat_mumps_* ones, and are removed then.
        self._options = PETSc.Options(prefix)
        self._own_options = [k for k in options if not self._options.hasName(k)]
        for key in self._own_options:
            self._options[key] = options[key]
        try:
            self.ksp.setFromOptions()
        except PETSc.Error as exc:
            self._clear_options()
            raise SolverError(
                f"the PETSc solver options {options} are not usable: {_petsc_message(exc)}"
            ) from None

    def __del__(self) -> None:
        """Remove this system's options from the PETSc database (not collective)."""
        try:
            self._clear_options()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass

    def _clear_options(self) -> None:
        for key in self._own_options:
            if self._options.hasName(key):
                del self._options[key]
        self._own_options = []

    def assemble(self) -> None:
        """Assemble the matrix and the right-hand side with the current coefficients."""
        A, b = self.A, self.b
        A.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(A, self.a, bcs=self.bcs)
        A.assemble()
        if self._b0 is None:
            self._assemble_rhs(b)
        else:  # copy with the ghost entries, which the reverse scatter below adds up
            with self._b0.localForm() as src, b.localForm() as dst:
                src.copy(dst)
        if self.blocked:
            dolfinx.fem.petsc.apply_lifting(b, self.a, bcs=self._bcs1)
            _ghost_update(b, PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
            dolfinx.fem.petsc.set_bc(b, self._bcs0)
        else:
            dolfinx.fem.petsc.apply_lifting(b, [self.a], bcs=[self.bcs])
            _ghost_update(b, PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
            dolfinx.fem.petsc.set_bc(b, self.bcs)

    def _assemble_rhs(self, b: PETSc.Vec) -> None:
        """``b = L`` (local form, before lifting and ghost accumulation)."""
        if b.getType() == PETSc.Vec.Type.NEST:
            for bi in b.getNestSubVecs():
                with bi.localForm() as loc:
                    loc.set(0.0)
        else:
            with b.localForm() as loc:
                loc.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, self.L)

    def solve(self) -> None:
        """Solve with the assembled operator; the solution goes into ``u``.

        Raises:
            SolverError: When the KSP diverges (e.g. MUMPS finds the matrix
                singular) or the relative residual exceeds the tolerance.
        """
        try:
            self.ksp.solve(self.b, self.x)
        except PETSc.Error as exc:
            raise SolverError(f"the linear solve failed: {_petsc_message(exc)}") from None
        finally:
            self._clear_options()
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise SolverError(self._failure_message(reason))
        null_pivots = self._mumps_null_pivots()
        if null_pivots:
            raise SolverError(
                f"the linear system is singular ({null_pivots} null pivots in the MUMPS "
                "factorisation): with these prescribed coordinates the map is not unique, or "
                "the constraint has no free coordinates to act on; prescribe more coordinates "
                "(e.g. all three on some vertices), or fewer when a constraint is used"
            )
        self.A.mult(self.x, self.r)
        self.r.axpy(-1.0, self.b)
        bnorm = self.b.norm()
        rel = self.r.norm() / bnorm if bnorm > 0 else self.r.norm()
        if not np.isfinite(rel) or rel > self.residual_tolerance:
            raise SolverError(
                f"the linear solve did not converge: relative residual {rel:.3e} "
                f"(tolerance {self.residual_tolerance:.1e}); the system is probably singular "
                "(too few prescribed coordinates, or a constraint is needed)"
            )
        _ghost_update(self.x, PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        dolfinx.fem.petsc.assign(self.x, self.u)
        if isinstance(self.u, Sequence):
            for ui in self.u:
                ui.x.scatter_forward()
        else:
            self.u.x.scatter_forward()

    def _mumps_null_pivots(self) -> int:
        """Null pivots MUMPS found (INFOG(28)) when it detects them, else 0."""
        pc = self.ksp.getPC()
        if pc.getType() not in ("lu", "cholesky") or pc.getFactorSolverType() != "mumps":
            return 0
        F = pc.getFactorMatrix()
        if F.getMumpsIcntl(24) != 1:
            return 0
        return int(F.getMumpsInfog(28))

    def _failure_message(self, reason: int) -> str:
        names = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}
        text = names.get(reason, str(reason))
        detail = ""
        try:
            failed = self.ksp.getPC().getFailedReason()
            if failed:
                detail = f" (preconditioner failure {failed})"
        except (AttributeError, PETSc.Error):  # pragma: no cover - older petsc4py
            pass
        return (
            f"the linear solve failed: {text}{detail}; the system is singular or badly "
            "conditioned (check the prescribed coordinates and the constraint)"
        )

    def destroy(self) -> None:
        """Destroy the PETSc objects (collective)."""
        self._clear_options()
        for obj in (self.ksp, self.A, self.b, self.x, self.r, self._b0):
            if obj is not None:
                obj.destroy()
