"""The report of a map: the figures ``qcfem map --report`` writes as JSON."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from qcfem.geometry.metrics import map_quality, mu_statistics
from qcfem.iteration.stopping import REASONS
from qcfem.reports import MapReport

if TYPE_CHECKING:
    from qcfem.iteration.qc import IterationResult
    from qcfem.lsqc.problem import LSQCProblem


def teichmuller_gap(mu: np.ndarray) -> float:
    """How far ``mu`` is from Teichmüller form (``|mu|`` constant, issue 24).

    ``(|mu| max - |mu| mean) / |mu| mean`` over the cells (0 when ``mu = 0``).
    """
    a = np.abs(mu)
    mean = float(a.mean()) if a.size else 0.0
    return (float(a.max()) - mean) / mean if mean > 0 else 0.0


def map_report(
    problem: LSQCProblem,
    image: np.ndarray | None,
    mu: np.ndarray | None,
    method: str,
    seconds: float,
    iteration: IterationResult | None = None,
) -> MapReport:
    """Figures of a computed map, identical on every rank.

    Args:
        problem: The problem that computed the map (its ``f`` and ``mu``).
        image: ``(n, 3)`` mapped positions in input order (rank 0).
        mu: ``(m,)`` Beltrami coefficient of the map per input cell (rank 0).
        method: ``"lsqc"`` or ``"teichmuller"``.
        seconds: Wall time of the whole computation.
        iteration: The QC Iteration outcome, for Teichmüller maps.

    Returns:
        A :class:`qcfem.reports.MapReport` (the same on every rank):
        ``vertices``, ``cells``, ``method``, ``constraint``, ``structure``,
        ``qc_distortion`` (``QC_mu(f)`` for the ``mu`` of the last solve),
        ``mu_abs_mean/max/min/std`` (of the map's Beltrami coefficient),
        ``folds`` (cells whose image orientation disagrees with the source
        normal) and ``fold_cells`` (the first 100), ``min_angle_deg``,
        ``max_angle_deg``, ``area_ratio``, ``max_deviation`` (largest distance
        from an output vertex to the input surface over the input's size,
        :func:`qcfem.geometry.metrics.extent`: rotation-invariant, unlike a bounding
        box diagonal), ``normal_residual``, ``seconds``, ``processes``,
        ``solver`` (the strategy, ``"direct"`` or ``"reuse"``, with its
        counters: ``solves``, ``factorisations``, ``krylov_iterations``,
        ``retries``, :class:`qcfem.lsqc.linear.SolverStats`, and the Krylov
        method);
        Teichmüller maps add ``iterations``, ``stop_reason`` (a key of
        :data:`qcfem.iteration.stopping.REASONS`) with its meaning ``stop_detail``,
        ``best_iteration`` (the returned iterate: fewest folds, then lowest
        ``|mu|`` max up to a band, then lowest QC), ``teichmuller_gap``
        (``(|mu| max - |mu| mean) / |mu| mean``: 0 in Teichmüller form), ``stopping`` (the
        tolerances), ``solves`` (iterations plus backtracks), ``history`` and
        ``timings``.
    """
    surface = problem.surface
    comm = surface.comm
    qc = problem.qc_distortion()
    normal_residual = problem.normal_residual()
    report = None
    if comm.rank == 0:
        source = surface.source
        # rank 0 holds the input and the gathered results
        assert source is not None and image is not None and mu is not None
        report = MapReport(
            vertices=int(surface.num_input_vertices),
            cells=int(surface.num_input_cells),
            cell_type=surface.cell_type,
            method=method,
            constraint=problem.constraint,
            structure=problem.structure.name,
            prescribed_coordinates=int(problem.num_prescribed),
            pinned_vertex=bool(problem.pinned),
            qc_distortion=qc,
            **mu_statistics(mu),
            **map_quality(source.points, image, source.cells, source.used),
            normal_residual=normal_residual,
            seconds=seconds,
            setup_seconds=problem.timings.setup,
            processes=comm.size,
            mesh=dict(surface.summary),
            solver={
                "strategy": problem.system.solver,
                "krylov": problem.system.ksp.getType() if problem.system.reusing else None,
                **problem.timings.solver.as_dict(),
            },
            **({} if iteration is None else _iteration_figures(problem, iteration, mu)),
        )
    return comm.bcast(report, root=0)


def _iteration_figures(
    problem: LSQCProblem, iteration: IterationResult, mu: np.ndarray
) -> dict[str, Any]:
    """The fields of :class:`qcfem.reports.MapReport` only a Teichmüller map has."""
    return {
        "iterations": iteration.iterations,
        "stop_reason": iteration.reason,
        "stop_detail": REASONS[iteration.reason],
        "best_iteration": iteration.best,
        "teichmuller_gap": teichmuller_gap(mu),
        "stopping": dict(iteration.stopping),
        "solves": iteration.iterations + sum(r.backtracks for r in iteration.history),
        "history": [r.as_dict() for r in iteration.history],
        "timings": problem.timings.as_dict(),
    }
