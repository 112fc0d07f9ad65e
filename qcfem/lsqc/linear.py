"""A linear variational problem that is assembled and solved many times.

Modelled on :class:`dolfinx.fem.petsc.LinearProblem`, with what the QC
Iteration needs on top: forms are compiled and PETSc objects are created
once; :meth:`LinearSystem.assemble` and :meth:`LinearSystem.solve` are timed
separately; the matrix keeps its nonzero pattern between assemblies, so that
MUMPS reuses its symbolic analysis; a failed solve raises
:class:`qcfem.errors.SolverError` instead of returning garbage.

Solver strategies (``solver=``):

* ``"direct"``: every solve refactorises the new matrix (MUMPS LDL^T,
  :data:`DEFAULT_PETSC_OPTIONS`) and applies the factor once (KSP
  ``preonly``).
* ``"reuse"`` (the default, :data:`DEFAULT_SOLVER`): the QC Iteration
  (paper, Algorithm 2) solves a sequence of systems whose matrices change
  little from one iteration to the next (``mu`` moves by a line-search step).
  The last MUMPS factor is kept as the preconditioner of a Krylov method
  (:func:`krylov_type`: CG for the symmetric positive definite
  unconstrained system, FGMRES for the symmetric indefinite saddle-point
  systems of the normal and area constraints, for which MINRES would need a
  positive definite preconditioner), warm-started from the previous
  solution.  The policy (:class:`ReusePolicy`): a solve converges when
  ``|A x - b| <= rtol |A x_ref - b|``, the unpreconditioned residual (so that
  the tolerance means the same for both Krylov methods) against that of a
  reference state ``x_ref`` (``reference``; for
  :class:`qcfem.lsqc.problem.LSQCProblem` the identity map, whose residual is
  invariant under translations and scales with the units, unlike ``|b|``: a
  copy of the mesh moved far from the origin gets the same solves), and at
  most a tenth of what the residual check below allows; a solve
  that needed more than ``refactor_after`` iterations makes the next one
  refactorise first; a solve with a reused factor that has not
  converged after ``max_iterations`` (or diverged, or fails the residual check
  below) is done again at once with a new factorisation.  The first solve
  always factorises.  With a factor of the current matrix the Krylov method
  converges in one iteration, so a refactorising solve costs what a direct one
  does plus a few matrix-vector products; it is allowed 4 iterations, and if
  the tolerance is below what it reaches (it is never below ``100 eps |b|``, the
  round-off of a residual) the residual check decides, as for ``"direct"``.

Memory: :meth:`LinearSystem.release` frees the factor and the Krylov vectors
when the solves are done (the API does so before a map's report); from
:data:`FREE_FACTORED_MATRIX_MIN_UNKNOWNS` unknowns the factorised matrix is
freed after each factorisation; a symmetric nest operator keeps one copy of its
constant off-diagonal block.  Measured on the 1.28M-cell kitten remesh (one
process): peak 9281 -> 7931 MB.

Both strategies are guarded by the same checks: MUMPS null pivots
(ICNTL(24)) and the relative residual ``|A x - b| / |b|`` against
``residual_tolerance``, computed afresh after every solve.

The strategy only applies to a factorising preconditioner (``pc_type`` ``lu``
or ``cholesky``); with any other preconditioner (e.g. from
``petsc_options``) each solve sets it up again, as ``"direct"`` does.  A
``ksp_type`` given in ``petsc_options`` or under the options prefix in the
PETSc database (e.g. ``-qcfem_1_ksp_type gmres`` on the command line) is
honoured; ``preonly`` (the default options' type) is replaced by the Krylov
method of :func:`krylov_type` under ``"reuse"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
from petsc4py import PETSc

from qcfem.errors import InputError, SolverError

#: The default direct solver: MUMPS symmetric LDL^T (all qcfem systems are
#: symmetric; about 20% faster than LU), with null-pivot detection (ICNTL(24)) so
#: that a singular system is reported instead of solved for one of many answers.
#: The unconstrained matrix is positive definite, but it is not flagged so
#: (``MAT_SPD``, MUMPS SYM = 1): measured at 100k cells, that factorises and
#: substitutes about 10% faster, and it solves the singular system of
#: ``tests/test_lsqc.py::test_singular_system_raises_solver_error`` without a word.
DEFAULT_PETSC_OPTIONS: dict[str, object] = {
    "ksp_type": "preonly",
    "pc_type": "cholesky",
    "pc_factor_mat_solver_type": "mumps",
    "mat_mumps_icntl_24": 1,
}

#: Under ``"reuse"``, systems with at least this many unknowns get MUMPS's block
#: low-rank factorisation (:data:`BLR_OPTIONS`): the factor is only the Krylov
#: method's preconditioner there, so compressing it to 1e-8 changes no result
#: beyond the Krylov tolerance.  Measured on the benchmark cylinder, 10 QC
#: iterations: at 400k cells (600k and 800k unknowns) 1.22x faster without and
#: 1.24x with the normal constraint, 6% less memory, maps within 2e-13 of the
#: uncompressed ones; at 100k cells (150k and 200k unknowns) no gain.
BLR_MIN_UNKNOWNS = 400_000

#: MUMPS block low-rank factorisation and solve (ICNTL(35) = 2) with dropping
#: tolerance CNTL(7) = 1e-8.
BLR_OPTIONS: dict[str, object] = {"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": 1e-8}

#: Under ``"reuse"``, a system with at least this many unknowns frees the matrix that
#: MUMPS factorises (``P``, when it is not the Krylov operator ``A``) after each
#: factorisation, and assembles it anew for the next one: MUMPS keeps its own copy of
#: the entries, and between factorisations only ``A`` is used.  A refactorisation
#: then also creates the matrix and repeats MUMPS's analysis (at 1.28M cells with the
#: normal constraint, 2.56M unknowns: a 0.86 GB matrix, created in about 10 s, for a
#: factorisation of about 70 s); a remesh map factorises once.
FREE_FACTORED_MATRIX_MIN_UNKNOWNS = 2_000_000

#: MUMPS out-of-core factorisation (ICNTL(22) = 1): the factor is written to files in
#: ``$MUMPS_OOC_TMPDIR`` (else ``/tmp``) and read back by each triangular solve.
#: Measured on the 320k-cell kitten remesh map (20 iterations, normal constraint,
#: 640k unknowns, Krylov tolerance 1e-6): peak resident memory 2330 -> 1560 MB,
#: 85.7 -> 99.3 s.  ``qcfem map/remesh --out-of-core``.
OUT_OF_CORE_OPTIONS: dict[str, object] = {"mat_mumps_icntl_22": 1}

#: The solver strategies (module docstring).
SOLVERS = ("direct", "reuse")

#: The default strategy.
DEFAULT_SOLVER = "reuse"

_FACTOR_PCS = ("lu", "cholesky")

#: Iterations allowed with a new factor: it is the exact factor of the matrix, so it
#: converges at once unless the tolerance is below round-off.
_REFINE_ITERATIONS = 4

#: The smallest Krylov tolerance relative to ``|b|`` (module docstring).
_ROUND_OFF = 100 * float(np.finfo(np.float64).eps)

_counter = 0


@dataclass(frozen=True)
class ReusePolicy:
    """When the ``"reuse"`` strategy refactorises (module docstring).

    Attributes:
        rtol: The Krylov method stops at ``|A x - b| <= rtol |A x_ref - b|``
            (``reference`` of :class:`LinearSystem`, module docstring; at
            least ``100 eps |b|``), so independent of units and position.
            Measured on the 100k-cell benchmark cylinder over 20 QC
            iterations: the map within 1.3e-12 and 1.6e-9 of the direct
            solve's with 1e-12 and 1e-9, with 4 and 2 CG iterations per
            steady solve (3 with the default).
        refactor_after: A solve that needed more iterations than this makes
            the next solve refactorise.  One MUMPS factorisation costs about
            10-20 preconditioned iterations here (100k-1M cells).
        max_iterations: A solve with a reused factor that has not converged
            after this many iterations is abandoned and done again with a new
            factorisation.
    """

    rtol: float = 1e-10
    refactor_after: int = 6
    max_iterations: int = 20

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rtol) and 0.0 < self.rtol < 1.0):
            raise InputError(f"the reuse policy's rtol must be in (0, 1), got {self.rtol!r}")
        if int(self.refactor_after) < 0 or int(self.max_iterations) < 1:
            raise InputError(
                "the reuse policy needs refactor_after >= 0 and max_iterations >= 1, got "
                f"{self.refactor_after!r} and {self.max_iterations!r}"
            )


@dataclass
class SolverStats:
    """What the solves of a :class:`LinearSystem` did, summed over calls.

    Attributes:
        solves: Calls of :meth:`LinearSystem.solve` that returned a solution.
        factorisations: Numerical factorisations (MUMPS refactorisations of
            the assembled matrix; the first one also does the analysis).
        krylov_iterations: Iterations of the Krylov method (0 with
            ``preonly``), including those of abandoned attempts.
        retries: Solves with a reused factor that did not converge and were
            done again after refactorising.
    """

    solves: int = 0
    factorisations: int = 0
    krylov_iterations: int = 0
    retries: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a dictionary."""
        return asdict(self)


def check_solver(solver: str) -> str:
    """``solver`` if it is one of :data:`SOLVERS`, else :class:`InputError`."""
    if solver not in SOLVERS:
        raise InputError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    return solver


def krylov_type(blocked: bool) -> str:
    """The Krylov method of the ``"reuse"`` strategy.

    Args:
        blocked: The system has a constraint block (a symmetric indefinite
            saddle-point matrix, paper Sections 4.1-4.2).

    Returns:
        ``"cg"`` for the symmetric positive definite unconstrained system;
        ``"fgmres"`` for a saddle-point system: its LDL^T factor is indefinite,
        so CG and MINRES (which needs a positive definite preconditioner) do
        not apply.  Flexible GMRES keeps the preconditioned vectors and so
        needs no extra preconditioner application to form the solution, which
        right-preconditioned GMRES does.
    """
    return "fgmres" if blocked else "cg"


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
            scale-free only if ``A`` is: :class:`qcfem.lsqc.problem.LSQCProblem`
            assembles dimensionless blocks, so that a uniformly scaled mesh
            gives the same ``A`` and a scaled ``b``.
        constant_rhs: ``L`` does not change between solves: it is assembled
            once and only the boundary conditions are applied each time.
        solver: ``"direct"`` or ``"reuse"`` (module docstring); default
            :data:`DEFAULT_SOLVER`.
        reuse: When ``"reuse"`` refactorises; default :class:`ReusePolicy`.
        reference: The state ``x_ref`` whose residual ``|A x_ref - b|`` scales
            the Krylov tolerance (a function, or one per block; fixed); default
            0, i.e. ``|b|``.  The KSP's ``rtol`` and ``atol`` are set on every
            solve from :attr:`ReusePolicy.rtol`.
        varying_blocks: For a blocked system, the blocks ``(i, j)`` whose
            coefficients change between assemblies (default: all).  Under
            ``"reuse"`` the Krylov operator is then a nest of the blocks in
            the layout of the monolithic vectors: the others are taken from
            the first assembly of ``P`` and kept, and only these are
            assembled again (the QC block, as BAIJ when its space has a block
            size; for the normal constraint at 100k cells an assembly of 0.07 s
            instead of 0.28 s).
        symmetric: The blocked form is symmetric (``a[j][i]`` is the adjoint of
            ``a[i][j]``, as the default Cholesky factorisation assumes).  The nest
            operator then keeps a constant off-diagonal block below the
            diagonal only as the transpose of the one above
            (``MatCreateTranspose``): for the normal constraint at 1.28M cells
            161 MB less.

    Attributes:
        A: The matrix of the system: the Krylov operator and the matrix of the
            residual check.
        P: The matrix that is factorised: ``A`` itself, except under
            ``"reuse"`` for a single (unconstrained) system, where ``A`` is
            assembled as BAIJ with the block size of the space (3: inserting
            into AIJ takes half of the assembly time, measured 0.089 s against
            0.205 s at 100k cells) and ``P`` as AIJ (MUMPS's Cholesky does
            not take BAIJ) only when a refactorisation is due.  ``None`` between
            factorisations when :attr:`frees_factored_matrix`.
        frees_factored_matrix: ``P`` is freed after each factorisation and made
            again for the next (:data:`FREE_FACTORED_MATRIX_MIN_UNKNOWNS`).
        stats: :class:`SolverStats` of the solves so far.
        reusing: The ``"reuse"`` strategy is in effect (it is asked for and
            the preconditioner is a factorisation).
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
        solver: str = DEFAULT_SOLVER,
        reuse: ReusePolicy | None = None,
        reference: dolfinx.fem.Function | Sequence[dolfinx.fem.Function] | None = None,
        varying_blocks: Sequence[tuple[int, int]] | None = None,
        symmetric: bool = False,
    ) -> None:
        self.solver = check_solver(solver)
        self.policy = reuse if reuse is not None else ReusePolicy()
        self.a = dolfinx.fem.form(a)
        self.L = dolfinx.fem.form(L)
        self.u = u
        self.bcs = list(bcs)
        self.blocked = isinstance(self.L, Sequence)
        self.residual_tolerance = residual_tolerance
        self.stats = SolverStats()
        self._blocks: dict[tuple[int, int], PETSc.Mat] = {}  # a nest operator's own blocks
        self._symmetric = symmetric
        self._varying: list[tuple[int, int]] = []

        self.A = dolfinx.fem.petsc.create_matrix(self.a, kind=kind)
        kind_vec = "nest" if self.A.getType() == PETSc.Mat.Type.NEST else kind
        spaces = dolfinx.fem.extract_function_spaces(self.L)
        self.b = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
        self.x = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
        self.r = self.b.duplicate()
        self._xref: PETSc.Vec | None = None
        if reference is not None:
            self._xref = self.x.duplicate()
            dolfinx.fem.petsc.assign(reference, self._xref)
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
        if self.solver == "reuse" and str(options.get("pc_type", "")) in _FACTOR_PCS:
            if str(options.get("ksp_type", "preonly")) == "preonly":
                options["ksp_type"] = krylov_type(self.blocked)
            options.setdefault("ksp_max_it", self.policy.max_iterations)
            options.setdefault("ksp_norm_type", "unpreconditioned")
            if str(options["ksp_type"]) in ("gmres", "fgmres"):
                options.setdefault("ksp_pc_side", "right")
            mumps = str(options.get("pc_factor_mat_solver_type", "")) == "mumps"
            if mumps and self.A.getSize()[0] >= BLR_MIN_UNKNOWNS:
                for key, value in BLR_OPTIONS.items():
                    options.setdefault(key, value)
        # Options under this prefix (e.g. given on the command line) take precedence.
        # Ours stay in the database until the first solve, where the factorisation
        # reads the mat_mumps_* ones, and are removed then.
        self._options = PETSc.Options(prefix)
        self._own_options = [k for k in options if not self._options.hasName(k)]
        # kept for a factorisation after release(), which reads them again
        self._option_values = {k: options[k] for k in self._own_options}
        for key in self._own_options:
            self._options[key] = options[key]
        try:
            self.ksp.setFromOptions()
        except PETSc.Error as exc:
            self._clear_options()
            raise SolverError(
                f"the PETSc solver options {options} are not usable: {_petsc_message(exc)}"
            ) from None
        pc = self.ksp.getPC()
        self.reusing = (
            self.solver == "reuse"
            and pc.getType() in _FACTOR_PCS
            and self.ksp.getType() != PETSc.KSP.Type.PREONLY
        )
        self.P: PETSc.Mat | None = self.A
        self._p_kind = kind
        self._p_prefix = f"{prefix}P_"
        self._max_it = int(self.ksp.getTolerances()[3])
        if self.reusing:
            self.ksp.setInitialGuessNonzero(True)  # warm start: x keeps the last solution
            if not self.blocked and kind is None and self.A.getBlockSize() > 1:
                self.A = dolfinx.fem.petsc.create_matrix(self.a, kind="baij")
                self.A.setOptionsPrefix(f"{prefix}A_")
                self.P.setOptionsPrefix(f"{prefix}P_")
                self.ksp.setOperators(self.A, self.P)
            elif self.blocked and kind in (None, "mpi") and varying_blocks is not None:
                self.A = self._nest_operator(spaces, varying_blocks)
                self.A.setOptionsPrefix(f"{prefix}A_")
                self.P.setOptionsPrefix(f"{prefix}P_")
                self.ksp.setOperators(self.A, self.P)
        self._refactor = True  # the next solve factorises
        self._last_refactored = True
        self._p_stale = False
        self._factored_state: int | None = None  # the state of P when last factorised
        # P is freed after each factorisation (FREE_FACTORED_MATRIX_MIN_UNKNOWNS)
        self.frees_factored_matrix = (
            self.reusing
            and self.P is not self.A
            and self.A.getSize()[0] >= FREE_FACTORED_MATRIX_MIN_UNKNOWNS
        )

    def _nest_operator(
        self, spaces: Sequence[dolfinx.fem.FunctionSpace], varying: Sequence[tuple[int, int]]
    ) -> PETSc.Mat:
        """A nest operator equal to ``P`` on the monolithic vectors (``varying_blocks``).

        The index sets are the blocks' owned rows in the monolithic layout
        (on each process the owned entries of block 0, then of block 1, ...).
        The constant blocks are extracted from an assembly of ``P``; the
        varying ones get their own matrices, assembled by :meth:`assemble`.
        """
        self._assemble_matrix(self.P)
        comm = self.P.comm.tompi4py()
        sizes = [V.dofmap.index_map.size_local * V.dofmap.index_map_bs for V in spaces]
        offset = comm.exscan(sum(sizes)) or 0
        starts = offset + np.concatenate([[0], np.cumsum(sizes)[:-1]])
        index_sets = [
            PETSc.IS().createStride(n, int(first), 1, comm=self.P.comm)
            for n, first in zip(sizes, starts, strict=True)
        ]
        self._varying = sorted({(int(i), int(j)) for i, j in varying})
        rows = []
        for i, isi in enumerate(index_sets):
            row = []
            for j, isj in enumerate(index_sets):
                if (i, j) in self._varying:
                    square = i == j and spaces[i].dofmap.index_map_bs > 1
                    block = dolfinx.fem.petsc.create_matrix(
                        self.a[i][j], kind="baij" if square else None
                    )
                elif self.a[i][j] is None:
                    row.append(None)
                    continue
                elif self._symmetric and i > j and (j, i) in self._blocks:
                    block = PETSc.Mat().createTranspose(self._blocks[(j, i)])
                else:
                    block = self.P.createSubMatrix(isi, isj)
                self._blocks[(i, j)] = block
                row.append(block)
            rows.append(row)
        A = PETSc.Mat().createNest(rows, isrows=index_sets, iscols=index_sets, comm=self.P.comm)
        for index_set in index_sets:
            index_set.destroy()
        self._p_stale = False
        return A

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
        """Assemble the matrix and the right-hand side with the current coefficients.

        The matrix ``P`` to be factorised, when it is not ``A``, only when the
        next solve refactorises.
        """
        b = self.b
        self._assemble_matrix(self.A)
        if self.P is not None and self.P is not self.A and self._refactor:
            self._assemble_matrix(self.P)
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

    def _assemble_matrix(self, A: PETSc.Mat) -> None:
        if A is self.A and self._blocks:  # a nest operator: the varying blocks only
            for i, j in self._varying:
                block = self._blocks[(i, j)]
                block.zeroEntries()
                dolfinx.fem.petsc.assemble_matrix(block, self.a[i][j], bcs=self.bcs)
                block.assemble()
            A.assemble()
        else:
            A.zeroEntries()
            dolfinx.fem.petsc.assemble_matrix(A, self.a, bcs=self.bcs)
            A.assemble()
        # P is behind A until it is assembled too
        self._p_stale = self.P is not None and self.P is not self.A and A is self.A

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

    def release(self) -> None:
        """Free the factorisation and the Krylov method's work vectors (collective).

        For when the solves are done but the system is kept (e.g. for the report of a
        map, :func:`qcfem.api.teichmuller_map`): the factor is the largest part of the
        peak memory (measured at 320k cells with the normal constraint: 1.1 GB of a
        2.4 GB peak, the FGMRES vectors another 0.2 GB).  The next :meth:`solve`
        analyses and factorises again, with the same options.
        """
        self._drop_factor()
        self._refactor = True
        self._last_refactored = True

    def _drop_factor(self) -> None:
        """Destroy the factor and the Krylov vectors; the next set-up factorises afresh.

        ``KSPReset`` also drops the operators, which are set again (``P``, or ``A``
        while ``P`` is freed), and this system's options go back into the database,
        from which they were removed after the first solve, for the new factor.
        """
        self.ksp.reset()
        self.ksp.setOperators(self.A, self.A if self.P is None else self.P)
        for key, value in self._option_values.items():
            if not self._options.hasName(key):
                self._options[key] = value
                self._own_options.append(key)
        self._factored_state = None

    def _free_factored_matrix(self) -> None:
        """Free ``P`` after a factorisation (:data:`FREE_FACTORED_MATRIX_MIN_UNKNOWNS`).

        The preconditioner keeps its factor and gets ``A`` as its matrix: with
        the reuse flag set it is not set up again until a refactorisation, which
        first rebuilds ``P`` (:meth:`_rebuild_factored_matrix`).
        """
        self.ksp.setOperators(self.A, self.A)
        self.P.destroy()
        self.P = None
        self._p_stale = False

    def _rebuild_factored_matrix(self) -> None:
        """Create and assemble ``P`` again and give it to a new factorisation."""
        P = dolfinx.fem.petsc.create_matrix(self.a, kind=self._p_kind)
        P.setOptionsPrefix(self._p_prefix)
        self._assemble_matrix(P)
        self.P = P
        self._drop_factor()  # the old factor goes before the new one is made

    def refactor_next(self) -> None:
        """Make the next solve refactorise (``"reuse"``; ``"direct"`` always does)."""
        self._refactor = True

    def solve(self) -> None:
        """Solve with the assembled operator; the solution goes into ``u``.

        Under ``"reuse"`` the last factor is the preconditioner unless a
        refactorisation is due (:class:`ReusePolicy`); a solve with a reused
        factor that fails is done again with a new one before anything is
        reported.

        Raises:
            SolverError: When the KSP diverges (e.g. MUMPS finds the matrix
                singular) or the relative residual exceeds the tolerance.
        """
        try:
            failure = self._attempt(refactor=self._refactor or not self.reusing)
            if failure is not None and self.reusing and not self._last_refactored:
                self.stats.retries += 1
                if not np.isfinite(self.x.norm()):
                    self.x.set(0.0)
                failure = self._attempt(refactor=True)
        finally:
            self._clear_options()
        if failure is not None:
            self._refactor = True
            if self.reusing:  # do not warm-start the next solve from a failed one
                self.x.set(0.0)
            raise SolverError(failure)
        if self.reusing:
            self._refactor = self.ksp.getIterationNumber() > self.policy.refactor_after
        self.stats.solves += 1
        _ghost_update(self.x, PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        dolfinx.fem.petsc.assign(self.x, self.u)
        if isinstance(self.u, Sequence):
            for ui in self.u:
                ui.x.scatter_forward()
        else:
            self.u.x.scatter_forward()

    def _attempt(self, refactor: bool) -> str | None:
        """One KSP solve, refactorising or not; why it failed, or ``None``.

        Raises:
            SolverError: When PETSc itself raises (e.g. a MUMPS error).
        """
        pc = self.ksp.getPC()
        if self.reusing:
            pc.setReusePreconditioner(not refactor)
            # a new factor solves to round-off in one or two iterations: more do not help
            max_it = min(self._max_it, _REFINE_ITERATIONS) if refactor else self._max_it
            self.ksp.setTolerances(rtol=0.0, atol=self._tolerance(), max_it=max_it)
        self._last_refactored = refactor
        if refactor and self.P is None:
            self._rebuild_factored_matrix()
        elif refactor and self._p_stale:
            self._assemble_matrix(self.P)
        state = None if self.P is None else self.P.stateGet()
        factorises = refactor and state != self._factored_state
        try:
            self.ksp.solve(self.b, self.x)
        except PETSc.Error as exc:
            self._factored_state = None
            raise SolverError(f"the linear solve failed: {_petsc_message(exc)}") from None
        if factorises and pc.getType() in _FACTOR_PCS:
            self.stats.factorisations += 1
            self._factored_state = state
            if self.frees_factored_matrix:
                self._free_factored_matrix()
        if self.ksp.getType() != PETSc.KSP.Type.PREONLY:
            self.stats.krylov_iterations += self.ksp.getIterationNumber()
        reason = self.ksp.getConvergedReason()
        if self.reusing and refactor and reason == PETSc.KSP.ConvergedReason.DIVERGED_MAX_IT:
            # the tolerance is below what the new factor reaches: the residual check decides,
            # as for a direct solve
            reason = PETSc.KSP.ConvergedReason.CONVERGED_ITS
        if reason < 0:
            return self._failure_message(reason)
        null_pivots = self._mumps_null_pivots()
        if null_pivots:
            return (
                f"the linear system is singular ({null_pivots} null pivots in the MUMPS "
                "factorisation): with these prescribed coordinates the map is not unique, or "
                "the constraint has no free coordinates to act on; prescribe more coordinates "
                "(e.g. all three on some vertices), or fewer when a constraint is used"
            )
        rel = self.relative_residual()
        if not np.isfinite(rel) or rel > self.residual_tolerance:
            return (
                f"the linear solve did not converge: relative residual {rel:.3e} "
                f"(tolerance {self.residual_tolerance:.1e}); the system is probably singular "
                "(too few prescribed coordinates, or a constraint is needed)"
            )
        return None

    def _tolerance(self) -> float:
        """The Krylov method's absolute tolerance: ``rtol |A x_ref - b|`` (collective).

        Without a reference ``rtol |b|``.  At most a tenth of what the residual
        check allows (``residual_tolerance |b|``), so that a converged solve is
        never rejected by it; at least ``100 eps |b|``: a residual ``b - A x`` is
        not computed more accurately than that (e.g. when ``x_ref`` solves the
        system, as the identity does for ``mu = 0`` and unchanged prescribed
        positions).
        """
        bnorm = self.b.norm()
        norm = bnorm
        if self._xref is not None:
            self.A.mult(self._xref, self.r)
            self.r.axpy(-1.0, self.b)
            norm = self.r.norm()
        target = min(self.policy.rtol * norm, 0.1 * self.residual_tolerance * bnorm)
        return max(target, _ROUND_OFF * bnorm)

    def relative_residual(self) -> float:
        """``|A x - b| / |b|`` of the current ``x`` (``|A x|`` when ``b = 0``; collective)."""
        self.A.mult(self.x, self.r)
        self.r.axpy(-1.0, self.b)
        bnorm = self.b.norm()
        rnorm = self.r.norm()
        return rnorm / bnorm if bnorm > 0 else rnorm

    def _mumps_null_pivots(self) -> int:
        """Null pivots MUMPS found (INFOG(28)) when it detects them, else 0."""
        pc = self.ksp.getPC()
        if pc.getType() not in _FACTOR_PCS or pc.getFactorSolverType() != "mumps":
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
        for obj in (self.ksp, self.A, self.b, self.x, self.r, self._b0, self._xref):
            if obj is not None:
                obj.destroy()
        if self.P is not None and self.P is not self.A:
            self.P.destroy()
        for block in self._blocks.values():
            block.destroy()
