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
* ``"reuse"`` (the default, :class:`qcfem.options.SolverOptions`): the QC Iteration
  (paper, Algorithm 2) solves a sequence of systems whose matrices change
  little from one iteration to the next (``mu`` moves by a line-search step).
  The last MUMPS factor is kept as the preconditioner of a Krylov method
  (:func:`krylov_type`: CG for the symmetric positive definite
  unconstrained system, FGMRES for the symmetric indefinite saddle-point
  systems of the normal and area constraints, for which MINRES would need a
  positive definite preconditioner), warm-started from the previous
  solution.  The policy (:class:`qcfem.options.ReusePolicy`): a solve converges when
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

MUMPS's analysis (the fill-reducing ordering, serial on the host) works on the
graph of the mesh nodes, not of the unknowns: the normal constraint's four unknowns
per vertex (three coordinates in block 0, the multiplier in block 1) are given as one
block (ICNTL(15) = 1, through PETSc's ``MatMumpsSetBlk``, which petsc4py does not
wrap: :func:`_mumps_set_blk`).  Measured on the 320k-cell kitten (640k unknowns, one
process): analysis 2.8 -> 1.5 s, the factor's size unchanged (1.12e8 entries), the
map the same to round-off.  The prescribed coordinates are set exactly after each
solve, whatever the factor's round-off.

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

import functools
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from types import TracebackType
from typing import Self, cast

import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from qcfem.errors import SolverError
from qcfem.options import SolverOptions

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

_FACTOR_PCS = ("lu", "cholesky")

#: Iterations allowed with a new factor: it is the exact factor of the matrix, so it
#: converges at once unless the tolerance is below round-off.
_REFINE_ITERATIONS = 4

#: The smallest Krylov tolerance relative to ``|b|`` (module docstring).
_ROUND_OFF = 100 * float(np.finfo(np.float64).eps)

_counter = 0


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
    if lines:
        return lines[-1].removeprefix("[0] ")
    return f"PETSc error code {exc.ierr}"  # type: ignore[attr-defined]  # stub lacks Error.ierr


def _ghost_update(x: PETSc.Vec, addv: int, mode: int) -> None:
    for xi in x.getNestSubVecs() if x.getType() == PETSc.Vec.Type.NEST else [x]:
        # petsc4py's stub types the InsertMode/ScatterMode members as int, the
        # parameters as those classes
        xi.ghostUpdate(addv=addv, mode=mode)  # type: ignore[arg-type]


def _norm(v: PETSc.Vec) -> float:
    """The 2-norm of ``v`` (petsc4py's ``norm`` returns a pair only for NORM_1_AND_2)."""
    norm = v.norm()
    assert isinstance(norm, float)
    return norm


def _set_option(options: PETSc.Options, key: str, value: object) -> None:
    """``options[key] = value``: any value, as on the command line."""
    options[key] = value  # type: ignore[index]  # petsc4py's stub lacks Options.__setitem__


class Destroyable:
    """What holds PETSc objects: :meth:`destroy` frees them, and so does a ``with`` block.

    ``with obj: ...`` calls ``obj.destroy()`` on leaving the block, on every path.
    """

    def destroy(self) -> None:  # pragma: no cover - every subclass has its own
        """Free the PETSc objects (collective; idempotent)."""
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.destroy()


class LinearSystem(Destroyable):
    """``a(u, v) = L(v)``, single or blocked, reassembled and solved on demand.

    Args:
        a: Bilinear form, or a nested list of forms for a blocked system.
        L: Linear form, or a list of forms.
        u: Solution function (or list of functions for a blocked system).
        bcs: Dirichlet conditions.
        kind: PETSc matrix kind for blocked systems (``"mpi"`` or ``"nest"``).
        solver: The strategy (``"direct"`` or ``"reuse"``, module docstring), its
            :class:`~qcfem.options.ReusePolicy` and the KSP options (default
            :data:`DEFAULT_PETSC_OPTIONS`); default ``SolverOptions()``.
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
        reference: The state ``x_ref`` whose residual ``|A x_ref - b|`` scales
            the Krylov tolerance (a function, or one per block; fixed); default
            0, i.e. ``|b|``.  The KSP's ``rtol`` and ``atol`` are set on every
            solve from :attr:`qcfem.options.ReusePolicy.rtol`.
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

    The PETSc objects are private; :attr:`A`, :attr:`P`, :attr:`b`, :attr:`x`
    and :attr:`ksp` are read-only views.  :meth:`destroy` (or a ``with``
    block) frees them all.

    Attributes:
        frees_factored_matrix: ``P`` is freed after each factorisation and made
            again for the next (:data:`FREE_FACTORED_MATRIX_MIN_UNKNOWNS`).
        stats: :class:`SolverStats` of the solves so far.
        reusing: The ``"reuse"`` strategy is in effect (it is asked for and
            the preconditioner is a factorisation).
    """

    # The PETSc objects: from __init__ to destroy(), which drops them (every method
    # but the read-only views starts with _check_alive).
    _A: PETSc.Mat
    _P: PETSc.Mat | None
    _b: PETSc.Vec
    _x: PETSc.Vec
    _r: PETSc.Vec
    _ksp: PETSc.KSP
    reusing: bool

    def __init__(
        self,
        a: ufl.Form | Sequence[Sequence[ufl.Form | None]],
        L: ufl.Form | Sequence[ufl.Form],
        u: dolfinx.fem.Function | Sequence[dolfinx.fem.Function],
        bcs: Sequence[dolfinx.fem.DirichletBC] = (),
        *,
        kind: str | None = None,
        solver: SolverOptions | None = None,
        petsc_options_prefix: str | None = None,
        residual_tolerance: float = 1e-6,
        constant_rhs: bool = False,
        reference: dolfinx.fem.Function | Sequence[dolfinx.fem.Function] | None = None,
        varying_blocks: Sequence[tuple[int, int]] | None = None,
        symmetric: bool = False,
    ) -> None:
        settings = solver if solver is not None else SolverOptions()
        self._destroyed = False
        self._own_options: list[str] = []
        self.solver = settings.method
        self.policy = settings.reuse
        # dolfinx's form() takes the None blocks of a blocked form; its annotation does not
        self.a = dolfinx.fem.form(a)  # type: ignore[arg-type]
        self.L = dolfinx.fem.form(L)
        self.u = u
        self.bcs = list(bcs)
        self.blocked = isinstance(self.L, Sequence)
        self.residual_tolerance = residual_tolerance
        self.stats = SolverStats()
        self._blocks: dict[tuple[int, int], PETSc.Mat] = {}  # a nest operator's own blocks
        self._symmetric = symmetric
        self._varying: list[tuple[int, int]] = []
        spaces = self._create_objects(kind, reference, constant_rhs)
        # (every rank: whether the nodes are blocks; rank 0: the blocks)
        self._node_blocks: tuple[np.ndarray, np.ndarray] | None = None
        self._compresses = self.blocked and kind == "mpi"
        if self._compresses:
            self._compresses, self._node_blocks = _node_blocks(spaces)
        self._blocks_given = False  # to the current factor (MUMPS ICNTL(15))
        prefix = petsc_options_prefix or _unique_prefix("qcfem_")
        try:
            self._set_up_ksp(prefix, self._petsc_options(settings))
        except BaseException:
            self.destroy()
            raise
        self._P = self._A
        self._p_kind = kind
        self._p_prefix = f"{prefix}P_"
        self._max_it = int(self._ksp.getTolerances()[3])
        if self.reusing:
            self._ksp.setInitialGuessNonzero(True)  # warm start: x keeps the last solution
            if not self.blocked and kind is None and self._A.getBlockSize() > 1:
                self._A = dolfinx.fem.petsc.create_matrix(self.a, kind="baij")
            elif self.blocked and kind in (None, "mpi") and varying_blocks is not None:
                self._A = self._nest_operator(spaces, varying_blocks)
            if self._A is not self._P:
                self._A.setOptionsPrefix(f"{prefix}A_")
                self._P.setOptionsPrefix(f"{prefix}P_")
                self._ksp.setOperators(self._A, self._P)
        self._refactor = True  # the next solve factorises
        self._last_refactored = True
        self._p_stale = False
        self._factored_state: int | None = None  # the state of P when last factorised
        # P is freed after each factorisation (FREE_FACTORED_MATRIX_MIN_UNKNOWNS)
        self.frees_factored_matrix = (
            self.reusing
            and self._P is not self._A
            and self._A.getSize()[0] >= FREE_FACTORED_MATRIX_MIN_UNKNOWNS
        )

    def _create_objects(
        self,
        kind: str | None,
        reference: dolfinx.fem.Function | Sequence[dolfinx.fem.Function] | None,
        constant_rhs: bool,
    ) -> list[dolfinx.fem.FunctionSpace]:
        """The matrix and vectors; the spaces of the blocks of ``L`` (none if single)."""
        self._A = dolfinx.fem.petsc.create_matrix(self.a, kind=kind)
        self._P = None
        kind_vec = "nest" if self._A.getType() == PETSc.Mat.Type.NEST else kind
        spaces = dolfinx.fem.extract_function_spaces(self.L)
        self._b = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
        self._x = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
        self._r = self._b.duplicate()
        self._xref: PETSc.Vec | None = None
        if reference is not None:
            self._xref = self._x.duplicate()
            dolfinx.fem.petsc.assign(reference, self._xref)
        self._b0: PETSc.Vec | None = None
        if constant_rhs:
            self._b0 = dolfinx.fem.petsc.create_vector(spaces, kind=kind_vec)
            self._assemble_rhs(self._b0)
        if not self.blocked:
            return []
        columns = dolfinx.fem.extract_function_spaces(self.a, 1)
        assert isinstance(spaces, list) and isinstance(columns, list)  # L and a are blocked
        self._bcs0 = dolfinx.fem.bcs_by_block(spaces, self.bcs)
        self._bcs1 = dolfinx.fem.bcs_by_block(columns, self.bcs)
        # every block of L is a linear form: it has a test space
        return [V for V in spaces if V is not None]

    def _petsc_options(self, settings: SolverOptions) -> dict[str, object]:
        """The KSP options of the strategy (module docstring)."""
        petsc_options = settings.petsc_dict()
        self._user_options = list(petsc_options or ())
        options = dict(DEFAULT_PETSC_OPTIONS if petsc_options is None else petsc_options)
        if self.solver == "reuse" and str(options.get("pc_type", "")) in _FACTOR_PCS:
            if str(options.get("ksp_type", "preonly")) == "preonly":
                options["ksp_type"] = krylov_type(self.blocked)
            options.setdefault("ksp_max_it", self.policy.max_iterations)
            options.setdefault("ksp_norm_type", "unpreconditioned")
            if str(options["ksp_type"]) in ("gmres", "fgmres"):
                options.setdefault("ksp_pc_side", "right")
            mumps = str(options.get("pc_factor_mat_solver_type", "")) == "mumps"
            if mumps and self._A.getSize()[0] >= BLR_MIN_UNKNOWNS:
                for key, value in BLR_OPTIONS.items():
                    options.setdefault(key, value)
        return options

    def _set_up_ksp(self, prefix: str, options: dict[str, object]) -> None:
        """Create the KSP under ``prefix`` and give it ``options``.

        Options under this prefix (e.g. given on the command line) take precedence.
        Ours stay in the database until the first solve, where the factorisation
        reads the mat_mumps_* ones, and are removed then.
        """
        self._ksp = ksp = PETSc.KSP().create(self._A.comm)
        ksp.setOperators(self._A)
        ksp.setOptionsPrefix(prefix)
        self._A.setOptionsPrefix(f"{prefix}A_")
        self._options = PETSc.Options(prefix)
        self._own_options = [k for k in options if not self._options.hasName(k)]
        # the caller's own options (not qcfem's defaults): checked after the first solve
        ours = {*DEFAULT_PETSC_OPTIONS, *OUT_OF_CORE_OPTIONS, *BLR_OPTIONS}
        self._check_used = [k for k in self._user_options if k not in ours]
        # kept for a factorisation after release(), which reads them again
        self._option_values = {k: options[k] for k in self._own_options}
        for key in self._own_options:
            _set_option(self._options, key, options[key])
        try:
            ksp.setFromOptions()
        except PETSc.Error as exc:
            raise SolverError(
                f"the PETSc solver options {options} are not usable: {_petsc_message(exc)}"
            ) from None
        pc = ksp.getPC()
        self.reusing = (
            self.solver == "reuse"
            and pc.getType() in _FACTOR_PCS
            and ksp.getType() != PETSc.KSP.Type.PREONLY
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
        P = self._P
        assert P is not None  # P is A until this operator replaces A
        self._assemble_matrix(P)
        comm = P.comm.tompi4py()
        sizes = [V.dofmap.index_map.size_local * V.dofmap.index_map_bs for V in spaces]
        offset = comm.exscan(sum(sizes)) or 0
        starts = offset + np.concatenate([[0], np.cumsum(sizes)[:-1]])
        index_sets = [
            PETSc.IS().createStride(n, int(first), 1, comm=P.comm)
            for n, first in zip(sizes, starts, strict=True)
        ]
        self._varying = sorted({(int(i), int(j)) for i, j in varying})
        rows = []
        for i, isi in enumerate(index_sets):
            row: list[PETSc.Mat | None] = []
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
                    block = P.createSubMatrix(isi, isj)
                self._blocks[(i, j)] = block
                row.append(block)
            rows.append(row)
        # a None block is an empty one (MatCreateNest); the stub does not allow it
        nest = PETSc.Mat().createNest
        A = nest(rows, isrows=index_sets, iscols=index_sets, comm=P.comm)  # type: ignore[arg-type]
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
                self._options.delValue(key)
        self._own_options = []

    def assemble(self) -> None:
        """Assemble the matrix and the right-hand side with the current coefficients.

        The matrix ``P`` to be factorised, when it is not ``A``, only when the
        next solve refactorises.
        """
        self._check_alive()
        b = self._b
        self._assemble_matrix(self._A)
        if self._P is not None and self._P is not self._A and self._refactor:
            self._assemble_matrix(self._P)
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
        if A is self._A and self._blocks:  # a nest operator: the varying blocks only
            for i, j in self._varying:
                self._assemble_into(self._blocks[(i, j)], self.a[i][j])
            A.assemble()
        else:
            self._assemble_into(A, self.a)
        # P is behind A until it is assembled too
        self._p_stale = self._P is not None and self._P is not self._A and A is self._A

    def _assemble_into(
        self, A: PETSc.Mat, a: dolfinx.fem.Form | Sequence[Sequence[dolfinx.fem.Form | None]]
    ) -> None:
        """``A = a`` with the boundary conditions, keeping the nonzero pattern."""
        A.zeroEntries()
        # singledispatch: the stub shows assemble_matrix(a, bcs), not (A, a, bcs)
        dolfinx.fem.petsc.assemble_matrix(A, a, bcs=self.bcs)  # type: ignore[misc, arg-type]
        A.assemble()

    def _assemble_rhs(self, b: PETSc.Vec) -> None:
        """``b = L`` (local form, before lifting and ghost accumulation)."""
        if b.getType() == PETSc.Vec.Type.NEST:
            for bi in b.getNestSubVecs():
                with bi.localForm() as loc:
                    loc.set(0.0)
        else:
            with b.localForm() as loc:
                loc.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, self.L)  # type: ignore[arg-type]  # singledispatch

    def release(self) -> None:
        """Free the factorisation and the Krylov method's work vectors (collective).

        For when the solves are done but the system is kept (e.g. for the report of a
        map, :func:`qcfem.api.teichmuller_map`): the factor is the largest part of the
        peak memory (measured at 320k cells with the normal constraint: 1.1 GB of a
        2.4 GB peak, the FGMRES vectors another 0.2 GB).  The next :meth:`solve`
        analyses and factorises again, with the same options.
        """
        self._check_alive()
        self._drop_factor()
        self._refactor = True
        self._last_refactored = True

    def restart(self) -> None:
        """Start again as a new system (collective): the factor is freed, the next
        :meth:`solve` analyses and factorises afresh from a zero initial guess, and
        :attr:`stats` is a new object.  For new values of the same forms (another
        reference structure, :meth:`qcfem.lsqc.problem.LSQCProblem.set_structure`)."""
        self.release()
        self._x.set(0.0)
        self.stats = SolverStats()

    def _drop_factor(self) -> None:
        """Destroy the factor and the Krylov vectors; the next set-up factorises afresh.

        ``KSPReset`` also drops the operators, which are set again (``P``, or ``A``
        while ``P`` is freed), and this system's options go back into the database,
        from which they were removed after the first solve, for the new factor.
        """
        self._ksp.reset()
        self._blocks_given = False
        self._ksp.setOperators(self._A, self._A if self._P is None else self._P)
        for key, value in self._option_values.items():
            if not self._options.hasName(key):
                _set_option(self._options, key, value)
                self._own_options.append(key)
        self._factored_state = None

    def _free_factored_matrix(self) -> None:
        """Free ``P`` after a factorisation (:data:`FREE_FACTORED_MATRIX_MIN_UNKNOWNS`).

        The preconditioner keeps its factor and gets ``A`` as its matrix: with
        the reuse flag set it is not set up again until a refactorisation, which
        first rebuilds ``P`` (:meth:`_rebuild_factored_matrix`).
        """
        assert self._P is not None  # it was just factorised
        self._ksp.setOperators(self._A, self._A)
        self._P.destroy()
        self._P = None
        self._p_stale = False

    def _rebuild_factored_matrix(self) -> None:
        """Create and assemble ``P`` again and give it to a new factorisation."""
        P = dolfinx.fem.petsc.create_matrix(self.a, kind=self._p_kind)
        P.setOptionsPrefix(self._p_prefix)
        self._assemble_matrix(P)
        self._P = P
        self._drop_factor()  # the old factor goes before the new one is made

    def refactor_next(self) -> None:
        """Make the next solve refactorise (``"reuse"``; ``"direct"`` always does)."""
        self._refactor = True

    def solve(self) -> None:
        """Solve with the assembled operator; the solution goes into ``u``.

        Under ``"reuse"`` the last factor is the preconditioner unless a
        refactorisation is due (:class:`~qcfem.options.ReusePolicy`); a solve with a reused
        factor that fails is done again with a new one before anything is
        reported.

        Raises:
            SolverError: When the KSP diverges (e.g. MUMPS finds the matrix
                singular) or the relative residual exceeds the tolerance.
        """
        self._check_alive()
        try:
            failure = self._attempt(refactor=self._refactor or not self.reusing)
            self._check_options_used()
            if failure is not None and self.reusing and not self._last_refactored:
                self.stats.retries += 1
                if not np.isfinite(self._x.norm()):
                    self._x.set(0.0)
                failure = self._attempt(refactor=True)
        finally:
            self._clear_options()
        if failure is not None:
            self._refactor = True
            if self.reusing:  # do not warm-start the next solve from a failed one
                self._x.set(0.0)
            raise SolverError(failure)
        if self.reusing:
            self._refactor = self._ksp.getIterationNumber() > self.policy.refactor_after
        self.stats.solves += 1
        # the prescribed values exactly, not to the factor's round-off (which depends on
        # its ordering: a prescribed vertex keeps its position bit for bit)
        dolfinx.fem.petsc.set_bc(self._x, self._bcs0 if self.blocked else self.bcs)
        _ghost_update(self._x, PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        dolfinx.fem.petsc.assign(self._x, self.u)  # type: ignore[arg-type]  # singledispatch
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
        pc = self._ksp.getPC()
        if self.reusing:
            pc.setReusePreconditioner(not refactor)
            # a new factor solves to round-off in one or two iterations: more do not help
            max_it = min(self._max_it, _REFINE_ITERATIONS) if refactor else self._max_it
            self._ksp.setTolerances(rtol=0.0, atol=self._tolerance(), max_it=max_it)
        self._last_refactored = refactor
        if refactor and self._P is None:
            self._rebuild_factored_matrix()
        elif refactor and self._p_stale:
            assert self._P is not None  # stale: it exists, behind A
            self._assemble_matrix(self._P)
        state = None if self._P is None else self._P.stateGet()
        factorises = refactor and state != self._factored_state
        try:
            if refactor and not self._blocks_given:
                self._give_blocks()
            self._ksp.solve(self._b, self._x)
        except PETSc.Error as exc:
            self._factored_state = None
            raise SolverError(f"the linear solve failed: {_petsc_message(exc)}") from None
        if factorises and pc.getType() in _FACTOR_PCS:
            self.stats.factorisations += 1
            self._factored_state = state
            if self.frees_factored_matrix:
                self._free_factored_matrix()
        if self._ksp.getType() != PETSc.KSP.Type.PREONLY:
            self.stats.krylov_iterations += self._ksp.getIterationNumber()
        # one of the int members of ConvergedReason (the stub says the class)
        reason = cast(int, self._ksp.getConvergedReason())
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

    def _give_blocks(self) -> None:
        """Before a new MUMPS factor's analysis: the unknowns of each mesh node as one
        block (:func:`_node_blocks`), so that the ordering is computed on the graph of
        the nodes (MUMPS ICNTL(15) = 1): for the normal constraint's four unknowns per
        vertex, a quarter of the graph."""
        self._blocks_given = True
        pc = self._ksp.getPC()
        if not self._compresses or pc.getType() not in _FACTOR_PCS:
            return
        if pc.getFactorSolverType() != "mumps":  # (another solver's factor is left alone)
            return
        pc.setFactorSetUpSolverType()
        F = pc.getFactorMatrix()
        # as PCSetUp does (MatSetOptionsPrefixFactor, which petsc4py lacks): the factor
        # reads this system's mat_mumps_* options at its analysis
        F.setOptionsPrefix(pc.getOptionsPrefix())
        # on the host only, where the analysis runs: PETSc then sets ICNTL(15) = 1 there
        # (and 0 on the other ranks), as for its own variable block sizes
        if F.comm.getRank() == 0:
            set_blocks = _mumps_set_blk()
            assert set_blocks is not None and self._node_blocks is not None  # _node_blocks
            variables, pointers = self._node_blocks
            error = set_blocks(F.handle, pointers.size - 1, variables, pointers)
            if error:
                raise SolverError(f"MatMumpsSetBlk failed (PETSc error {error})")

    def _check_options_used(self) -> None:
        """After the first solve (setup and factorisation have read their options): an
        option of ``petsc_options`` that PETSc never read, as ``-options_left`` reports it.

        Raises:
            InputError: An unknown, misspelt or inapplicable option, named.
        """
        # petsc4py's Options(prefix).used(name) does not add the prefix: ask with it
        prefix, database = self._options.prefix or "", PETSc.Options()
        unused = [k for k in self._check_used if not database.used(f"{prefix}{k}")]
        self._check_used = []
        if unused:
            from qcfem.errors import InputError

            names = ", ".join(f"{k}={self._option_values.get(k, '')}".rstrip("=") for k in unused)
            raise InputError(
                f"PETSc did not use the solver option{'s' if len(unused) > 1 else ''} {names} "
                "(unknown, misspelt, or not for this solver; PETSc's -help lists the options)"
            )

    def _tolerance(self) -> float:
        """The Krylov method's absolute tolerance: ``rtol |A x_ref - b|`` (collective).

        Without a reference ``rtol |b|``.  At most a tenth of what the residual
        check allows (``residual_tolerance |b|``), so that a converged solve is
        never rejected by it; at least ``100 eps |b|``: a residual ``b - A x`` is
        not computed more accurately than that (e.g. when ``x_ref`` solves the
        system, as the identity does for ``mu = 0`` and unchanged prescribed
        positions).
        """
        bnorm = _norm(self._b)
        norm = bnorm
        if self._xref is not None:
            self._A.mult(self._xref, self._r)
            self._r.axpy(-1.0, self._b)
            norm = _norm(self._r)
        target = min(self.policy.rtol * norm, 0.1 * self.residual_tolerance * bnorm)
        return max(target, _ROUND_OFF * bnorm)

    def relative_residual(self) -> float:
        """``|A x - b| / |b|`` of the current ``x`` (``|A x|`` when ``b = 0``; collective)."""
        self._A.mult(self._x, self._r)
        self._r.axpy(-1.0, self._b)
        bnorm = _norm(self._b)
        rnorm = _norm(self._r)
        return rnorm / bnorm if bnorm > 0 else rnorm

    def _mumps_null_pivots(self) -> int:
        """Null pivots MUMPS found (INFOG(28)) when it detects them, else 0."""
        pc = self._ksp.getPC()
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
            failed = self._ksp.getPC().getFailedReason()
            if failed:
                detail = f" (preconditioner failure {failed})"
        except (AttributeError, PETSc.Error):  # pragma: no cover - older petsc4py
            pass
        return (
            f"the linear solve failed: {text}{detail}; the system is singular or badly "
            "conditioned (check the prescribed coordinates and the constraint)"
        )

    def destroy(self) -> None:
        """Destroy every PETSc object of the system and clear its options (collective).

        Idempotent; afterwards :meth:`assemble`, :meth:`solve` and
        :meth:`release` raise ``RuntimeError``.  The solution functions ``u``
        are dolfinx's and stay valid.
        """
        if self._destroyed:
            return
        self._clear_options()
        ksp = getattr(self, "_ksp", None)  # absent if its creation failed
        objects = [ksp, self._A, self._b, self._x, self._r, self._b0, self._xref]
        if self._P is not None and self._P is not self._A:
            objects.append(self._P)
        objects.extend(self._blocks.values())
        for obj in objects:
            if obj is not None:
                obj.destroy()
        self._blocks = {}
        self._P = self._b0 = self._xref = None
        for name in ("_A", "_b", "_x", "_r", "_ksp"):  # typed as live: see the class body
            setattr(self, name, None)
        self._destroyed = True

    def _check_alive(self) -> None:
        if self._destroyed:
            raise RuntimeError("this LinearSystem has been destroyed")

    # -- read-only views of the PETSc objects ----------------------------------------
    @property
    def A(self) -> PETSc.Mat:
        """The matrix of the system: the Krylov operator and that of the residual check."""
        return self._A

    @property
    def P(self) -> PETSc.Mat | None:
        """The matrix that is factorised.

        ``A`` itself, except under ``"reuse"`` for a single (unconstrained)
        system, where ``A`` is assembled as BAIJ with the block size of the
        space (3: inserting into AIJ takes half of the assembly time, measured
        0.089 s against 0.205 s at 100k cells) and ``P`` as AIJ (MUMPS's
        Cholesky does not take BAIJ) only when a refactorisation is due.
        ``None`` between factorisations when :attr:`frees_factored_matrix`.
        """
        return self._P

    @property
    def b(self) -> PETSc.Vec:
        """The right-hand side."""
        return self._b

    @property
    def x(self) -> PETSc.Vec:
        """The solution vector (the warm start of the next solve under ``"reuse"``)."""
        return self._x

    @property
    def ksp(self) -> PETSc.KSP:
        """The Krylov solver."""
        return self._ksp

    @property
    def destroyed(self) -> bool:
        """Whether :meth:`destroy` has been called."""
        return self._destroyed


def _node_blocks(
    spaces: Sequence[dolfinx.fem.FunctionSpace],
) -> tuple[bool, tuple[np.ndarray, np.ndarray] | None]:
    """The unknowns of a blocked (``kind="mpi"``) system grouped by mesh node: whether
    they can be (every rank), and on rank 0 ``(variables, pointers)`` in MUMPS's
    1-based ``BLKVAR``/``BLKPTR`` form.

    The spaces must number the same nodes the same way (the normal constraint's P1
    vector space and P1 multiplier space: one dofmap); then node ``k`` of a rank holds
    the rows ``offset + sum(sizes before) + bs_i k + c`` of every space ``i``, in the
    monolithic layout (each rank's owned rows of block 0, then of block 1, ...).
    ``(False, None)`` when the spaces differ (e.g. the area constraint's one global
    unknown), or when some rank cannot call ``MatMumpsSetBlk`` (:func:`_mumps_set_blk`).
    Collective.
    """
    first = spaces[0].dofmap
    comm = spaces[0].mesh.comm
    cells = _cell_dofs(first)
    same = all(
        V.dofmap.index_map.size_local == first.index_map.size_local
        and np.array_equal(_cell_dofs(V.dofmap), cells)
        for V in spaces[1:]
    )
    if not comm.allreduce(same and _mumps_set_blk() is not None, op=MPI.LAND):
        return False, None
    n = first.index_map.size_local
    sizes = [V.dofmap.index_map_bs for V in spaces]
    offset = comm.exscan(n * sum(sizes)) or 0
    columns, start = [], offset
    for bs in sizes:
        columns.append(start + bs * np.arange(n)[:, None] + np.arange(bs)[None, :])
        start += bs * n
    local = (np.concatenate(columns, axis=1) + 1).astype(PETSc.IntType).ravel()  # 1-based
    gathered = comm.gather(local, root=0)
    if comm.rank != 0:
        return True, None
    assert gathered is not None  # rank 0
    variables = np.ascontiguousarray(np.concatenate(gathered), dtype=PETSc.IntType)
    width = sum(sizes)
    pointers = (1 + width * np.arange(variables.size // width + 1)).astype(PETSc.IntType)
    return True, (variables, pointers)


def _cell_dofs(dofmap: object) -> np.ndarray:
    """The ``(cells, dofs)`` array of a dofmap: dolfinx's ``list``, or the ``map()`` of
    the C++ one (which ``extract_function_spaces`` gives)."""
    cell_dofs = getattr(dofmap, "list", None)
    return np.asarray(cell_dofs if cell_dofs is not None else dofmap.map())  # type: ignore[attr-defined]


@functools.cache
def _mumps_set_blk() -> Callable[[int, int, np.ndarray, np.ndarray], int] | None:
    """PETSc's ``MatMumpsSetBlk`` (petsc4py does not wrap it) from the PETSc library this
    process loaded, as ``f(factor.handle, nblk, blkvar, blkptr) -> error code``; ``None``
    where it cannot be found (no ``/proc/self/maps``, or a PETSc before 3.24)."""
    import ctypes

    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "libpetsc" in line})
    except OSError:
        return None
    integer = ctypes.c_int32 if np.dtype(PETSc.IntType).itemsize == 4 else ctypes.c_int64
    for path in paths:
        try:
            function = ctypes.CDLL(path).MatMumpsSetBlk
        except (OSError, AttributeError):
            continue
        function.argtypes = [ctypes.c_void_p, integer, ctypes.c_void_p, ctypes.c_void_p]
        function.restype = ctypes.c_int

        def call(
            handle: int,
            count: int,
            variables: np.ndarray,
            pointers: np.ndarray,
            function: Callable[..., int] = function,
        ) -> int:
            return int(function(handle, count, variables.ctypes.data, pointers.ctypes.data))

        return call
    return None
