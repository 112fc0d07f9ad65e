"""The quaternionic QC Iteration (paper, Algorithm 2).

From ``mu_0 = 0`` (or a given start) repeat:

1. the least-squares QC map ``f_k`` for ``mu_k`` (:class:`LSQCProblem`);
2. its Beltrami coefficient (Algorithm 3);
3. ``|mu|`` projected onto its mean, the phase smoothed once (Algorithm 4);
4. the line search ``mu_{k+1} = mu_k + t (mu_smooth - mu_k)`` minimising
   ``QC_mu(f_k)`` over ``t`` (Section 5.4), clipped to ``[0, 1]`` by default;

until ``QC_{mu_k}(f_k) <= tol * area``, the iteration stagnates, or
``max_iter`` solves are done.  The map returned is always the solve of the
coefficient returned.

Everything reuses the problem's compiled forms, PETSc matrix (same nonzero
pattern, so MUMPS keeps its symbolic analysis) and solver.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI

from qcfem.beltrami import BeltramiEvaluator, as_complex, as_pairs, cell_values, set_cell_values
from qcfem.forms import qc as qcforms
from qcfem.problem import LSQCProblem
from qcfem.smoothing import PhaseSmoother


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
        step: The line-search step ``t`` (``None`` when no update was made).
        seconds: Time of each phase in this iteration.
    """

    iteration: int
    qc: float
    qc_line_search: float
    mu_abs_max: float
    mu_abs_mean: float
    step: float | None
    seconds: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        """A JSON-ready dictionary."""
        return {
            "iteration": self.iteration,
            "qc": self.qc,
            "qc_line_search": self.qc_line_search,
            "mu_abs_max": self.mu_abs_max,
            "mu_abs_mean": self.mu_abs_mean,
            "step": self.step,
            "seconds": self.seconds,
        }


@dataclass
class IterationResult:
    """Outcome of :meth:`QCIteration.run`.

    Attributes:
        f: The final map (the problem's ``f``).
        mu: The coefficient ``mu_K`` of the final solve, per local cell.
        beltrami: The Beltrami coefficient of ``f``, per local cell.
        history: One record per iteration.
        reason: ``"converged"``, ``"stagnated"`` or ``"max_iter"``.
    """

    f: dolfinx.fem.Function
    mu: np.ndarray
    beltrami: np.ndarray
    history: list[IterationRecord]
    reason: str

    @property
    def iterations(self) -> int:
        """Number of solves."""
        return len(self.history)


class QCIteration:
    """Teichmüller-type maps by the QC Iteration on an :class:`LSQCProblem`.

    Args:
        problem: The LSQC problem (any constraint and boundary set-up).
        max_iter: Maximum number of LSQC solves.
        tol: Stop when ``QC_mu(f) <= tol * A`` (``A`` the total reference area,
            so ``tol`` is a mean squared Beltrami residual).  ``0`` runs all
            ``max_iter`` iterations.
        stagnation: Stop when the relative decrease of ``QC`` over the last
            iteration is below this (ignored when ``tol == 0``).
        clip: Clip the line-search step to ``[0, 1]`` (keeps ``|mu| < 1``).
        area_weighted: Mean of ``|mu|`` weighted by the source cell areas
            (default the paper's plain mean over cells, Algorithm 4).
        callback: Called with each :class:`IterationRecord`.
    """

    def __init__(
        self,
        problem: LSQCProblem,
        *,
        max_iter: int = 200,
        tol: float = 1e-12,
        stagnation: float = 1e-9,
        clip: bool = True,
        area_weighted: bool = False,
        callback: Callable[[IterationRecord], None] | None = None,
    ) -> None:
        self.problem = problem
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.stagnation = float(stagnation)
        self.clip = clip
        self.callback = callback
        p = problem
        self.beltrami = BeltramiEvaluator(p.f, p.kinv, p.W)
        weights = None
        if area_weighted:
            x = p.surface.local_cell_points()
            weights = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
        self.smoother = PhaseSmoother(p.surface, p.frames.edge_theta, weights)
        self.mu_new = dolfinx.fem.Function(p.W, name="mu_smooth")
        w = ufl.TestFunction(p.surface.dg0_space((3,)))
        self._terms = dolfinx.fem.form(
            qcforms.line_search_terms(p.f, p.mu, self.mu_new, p.kinv, w, p.dx)
        )
        area = qcforms.reference_measure_density(p.kinv) * p.dx
        self.reference_area = self._sum(dolfinx.fem.form(area))

    def _qc_and_step_sums(self) -> tuple[float, float, float]:
        """``QC_{mu_k}(f_k)``, ``<P, R>`` and ``|P|^2`` summed over all ranks, one pass."""
        comm = self.problem.surface.comm
        vec = dolfinx.fem.assemble_vector(self._terms)
        n = vec.index_map.size_local
        local = vec.array[: 3 * n].reshape(n, 3).sum(axis=0)
        total = np.zeros(3)
        comm.Allreduce(local, total, op=MPI.SUM)
        return float(total[0]), float(total[1]), float(total[2])

    def _sum(self, form: dolfinx.fem.Form) -> float:
        comm = self.problem.surface.comm
        return float(comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM))

    def _mu_stats(self, mu: np.ndarray) -> tuple[float, float]:
        comm = self.problem.surface.comm
        a = np.abs(mu[: self.smoother.num_owned])
        vmax = comm.allreduce(float(a.max(initial=0.0)), op=MPI.MAX)
        mean = comm.allreduce(float(a.sum()), op=MPI.SUM) / self.problem.surface.num_input_cells
        return vmax, mean

    def run(self, mu0: np.ndarray | None = None) -> IterationResult:
        """Run the iteration.

        Args:
            mu0: Starting coefficient per local cell (complex); default 0.

        Returns:
            The final map, coefficients and history.
        """
        p = self.problem
        p.set_mu(np.zeros(p.frames.angles.shape[0], complex) if mu0 is None else mu0)
        history: list[IterationRecord] = []
        reason = "max_iter"
        qc_prev = None
        threshold = self.tol * self.reference_area
        for k in range(self.max_iter):
            seconds: dict[str, float] = {}
            a0, s0 = p.timings.assemble, p.timings.solve
            p.solve()
            seconds["assemble"] = p.timings.assemble - a0
            seconds["solve"] = p.timings.solve - s0

            t = time.perf_counter()
            mu_b = as_complex(cell_values(self.beltrami.compute()))
            seconds["beltrami"] = time.perf_counter() - t
            mu_max, mu_mean = self._mu_stats(mu_b)

            t = time.perf_counter()
            set_cell_values(self.mu_new, as_pairs(self.smoother(mu_b)))
            self.mu_new.x.scatter_forward()
            seconds["smooth"] = time.perf_counter() - t

            t = time.perf_counter()
            qc, num, den = self._qc_and_step_sums()
            record = IterationRecord(k, qc, qc, mu_max, mu_mean, None, seconds)
            done = None
            if self.tol > 0 and qc <= threshold:
                done = "converged"
            elif k == self.max_iter - 1:
                done = "max_iter"
            elif self.tol > 0 and qc_prev is not None and qc_prev - qc <= self.stagnation * qc_prev:
                done = "stagnated"
            else:
                record.step, record.qc_line_search = self._step(qc, num, den)
                if self.tol > 0 and record.step == 0.0:
                    done = "stagnated"  # mu unchanged: the next solve would repeat this one
            seconds["line_search"] = time.perf_counter() - t
            for phase in ("beltrami", "smooth", "line_search"):
                setattr(p.timings, phase, getattr(p.timings, phase) + seconds[phase])

            history.append(record)
            if self.callback is not None:
                self.callback(record)
            qc_prev = qc
            if done is not None:
                reason = done
                break

        mu = as_complex(cell_values(p.mu))
        return IterationResult(p.f, mu, mu_b, history, reason)

    def _step(self, qc: float, num: float, den: float) -> tuple[float, float]:
        """Step 4: ``mu_{k+1} = mu_k + t (mu_smooth - mu_k)``; returns (t, QC after).

        ``QC_{mu(t)}(f_k) = 2 int |R - t P|^2 = qc - 4 t <P, R> + 2 t^2 |P|^2`` is
        quadratic in ``t``: its minimiser is ``<P, R> / |P|^2`` and the value after
        the step needs no further assembly.
        """
        p = self.problem
        step = num / den if den > 0 else 0.0
        if self.clip:
            step = min(max(step, 0.0), 1.0)
        mu_k = cell_values(p.mu)
        set_cell_values(p.mu, mu_k + step * (cell_values(self.mu_new) - mu_k))
        p.mu.x.scatter_forward()
        return float(step), qc - 4.0 * step * num + 2.0 * step * step * den
