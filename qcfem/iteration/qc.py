"""The quaternionic QC Iteration (paper, Algorithm 2), with safeguards.

From ``mu_0 = 0`` (or a given start) repeat:

1. the least-squares QC map ``f_k`` for ``mu_k`` (:class:`LSQCProblem`);
2. its Beltrami coefficient (Algorithm 3) and its folded cells (reversed or
   collapsed against the source normal, :class:`qcfem.lsqc.folds.FoldCounter`);
3. ``|mu|`` projected onto its mean, the phase smoothed
   (:attr:`~qcfem.options.IterationOptions.smoothing`, :mod:`qcfem.iteration.phase`):

   * ``"auto"`` (the default, issue 24): stages at a length scale, a fixed
     fraction of the surface's diameter, so that the iteration count does not
     grow with refinement.  While the least-squares start folds, stage 1, the
     connection diffusion (:class:`~qcfem.iteration.phase.DiffusionPhaseSmoother`),
     unfolds it and clears the phase vortices its folds leave; when its stop
     rule holds, or its best iterate was not bettered for ``patience``
     iterations (then from that best iterate), stage 2, the harmonic-phase
     projection (:class:`~qcfem.iteration.phase.HarmonicPhaseSmoother`, the
     Teichmüller form) at ``smoothing_length``, and stage 3, the same
     projection at the shorter ``fine_length``, each until its stop rule
     holds.  A fold-free start goes to stage 2 at once.  On a surface that is
     not a topological disk (``surface.summary``: genus > 0 or more than one
     boundary loop) phase smoothing cannot reach the extremal map (paper,
     Remark 5.1): every stage's patience is halved, and when the last of these
     stages stops on no progress, stage 4 runs Algorithm 4 with the line search
     from the first iterate (the paper's start), as a run of its own (its own best
     iterate), and the result is the better of the two best iterates by folds,
     then ``|mu|`` max.  (From where stage 2 started, after a folded start's
     stage 1, the kitten with 18 holes under the area constraint ended at
     ``|mu|`` mean 0.408 instead of Algorithm 4's 0.281.)  Measured (``max``,
     iterations; ``bench_refinement.py``):
     torus with boundary at 2308 / 9232 / 36928 cells 0.2964 / 0.3058 / 0.3144
     in 41 / 43 / 46 (edge 0.2964 / 0.3109 / 0.3144 in 204 / 253 / 1000);
   * ``"edge"``: one Jacobi step through the edges (Algorithm 4);
   * ``"diffusion"`` or ``"harmonic"``: one stage only;

4. ``mu_{k+1} = mu_k + t (mu_smooth - mu_k)``: ``t`` the line search's,
   minimising ``QC_mu(f_k)`` over ``t >= 0`` (Section 5.4, the default with
   ``"edge"``), or the full step ``t = 1`` of Lui et al. (the default with the
   length-scale smoothers, where the line search stalls: ``t -> 0``).

Departures from the paper, each to make the result trustworthy:

* ``|mu| < 1`` on every cell of every iterate: the step is capped so that
  ``|mu_{k+1}| <= mu_bound`` (default ``1 - 1e-3``) on every cell.  Step 3
  sets every ``|mu|`` to the mean, which exceeds 1 when ``f_k`` folds (1.695
  on every cell for the C-shaped target of the planar fold demo), so clipping
  ``t`` to ``[0, 1]`` would not be enough.  Like the authors' code the step is
  not clipped at 1 by default (``clip=True`` does): the quadratic's minimiser is
  1.1-1.6 on the README cylinder and the iteration needs 40% fewer iterations.
* Fold safety: an update that turns a fold-free map into a folded one is
  backtracked (the step halved, up to ``max_backtracks`` times, each a solve).
  If every halving folds too, the iteration goes on with the full step: from
  a fold-free map whose ``|mu|`` max creeps towards 1, halving alone only
  approaches the fold (measured on the annular sector at 2048 cells: |mu|
  max 0.92 -> 0.999 over 5 halved steps), while the plain iteration passes
  through a few folded iterates and unfolds again.  The result is never
  worse for it: it is the best iterate, fold-free whenever one was.
* The result is the best iterate (:class:`qcfem.iteration.stopping.BestIterate`: fewest
  folds, then lowest ``|mu|`` max up to 5%, then lowest ``QC_{mu_k}(f_k)``),
  not the last one.  The map returned
  is always the solve of the coefficient returned.
* The iteration stops when it has converged (:class:`qcfem.iteration.stopping.StopRule`),
  not at ``QC <= tol``, which a multiply connected problem never reaches, or
  (``"no_progress"``) when its best iterate was not bettered for ``patience``
  iterations, or is fold-free and a quarter of ``patience`` iterates since all
  folded (:meth:`qcfem.iteration.stopping.BestIterate.stale`).

Everything reuses the problem's compiled forms, PETSc matrix (same nonzero
pattern, so MUMPS keeps its symbolic analysis) and solver.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI

from qcfem.errors import InputError
from qcfem.forms import qc as qcforms
from qcfem.iteration.anderson import AndersonMixing
from qcfem.iteration.history import HistoryWriter
from qcfem.iteration.phase import (
    DiffusionPhaseSmoother,
    HarmonicPhaseSmoother,
    PhaseSmoother,
)
from qcfem.iteration.stopping import BestIterate, StopRule
from qcfem.lsqc.beltrami import (
    BeltramiEvaluator,
    as_complex,
    as_pairs,
    cell_values,
    set_cell_values,
)
from qcfem.lsqc.folds import FoldCounter
from qcfem.lsqc.linear import Destroyable
from qcfem.lsqc.problem import LSQCProblem
from qcfem.options import IterationOptions

#: ``QC / E`` and ``|mu_smooth - mu| v+`` below this (relative to the conformal
#: energy ``E``), or below the level that round-off in the positions gives
#: (:meth:`qcfem.lsqc.problem.LSQCProblem.round_off_level`: data far from the
#: origin): the map solves the Beltrami equation of ``mu`` to round-off and
#: smoothing keeps ``mu``, an exact fixed point.
EXACT = 1e-20


@dataclass
class IterationRecord:
    """What one iteration did.

    Attributes:
        iteration: 0-based index.
        qc: ``QC_{mu_k}(f_k)`` after the solve.
        qc_line_search: ``QC_{mu_{k+1}}(f_k)`` after the line search (equal
            to ``qc`` when no update was made).
        mu_abs_max, mu_abs_mean: ``|mu|`` of the Beltrami coefficient of
            ``f_k``.
        folds: Cells of ``f_k`` whose orientation is reversed against the source.
        displacement: Largest vertex displacement from ``f_{k-1}`` to ``f_k``
            over the source's extent (:meth:`QCIteration._extent`; 0 at iteration 0).
        step: The step ``t`` taken to ``mu_{k+1}`` (``None`` when no update was
            made): the line search's, or a halving of it.
        backtracks: Halvings of this step that were tried because the step
            folded the fold-free ``f_k`` (each one an extra solve).
        accelerated: The update to ``mu_{k+1}`` is Anderson's proposal.
        folded_through: Every halving folded too, so the full step was taken
            (one more solve) and ``f_{k+1}`` is folded; the fold-free ``f_k``
            stays a candidate for the result.
        stage: Index of the smoothing stage of this iteration (``"auto"``: 0 the
            diffusion, 1 the harmonic-phase projection, 2 the fine one, 3
            Algorithm 4 on a surface that is not a disk).
        restarted: The next stage started here from the best iterate (no
            progress for ``patience`` iterations), not from this one.
        seconds: Time of each phase in this iteration.
        energy: The conformal energy ``E = 2 int |v+|^2`` of ``f_k``, in the units of
            ``qc`` (length squared): ``qc / energy`` is scale-free, what the progress
            lines show (``None``: not recorded).
    """

    iteration: int
    qc: float
    qc_line_search: float
    mu_abs_max: float
    mu_abs_mean: float
    folds: int = 0
    displacement: float = 0.0
    step: float | None = None
    backtracks: int = 0
    folded_through: bool = False
    accelerated: bool = False
    stage: int = 0
    restarted: bool = False
    seconds: dict[str, float] = field(default_factory=dict)
    energy: float | None = None

    def as_dict(self) -> dict:
        """A JSON-ready dictionary."""
        return {
            "iteration": self.iteration,
            "qc": self.qc,
            "qc_line_search": self.qc_line_search,
            "mu_abs_max": self.mu_abs_max,
            "mu_abs_mean": self.mu_abs_mean,
            "folds": self.folds,
            "displacement": self.displacement,
            "step": self.step,
            "backtracks": self.backtracks,
            "folded_through": self.folded_through,
            "accelerated": self.accelerated,
            "stage": self.stage,
            "restarted": self.restarted,
            "seconds": self.seconds,
            "energy": self.energy,
        }


@dataclass
class IterationResult:
    """Outcome of :meth:`QCIteration.run`.

    Attributes:
        f: The map (the problem's ``f``, set to the best iterate).
        mu: The coefficient whose solve is ``f``, per local cell.
        beltrami: The Beltrami coefficient of ``f``, per local cell.
        history: One record per iteration.
        reason: Why the iteration stopped: a key of :data:`qcfem.iteration.stopping.REASONS`.
        best: Index of the returned iterate in ``history``.
        stopping: The stopping tolerances (``tol``, ``window``, ``rate_max``,
            ``mu_bound``, ``max_backtracks``, ``smoothing``, ``patience``, ...).
    """

    f: dolfinx.fem.Function
    mu: np.ndarray
    beltrami: np.ndarray
    history: list[IterationRecord]
    reason: str
    best: int = 0
    stopping: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        """Number of iterations (solves, not counting backtracks)."""
        return len(self.history)


def _qc_along(qc: float, num: float, den: float, step: float) -> float:
    """``QC_{mu_k + t d}(f_k) = qc - 4 t <P, R> + 2 t^2 |P|^2`` (Section 5.4)."""
    return qc - 4.0 * step * num + 2.0 * step * step * den


@dataclass
class _Line:
    """The line search of one iteration: ``QC_{mu_k + t d}(f_k)`` and the step taken."""

    qc: float
    num: float
    den: float
    mu_k: np.ndarray
    direction: np.ndarray
    step: float = 0.0


@dataclass
class _Run:
    """The state of one :meth:`QCIteration.run` across iterations: its rules and stage."""

    rule: StopRule
    stage_rule: StopRule  # its own rule, so that tol = 0 runs the same stages
    best: BestIterate = field(default_factory=BestIterate)
    stage: int = 0
    saved: _Iterate | None = None
    first: tuple[BestIterate, _Iterate | None] | None = None  # the stages before "edge"
    start: _Iterate | None = None  # the first iterate, where the edge stage starts
    start_folds: int = 0


@dataclass
class _Iterate:
    """Copies of the state of one iterate: map, multiplier, coefficient, its Beltrami."""

    f: np.ndarray
    multiplier: np.ndarray | None
    mu: np.ndarray
    beltrami: np.ndarray


#: The stages of each phase smoothing (:attr:`IterationOptions.smoothing`).
STAGES = {
    "auto": ("diffusion", "harmonic", "fine"),
    "edge": ("edge",),
    "diffusion": ("diffusion",),
    "harmonic": ("harmonic",),
}


class QCIteration(Destroyable):
    """Teichmüller-type maps by the QC Iteration on an :class:`LSQCProblem`.

    Args:
        problem: The LSQC problem (any constraint and boundary set-up).
        options: The iteration's options (:class:`qcfem.options.IterationOptions`;
            default ``IterationOptions()``): ``max_iter``; ``tol`` and ``window``
            of the stop rule (:class:`qcfem.iteration.stopping.StopRule`; ``tol
            = 0`` runs all ``max_iter`` iterations); ``clip`` the step to ``[0,
            1]`` (default ``[0, inf)``); ``area_weighted`` mean of ``|mu|`` (the
            paper's plain mean over cells by default, Algorithm 4); every iterate
            has ``|mu| <= mu_bound < 1``; ``max_backtracks`` halvings of a step
            that folds a fold-free map; ``anderson``, the depth of Anderson
            acceleration (:mod:`qcfem.iteration.anderson`): 0 is the paper's
            iteration with its line search.  With a depth ``m > 0`` every step
            is the full smoothing step ``t = 1`` (capped for ``|mu| < 1``) of
            Lui et al., accelerated by Anderson mixing of the last ``m`` steps;
            a proposal that leaves the ``|mu|`` bound, or folds a fold-free map,
            falls back to the plain step.  Measured on the half annulus (default
            stop rule): 23, 42, 72 iterations at 512, 2048, 8192 cells against
            127, 436, 834 without, same ``|mu|`` to 0.1%.  ``smoothing``,
            ``smoothing_length``, ``local_smoothing``, ``patience`` and
            ``step``: the phase smoothing's stages and the step (module
            docstring; issue 24).
        callback: Called with each :class:`IterationRecord`.

    The length-scale smoothers hold PETSc objects (:class:`qcfem.iteration.phase.CellSystem`):
    :meth:`run` frees them when it returns, and so does :meth:`destroy`.
    """

    def __init__(
        self,
        problem: LSQCProblem,
        options: IterationOptions | None = None,
        *,
        callback: Callable[[IterationRecord], None] | None = None,
    ) -> None:
        self.options = options if options is not None else IterationOptions()
        o = self.options
        self.stop_rule = StopRule(tol=o.tol, window=o.window)
        self.problem = problem
        self.callback = callback
        p = problem
        self.comm = p.surface.comm
        self.beltrami = BeltramiEvaluator(p.f, p.kinv, p.W, orientation=True)
        self.fold_counter = FoldCounter(p.surface, p.f, p.kinv)
        weights = None
        if o.area_weighted:
            x = p.surface.local_cell_points()
            if x.shape[1] == 4:  # tensor order (a, b, d, c): diagonals a -> d and b -> c
                d1, d2 = x[:, 3] - x[:, 0], x[:, 2] - x[:, 1]
            else:
                d1, d2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
            weights = 0.5 * np.linalg.norm(np.cross(d1, d2), axis=1)
        self._weights = weights
        self.stages = self._stage_names(p.surface.summary)
        self.patience = o.resolved_patience
        self.full_step = o.resolved_step == "full"
        self._edge_stage = False  # the current stage is Algorithm 4's (its own step)
        #: The phase smoother of the current stage (Algorithm 4's until a run starts).
        self.smoother: PhaseSmoother = PhaseSmoother(p.surface, p.frames.edge_theta, weights)
        self.num_owned = self.smoother.num_owned
        self.anderson = AndersonMixing(o.anderson, self.comm, self.num_owned)
        self.mu_new = dolfinx.fem.Function(p.W, name="mu_smooth")
        w = ufl.TestFunction(p.surface.dg0_space((4,)))
        self._terms = dolfinx.fem.form(
            qcforms.line_search_terms(p.f, p.mu, self.mu_new, p.kinv, w, p.dx)
        )
        self.extent = self._extent()
        #: The "exact" stop's level of ``QC / E``: :data:`EXACT`, or above it for data
        #: whose round-off gives more (set by :meth:`run`).
        self._exact = EXACT

    # -- the phase smoothing's stages (issue 24) ---------------------------------------------
    def _stage_names(self, summary: dict) -> tuple[str, ...]:
        """The stages of :attr:`IterationOptions.smoothing` on this surface: ``"auto"`` ends
        with Algorithm 4's stage on a surface that is not a topological disk."""
        o = self.options
        stages = tuple(s for s in STAGES[o.smoothing] if s != "fine" or o.fine_length > 0)
        disk = summary.get("genus", 0) == 0 and summary.get("boundary_loops", 1) == 1
        if o.smoothing == "auto" and not disk:
            stages += ("edge",)
        return stages

    def _enter_stage(self, stage: int) -> None:
        """Make the smoother of ``stage`` the current one, freeing the previous one."""
        p, o = self.problem, self.options
        self.smoother.destroy()
        surface, theta, weights = p.surface, p.frames.edge_theta, self._weights
        name = self.stages[stage]
        if name == "diffusion":
            length = o.smoothing_length
            self.smoother = DiffusionPhaseSmoother(surface, theta, weights, length=length)
        elif name in ("harmonic", "fine"):
            length = o.smoothing_length if name == "harmonic" else o.fine_length
            self.smoother = HarmonicPhaseSmoother(
                surface, theta, weights, length=length, local=o.local_smoothing
            )
        else:
            self.smoother = PhaseSmoother(surface, theta, weights)
        self._edge_stage = name == "edge" and o.smoothing == "auto"

    def _patience(self) -> int:
        """The current stage's patience: :attr:`patience`, and half of it in every stage on
        a surface that is not a disk (``"auto"`` with its edge stage).  There each stage's
        best iterate comes within its first five iterations and ``|mu|`` mean only grows
        after it (Remark 5.1; torus with boundary, intersection), so waiting longer only
        costs iterations (torus with boundary at 2308 / 9232 cells: 61 / 63 -> 41 / 43
        iterations to the same iterate)."""
        return max(1, self.patience // 2) if "edge" in self.stages[1:] else self.patience

    def _smooth(self, mu_b: np.ndarray, seconds: dict[str, float]) -> None:
        """Step 3 into :attr:`mu_new`: ``|mu_b|`` mean and the smoothed phase (Algorithm 4
        or a length-scale smoother of :mod:`qcfem.iteration.phase`)."""
        t = time.perf_counter()
        set_cell_values(self.mu_new, as_pairs(self.smoother(mu_b)))
        self.mu_new.x.scatter_forward()
        seconds["smooth"] = seconds.get("smooth", 0.0) + time.perf_counter() - t

    def _advance(self, run: _Run, staged: bool, stale: bool) -> bool:
        """Go on to the next stage: its rule converged or no progress; the edge stage only
        on no progress (the phase smoothing at a length scale is stuck, Remark 5.1)."""
        if run.stage + 1 >= len(self.stages):
            return False
        return stale or (staged and self.stages[run.stage + 1] != "edge")

    def _next_stage(
        self,
        run: _Run,
        record: IterationRecord,
        mu_b: np.ndarray,
        folds: int,
        stale: bool,
    ) -> tuple[np.ndarray, int]:
        """Go on to the next stage: from this iterate (its rule converged) or, ``stale``
        (no progress for ``patience`` iterations), from the best one.  Both stop rules
        start again from the iterate's figures.

        Returns:
            The Beltrami coefficient and folds of the iterate the stage starts from.
        """
        run.stage += 1
        self._enter_stage(run.stage)
        if self._edge_stage:  # Algorithm 4 from the first iterate (the paper's), a run
            assert run.start is not None  # of its own with its own best iterate
            run.first, run.best, run.saved = (run.best, run.saved), BestIterate(), None
            self._restore(run.start)
            mu_b, folds = run.start.beltrami.copy(), run.start_folds
            record.restarted = True
        elif stale:
            assert run.saved is not None  # the best iterate so far
            self._restore(run.saved)
            mu_b, folds = run.saved.beltrami.copy(), run.best.folds
            record.restarted = True
        self._smooth(mu_b, record.seconds)
        figures = (record.qc, record.mu_abs_mean, record.mu_abs_max, record.displacement)
        for rule in (run.rule, run.stage_rule):
            rule.reset()
            rule.update(*figures)
        return mu_b, folds

    def destroy(self) -> None:
        """Free the PETSc objects of the current smoother (collective; idempotent).

        The problem is the caller's: :meth:`LSQCProblem.destroy` frees it.
        """
        self.smoother.destroy()

    # -- reductions ------------------------------------------------------------------------
    def _sums(self) -> np.ndarray:
        """``(QC_{mu_k}(f_k), <P, R>, |P|^2, E)`` summed over all ranks, one pass."""
        vec = dolfinx.fem.assemble_vector(self._terms)
        n = vec.index_map.size_local
        local = vec.array[: 4 * n].reshape(n, 4).sum(axis=0)
        total = np.zeros(4)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        return total

    def _mu_figures(self, mu: np.ndarray) -> tuple[float, float]:
        """``max |mu|`` and ``mean |mu|`` over all cells of all ranks."""
        a = np.abs(mu[: self.num_owned])
        a = np.where(np.isfinite(a), a, np.inf)
        total = self.comm.allreduce(float(a.sum()), op=MPI.SUM)
        vmax = self.comm.allreduce(float(a.max(initial=0.0)), op=MPI.MAX)
        return vmax, total / self.problem.surface.num_input_cells

    def _extent(self) -> float:
        """The source's size, :func:`qcfem.geometry.metrics.extent` over all ranks.

        Twice the largest distance of a vertex from the centroid: it stands in
        for the bounding-box diagonal and, unlike it, does not change when the
        input is rotated, so neither does the stop rule.
        """
        p = self.problem
        x = p.x.x.array.reshape(-1, 3)[: p.V.dofmap.index_map.size_local]
        total = np.zeros(4)
        self.comm.Allreduce(np.append(x.sum(axis=0), x.shape[0]), total, op=MPI.SUM)
        centroid = total[:3] / total[3]
        local = float(np.sqrt(((x - centroid) ** 2).sum(axis=1).max(initial=0.0)))
        return 2.0 * self.comm.allreduce(local, op=MPI.MAX)

    def _displacement(self, previous: np.ndarray) -> float:
        """Largest vertex displacement of ``f`` from ``previous``, over the extent."""
        p = self.problem
        n = p.V.dofmap.index_map.size_local
        d = (p.f.x.array - previous).reshape(-1, 3)[:n]
        local = float(np.sqrt((d * d).sum(axis=1).max(initial=0.0)))
        return self.comm.allreduce(local, op=MPI.MAX) / self.extent

    # -- state -----------------------------------------------------------------------------
    def _solve(self) -> tuple[np.ndarray, int, dict[str, float]]:
        """Solve for the current ``mu``: the map's Beltrami coefficient, folds, timings."""
        p = self.problem
        a0, s0 = p.timings.assemble, p.timings.solve
        p.solve()
        seconds = {"assemble": p.timings.assemble - a0, "solve": p.timings.solve - s0}
        t = time.perf_counter()
        mu_b = as_complex(cell_values(self.beltrami.compute()))
        folds = self.fold_counter.count(self.beltrami.orientation)
        seconds["beltrami"] = time.perf_counter() - t
        return mu_b, folds, seconds

    def _save(self, mu_b: np.ndarray) -> _Iterate:
        p = self.problem
        multiplier = None if p.multiplier is None else p.multiplier.x.array.copy()
        return _Iterate(p.f.x.array.copy(), multiplier, p.mu.x.array.copy(), mu_b.copy())

    def _restore(self, state: _Iterate) -> None:
        p = self.problem
        p.f.x.array[:] = state.f
        if p.multiplier is not None:
            p.multiplier.x.array[:] = state.multiplier
        p.v.x.array[:] = p.f.x.array - p.x.x.array
        p.mu.x.array[:] = state.mu

    def _accelerate(self, mu_k: np.ndarray, record: IterationRecord) -> None:
        """Replace the plain update in ``p.mu`` by Anderson's proposal, if within the bound."""
        p = self.problem
        proposal = self.anderson.propose(mu_k, cell_values(p.mu))
        n = self.num_owned
        inside = bool(np.all(np.hypot(proposal[:n, 0], proposal[:n, 1]) <= self.options.mu_bound))
        if not self.comm.allreduce(inside, op=MPI.LAND):
            self.anderson.reset()
            return
        set_cell_values(p.mu, proposal)
        p.mu.x.scatter_forward()
        record.accelerated = True
        record.qc_line_search = float(self._sums()[0])  # QC_{mu_{k+1}}(f_k)

    @staticmethod
    def _add(seconds: dict[str, float], extra: dict[str, float]) -> None:
        for key, value in extra.items():
            seconds[key] += value

    def _set_mu(self, mu_k: np.ndarray, direction: np.ndarray, step: float) -> None:
        set_cell_values(self.problem.mu, mu_k + step * direction)
        self.problem.mu.x.scatter_forward()

    # -- the iteration ---------------------------------------------------------------------
    def run(self, mu0: np.ndarray | None = None) -> IterationResult:
        """Run the iteration (Algorithm 2, with the safeguards of the module docstring).

        Args:
            mu0: Starting coefficient per local cell (complex, ``|mu0| <=
                mu_bound``); default 0.

        Returns:
            The best iterate (map, coefficient, Beltrami coefficient), the
            history and why the iteration stopped.
        """
        p = self.problem
        p.set_mu(self._checked_start(mu0))
        self._exact = max(EXACT, p.round_off_level())
        tol, window = self.options.tol, self.options.window
        run = _Run(StopRule(tol=tol, window=window), StopRule(tol=tol or 5e-3, window=window))
        self.anderson.reset()
        try:
            reason, history = self._iterate(run)
        finally:
            self.destroy()
        self._pick(run)
        # max_iter >= 1, and the first iterate is the best so far
        assert run.saved is not None and run.best.iteration is not None
        self._restore(run.saved)
        return IterationResult(
            p.f,
            as_complex(cell_values(p.mu)),
            run.saved.beltrami,
            history,
            reason,
            run.best.iteration,
            self._stopping(run.rule, run.best),
        )

    @staticmethod
    def _pick(run: _Run) -> None:
        """After an edge stage: the better of its best iterate and that of the stages
        before it, by folds, then ``|mu|`` max (the extremal criterion)."""
        if run.first is None:
            return
        best, saved = run.first
        if (
            run.saved is None
            or run.best.iteration is None
            or (best.folds, best.mu_max) <= (run.best.folds, run.best.mu_max)
        ):
            run.best, run.saved = best, saved

    def _iterate(self, run: _Run) -> tuple[str, list[IterationRecord]]:
        """The iterations of :meth:`run`: the stop reason and the records."""
        p = self.problem
        history: list[IterationRecord] = []
        mu_b, folds, seconds = self._solve()
        # the diffusion stage is there to unfold a folded start and clear the phase
        # vortices of its folds; a fold-free start goes to the next stage at once (on the
        # torus with boundary the diffusion drifts away from the extremal map)
        run.stage = 1 if len(self.stages) > 1 and folds == 0 else 0
        self._enter_stage(run.stage)
        if "edge" in self.stages[1:]:  # where the edge stage will start
            run.start, run.start_folds = self._save(mu_b), folds
        previous = p.f.x.array.copy()
        backtracks = 0
        for k in range(self.options.max_iter):
            mu_max, mu_mean = self._mu_figures(mu_b)
            displacement = self._displacement(previous) if k > 0 else 0.0
            self._smooth(mu_b, seconds)

            t = time.perf_counter()
            qc, num, den, energy = self._sums()
            record = IterationRecord(
                k,
                qc,
                qc,
                mu_max,
                mu_mean,
                folds=folds,
                displacement=displacement,
                backtracks=backtracks,
                seconds=seconds,
                energy=float(energy),
            )
            if run.best.offer(k, folds, mu_max, qc):
                run.saved = self._save(mu_b)
            converged = run.rule.update(qc, mu_mean, mu_max, displacement)
            staged = run.stage_rule.update(qc, mu_mean, mu_max, displacement)
            stale = self.options.tol > 0 and run.best.stale(k, self._patience())
            if self._advance(run, staged, stale):
                mu_b, folds = self._next_stage(run, record, mu_b, folds, stale)
                converged = stale = False
                qc, num, den, energy = self._sums()
            record.stage = run.stage
            mu_k = cell_values(p.mu).copy()
            line = _Line(qc, num, den, mu_k, cell_values(self.mu_new) - mu_k)
            done = self._update(k, record, line, energy, converged, stale)
            seconds["line_search"] = time.perf_counter() - t
            for phase in ("beltrami", "smooth", "line_search"):
                setattr(p.timings, phase, getattr(p.timings, phase) + seconds[phase])
            history.append(record)
            if self.callback is not None:
                self.callback(record)
            if done is not None:
                return done, history
            previous = p.f.x.array.copy()
            mu_b, folds, seconds, backtracks = self._next_iterate(record, line, folds == 0)
        return "max_iter", history  # pragma: no cover - the last iteration returns

    def _checked_start(self, mu0: np.ndarray | None) -> np.ndarray:
        """``mu0`` (default 0), or InputError on every rank when it leaves the bound."""
        if mu0 is None:
            mu0 = np.zeros(self.problem.frames.angles.shape[0], complex)
        bound = self.options.mu_bound
        bad = self.comm.allreduce(
            int(np.count_nonzero(~(np.abs(mu0[: self.num_owned]) <= bound))), op=MPI.SUM
        )
        if bad:
            raise InputError(
                f"the starting mu has |mu| > {bound} (or is not finite) on {bad} cells"
            )
        return mu0

    def _update(
        self,
        k: int,
        record: IterationRecord,
        line: _Line,
        energy: float,
        converged: bool,
        stale: bool = False,
    ) -> str | None:
        """Stop (the reason), or step 4: set ``mu_{k+1}`` by the line search (Section 5.4)
        or the full step.

        Sets ``line.step`` and the record's step and ``qc_line_search``; with
        Anderson acceleration the proposal replaces the plain update.  ``stale``:
        the best iterate was not bettered for ``patience`` iterations.
        """
        tol = self.options.tol
        qc, num, den = line.qc, line.num, line.den
        if tol > 0 and qc <= self._exact * energy and den <= self._exact * energy:
            return "exact"
        if converged:
            return "converged"
        if stale:
            return "no_progress"
        if k == self.options.max_iter - 1:
            return "max_iter"
        # QC at round-off: every t > 0 raises it from 0, the line search is
        # degenerate; take Lui et al.'s full smoothing step instead
        exact_map = qc <= self._exact * energy
        full_step = self.full_step and not (self._edge_stage and self.options.step is None)
        full = exact_map or self.anderson.depth > 0 or full_step
        line.step = self._step(num, den, line.mu_k, line.direction, full=full)
        if tol > 0 and line.step == 0.0:
            return "stalled"  # mu unchanged: the next solve would repeat this one
        record.step = line.step
        record.qc_line_search = _qc_along(qc, num, den, line.step)
        self._set_mu(line.mu_k, line.direction, line.step)
        if self.anderson.depth > 0 and line.step > 0:
            self._accelerate(line.mu_k, record)
        return None

    def _next_iterate(
        self, record: IterationRecord, line: _Line, was_fold_free: bool
    ) -> tuple[np.ndarray, int, dict[str, float], int]:
        """Step 1 for ``mu_{k+1}``, backtracking a step that folds a fold-free map.

        Returns:
            The new map's Beltrami coefficient, folds, phase seconds and the
            number of halvings tried.
        """
        mu_b, folds, seconds = self._solve()
        backtracks = 0
        step = line.step
        if was_fold_free and folds > 0 and record.accelerated:  # the plain step first
            record.accelerated = False
            self.anderson.reset()
            backtracks += 1
            self._set_mu(line.mu_k, line.direction, step)
            mu_b, folds, extra = self._solve()
            self._add(seconds, extra)
            record.qc_line_search = _qc_along(line.qc, line.num, line.den, step)
        if was_fold_free and folds > 0:  # try not to trade a fold-free map for a folded one
            full = step
            while folds > 0 and backtracks < self.options.max_backtracks:
                backtracks += 1
                step *= 0.5
                self._set_mu(line.mu_k, line.direction, step)
                mu_b, folds, extra = self._solve()
                self._add(seconds, extra)
            if folds > 0:  # every halving folds: go on through the fold with the full step
                step = full
                self._set_mu(line.mu_k, line.direction, step)
                mu_b, folds, extra = self._solve()
                self._add(seconds, extra)
                record.folded_through = True
            record.step = step  # the step actually taken
            record.qc_line_search = _qc_along(line.qc, line.num, line.den, step)
        return mu_b, folds, seconds, backtracks

    def _stopping(self, rule: StopRule, best: BestIterate) -> dict[str, Any]:
        """The stopping tolerances of :attr:`IterationResult.stopping`."""
        return {
            **rule.as_dict(),
            **best.as_dict(),
            "mu_bound": self.options.mu_bound,
            "max_backtracks": self.options.max_backtracks,
            "clip": self.options.clip,
            "anderson": self.anderson.depth,
            "smoothing": self.options.smoothing,
            "patience": self.patience,
            "step": "full" if self.full_step else "line",
        }

    def _step(
        self,
        num: float,
        den: float,
        mu_k: np.ndarray,
        direction: np.ndarray,
        full: bool = False,
    ) -> float:
        """Step 4: the line-search step ``t`` along ``mu_k + t d``, ``d = mu_smooth - mu_k``.

        It minimises ``QC_{mu(t)}(f_k) = 2 int |R - t P|^2 = qc - 4 t <P, R> + 2 t^2 |P|^2``
        (minimiser ``t0 = <P, R> / |P|^2``), kept in ``[0, 1]`` (``clip``) or
        ``[0, inf)`` and capped so that ``|mu_k + t d| <= mu_bound`` on every cell.
        Any step in ``[0, t0]`` lowers QC, so the cap keeps the descent.
        ``full`` takes ``t = 1`` (capped) instead: used when ``f_k`` solves the
        Beltrami equation of ``mu_k`` to round-off (e.g. a start from the
        input's own coefficient, :func:`qcfem.remeshing.driver.remesh`), where ``t0 = 0``.
        """
        if full:
            return min(1.0, self._step_limit(mu_k, direction))
        step = num / den if den > 0 else 0.0
        step = max(step, 0.0)
        if self.options.clip:
            step = min(step, 1.0)
        return min(step, self._step_limit(mu_k, direction))

    def _step_limit(self, mu_k: np.ndarray, direction: np.ndarray) -> float:
        """Largest ``t >= 0`` with ``|mu_k + t d| <= mu_bound`` on every cell of every rank.

        Per cell ``|a + t b|^2 = r^2`` is a quadratic in ``t`` whose positive root
        is ``(-Re(conj(a) b) + sqrt(Re(conj(a) b)^2 + |b|^2 (r^2 - |a|^2))) / |b|^2``
        (real because ``|a| <= r``).
        """
        n = self.num_owned
        a, b = as_complex(mu_k[:n]), as_complex(direction[:n])
        r = self.options.mu_bound
        bb = np.abs(b) ** 2
        ab = (np.conj(a) * b).real
        room = np.maximum(r * r - np.abs(a) ** 2, 0.0)
        moving = bb > 0
        roots = (-ab[moving] + np.sqrt(ab[moving] ** 2 + bb[moving] * room[moving])) / bb[moving]
        local = float(roots.min(initial=np.inf))
        return self.comm.allreduce(local, op=MPI.MIN)


def run_iteration(
    problem: LSQCProblem,
    start: np.ndarray | None,
    options: IterationOptions | None,
    *,
    callback: Callable[[IterationRecord], None] | None = None,
    history_file: str | os.PathLike | None = None,
) -> IterationResult:
    """Build a :class:`QCIteration` on ``problem`` and run it, writing its history.

    The one place the public entry points (:func:`qcfem.teichmuller_map`,
    :func:`qcfem.fenicsx.teichmuller_map_functions`, ``qcfem map`` and
    ``qcfem remesh``) start the iteration (Algorithm 2).

    Args:
        problem: The LSQC problem (boundary data, constraint, structure).
        start: Starting coefficient per local cell; ``None`` starts from 0.
        options: The iteration's options; ``None`` is ``IterationOptions()``.
        callback: Called with each record after the history is written.
        history_file: ``.xdmf`` or ``.bp`` file for every iterate
            (:class:`qcfem.iteration.history.HistoryWriter`); ``None`` writes
            nothing.
    """
    if history_file is None:
        return QCIteration(problem, options, callback=callback).run(start)
    writer = HistoryWriter(history_file)

    def both(record: IterationRecord) -> None:
        writer(record)
        if callback is not None:
            callback(record)

    iteration = QCIteration(problem, options, callback=both)
    with writer:
        writer.attach(iteration)
        return iteration.run(start)
