"""The report of a map: the figures ``qcfem map --report`` writes as JSON.

Two ways to the same figures: on rank 0 from the input and the gathered map
(the numpy API and the command line), or from the distributed data alone by
MPI reductions (a surface made from a distributed dolfinx mesh, which has no
input copy on rank 0: :func:`distributed_figures`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from mpi4py import MPI

from qcfem.geometry.metrics import (
    MuStatistics,
    corner_angles,
    corner_normals,
    largest_turn,
    map_quality,
    mu_statistics,
    normal_turns,
    triangle_ids,
    triangulate,
    within_round_off,
)
from qcfem.geometry.parallel_search import DistributedSurface
from qcfem.geometry.projection import vertex_triangles
from qcfem.iteration.stopping import REASONS
from qcfem.reports import MapReport

if TYPE_CHECKING:
    from qcfem.iteration.qc import IterationResult
    from qcfem.lsqc.problem import LSQCProblem


def _gap(mean: float, top: float) -> float:
    """How far a map is from Teichmüller form (``|mu|`` constant, issue 24), from its
    ``|mu|`` mean and max: ``(max - mean) / mean`` (0 when ``mu = 0``)."""
    return (top - mean) / mean if mean > 0 else 0.0


def map_report(
    problem: LSQCProblem,
    image: np.ndarray | None,
    mu: np.ndarray | None,
    method: str,
    seconds: float,
    iteration: IterationResult | None = None,
    *,
    local_mu: np.ndarray | None = None,
    cell_ids: np.ndarray | None = None,
) -> MapReport:
    """Figures of a computed map, identical on every rank (collective): measured on rank
    0 with the input and the gathered ``image`` and ``mu``, or, given ``local_mu`` (on
    every rank), by :func:`distributed_figures` (``local_mu``, ``cell_ids``).

    Args:
        problem: The problem that computed the map (its ``f`` and ``mu``).
        image: ``(n, 3)`` mapped positions in input order (rank 0, with input).
        mu: ``(m,)`` Beltrami coefficient per input cell (rank 0, with input).
        method: ``"lsqc"`` or ``"teichmuller"``.
        seconds: Wall time of the whole computation.
        iteration: The QC Iteration outcome, for Teichmüller maps.
        local_mu, cell_ids: Nothing gathered (a surface without input, or
            ``gather=False``): as :func:`distributed_figures`.

    Returns:
        A :class:`qcfem.reports.MapReport` (the same on every rank):
        ``vertices``, ``cells``, ``method``, ``constraint``, ``structure``,
        ``qc_distortion`` (``QC_mu(f)`` for the ``mu`` of the last solve),
        ``mu_abs_mean/max/min/std`` (of the map's Beltrami coefficient),
        ``folds`` (cells whose image orientation disagrees with the source
        normal) and ``fold_cells`` (the first 100), ``min_angle_deg``,
        ``max_angle_deg``, ``area_ratio``, ``max_deviation`` (largest distance
        from an output vertex to the input surface over the input's size,
        :func:`qcfem.geometry.metrics.extent`), ``normal_residual``, ``seconds``,
        ``processes``, ``normal_turn_max_deg`` (:class:`qcfem.reports.MapReport`),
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
    figures = _figures(problem, image, mu, local_mu, cell_ids)
    report = None
    if comm.rank == 0:
        assert figures is not None  # measured on rank 0, or reduced on every rank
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
            **figures,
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
            **({} if iteration is None else _iteration_figures(problem, iteration, figures)),
        )
    return comm.bcast(report, root=0)


def _figures(
    problem: LSQCProblem,
    image: np.ndarray | None,
    mu: np.ndarray | None,
    local_mu: np.ndarray | None,
    cell_ids: np.ndarray | None,
) -> dict[str, Any] | None:
    """The map's figures: reduced over the ranks given ``local_mu`` (every rank), else
    measured on rank 0 (``None`` elsewhere)."""
    if local_mu is not None:  # the distributed path: nothing gathered
        return distributed_figures(problem, local_mu, cell_ids)
    return _input_figures(problem, image, mu) if problem.surface.comm.rank == 0 else None


def _input_figures(
    problem: LSQCProblem, image: np.ndarray | None, mu: np.ndarray | None
) -> dict[str, Any]:
    """:func:`mu_statistics` and :func:`map_quality` on rank 0, from the input."""
    source = problem.surface.source  # rank 0 holds the input and the gathered results
    assert source is not None and image is not None and mu is not None
    used = source.used
    magnitude = max(float(np.abs(source.points[used]).max()), float(np.abs(image[used]).max()))
    corners = np.take(source.points, source.cells, axis=0)
    return {
        **mu_statistics(mu),
        **map_quality(source.points, image, source.cells, used),
        "conformal": within_round_off(np.abs(mu), corners, magnitude),
    }


def _iteration_figures(
    problem: LSQCProblem, iteration: IterationResult, figures: dict[str, Any]
) -> dict[str, Any]:
    """The fields of :class:`qcfem.reports.MapReport` only a Teichmüller map has.

    ``figures``: the map's ``mu_abs_mean`` and ``mu_abs_max``, which give its
    :func:`teichmuller_gap`.
    """
    mean, top = figures["mu_abs_mean"], figures["mu_abs_max"]
    return {
        "iterations": iteration.iterations,
        "stop_reason": iteration.reason,
        "stop_detail": REASONS[iteration.reason],
        "best_iteration": iteration.best,
        "teichmuller_gap": _gap(mean, top),
        "stopping": dict(iteration.stopping),
        "solves": iteration.iterations + sum(r.backtracks for r in iteration.history),
        "history": [r.as_dict() for r in iteration.history],
        "timings": problem.timings.as_dict(),
    }


def distributed_figures(
    problem: LSQCProblem, local_mu: np.ndarray, cell_ids: np.ndarray | None = None
) -> dict[str, Any]:
    """The figures of :func:`mu_statistics` and :func:`map_quality`, from distributed data.

    For a surface without input on rank 0 (a distributed dolfinx mesh):
    each rank measures its owned cells and nodes and MPI reductions combine
    them (sums, minima, maxima; ``|mu|`` std in two passes, as numpy's), so
    nothing is gathered.  ``max_deviation``, the distance of an image vertex to
    the source surface, needs the source cells of every rank: it is the
    largest distance over the ranks' parts of the source surface
    (:meth:`qcfem.geometry.parallel_search.DistributedSurface.largest_distance`,
    as the remesh's passes measure theirs), where only the vertices whose walked
    bound exceeds the largest exact distance are searched on the other ranks.
    The same figures as on rank 0, up to round-off.

    Args:
        problem: The solved problem (its surface and map ``f``).
        local_mu: ``(num_local_cells,)`` complex, the map's Beltrami
            coefficient per local cell (ghost rows ignored).
        cell_ids: ``(num_owned_cells,)`` the global index of each owned cell
            for ``fold_cells``; default the surface's global cell numbering.

    Returns:
        ``mu_abs_mean``, ``mu_abs_max``, ``mu_abs_min``, ``mu_abs_std``,
        ``folds``, ``fold_cells`` (the first 100 global indices),
        ``min_angle_deg``, ``max_angle_deg``, ``area_ratio`` and
        ``max_deviation``, the same on every rank.
    """
    surface = problem.surface
    n = surface.num_owned_cells
    ids = surface.cell_input_index[:n] if cell_ids is None else np.asarray(cell_ids)
    source, image, nodes = _local_corners(problem)
    figures: dict[str, Any] = dict(distributed_mu_statistics(surface.comm, np.abs(local_mu[:n])))
    figures.update(_cell_figures(surface.comm, source[:n], image[:n], ids))
    figures["max_deviation"] = _deviation(problem, nodes)
    comm = surface.comm
    magnitude = comm.allreduce(
        max(float(np.abs(source).max(initial=0.0)), float(np.abs(image).max(initial=0.0))),
        op=MPI.MAX,
    )
    mine = within_round_off(np.abs(local_mu[:n]), source[:n], magnitude)
    figures["conformal"] = bool(comm.allreduce(mine, op=MPI.LAND))
    return figures


def _local_corners(problem: LSQCProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source and image corners ``(num_local_cells, k, 3)`` of the local cells, listed
    cyclically, and the image of every local geometry node ``(num_nodes, 3)``."""
    geometry = problem.surface.mesh.geometry
    dofmap = geometry.dofmaps[0]
    image_nodes = np.zeros_like(geometry.x)
    image_nodes[dofmap] = problem.f.x.array.reshape(-1, 3)[problem.V.dofmap.list]
    order = [0, 1, 3, 2] if dofmap.shape[1] == 4 else [0, 1, 2]  # tensor order -> cyclic
    cells = dofmap[:, order]
    return geometry.x[cells], image_nodes[cells], image_nodes


def distributed_mu_statistics(comm: MPI.Comm, a: np.ndarray) -> MuStatistics:
    """:func:`mu_statistics` of the owned cells' ``|mu|`` ``a`` over every rank."""
    count = comm.allreduce(a.size, op=MPI.SUM)
    mean = comm.allreduce(float(a.sum()), op=MPI.SUM) / count
    square = comm.allreduce(float(np.square(a - mean).sum()), op=MPI.SUM)
    return {
        "mu_abs_mean": mean,
        "mu_abs_max": comm.allreduce(float(a.max(initial=-np.inf)), op=MPI.MAX),
        "mu_abs_min": comm.allreduce(float(a.min(initial=np.inf)), op=MPI.MIN),
        "mu_abs_std": float(np.sqrt(square / count)),
    }


def _areas(p: np.ndarray) -> np.ndarray:
    """Areas of cells given by their cyclic corners ``(m, k, 3)`` (quads as two triangles)."""
    area = 0.5 * np.linalg.norm(corner_normals(p[:, :3]), axis=1)
    if p.shape[1] == 4:
        area += 0.5 * np.linalg.norm(corner_normals(p[:, [0, 2, 3]]), axis=1)
    return area


def _cell_figures(
    comm: MPI.Comm, source: np.ndarray, image: np.ndarray, ids: np.ndarray
) -> dict[str, Any]:
    """Folds, angles and area ratio of the owned cells' corners over every rank."""
    dots = np.einsum("ij,ij->i", corner_normals(image), corner_normals(source))
    folded = np.sort(ids[dots <= 0.0])
    first = np.sort(np.concatenate(comm.allgather(folded[:100])))[:100]
    angles = np.degrees(corner_angles(image))
    area = comm.allreduce(np.array([_areas(image).sum(), _areas(source).sum()]), op=MPI.SUM)
    return {
        "folds": comm.allreduce(int(folded.size), op=MPI.SUM),
        "fold_cells": [int(i) for i in first],
        "min_angle_deg": comm.allreduce(float(angles.min(initial=np.inf)), op=MPI.MIN),
        "max_angle_deg": comm.allreduce(float(angles.max(initial=-np.inf)), op=MPI.MAX),
        "area_ratio": float(area[0] / area[1]),
        "normal_turn_max_deg": comm.allreduce(
            largest_turn(normal_turns(source, image)), op=MPI.MAX
        ),
    }


def _deviation(problem: LSQCProblem, image_nodes: np.ndarray) -> float:
    """``max_deviation``: the largest distance of an image vertex to the source surface
    over the source's :func:`qcfem.geometry.metrics.extent`, over every rank (each
    owned node's search starts from a triangle of its own)."""
    surface = problem.surface
    comm = surface.comm
    geometry = surface.mesh.geometry
    owned = geometry.index_map().size_local
    x = geometry.x[:owned]
    centre = comm.allreduce(x.sum(axis=0), op=MPI.SUM) / geometry.index_map().size_global
    radius = float(np.linalg.norm(x - centre, axis=1).max(initial=0.0))
    size = 2.0 * comm.allreduce(radius, op=MPI.MAX)
    dofmap = geometry.dofmaps[0]
    quads = dofmap.shape[1] == 4
    cells = dofmap[:, [0, 1, 3, 2]] if quads else dofmap  # cyclic
    triangles = triangulate(np.asarray(cells, dtype=np.int64))
    cell_map = surface.mesh.topology.index_map(2)
    local = np.arange(cells.shape[0], dtype=np.int32)
    ids = np.asarray(cell_map.local_to_global(local), dtype=np.int64)
    ids = triangle_ids(ids, cell_map.size_global, quads)
    source = DistributedSurface(comm, geometry.x, triangles, ids)
    start = vertex_triangles(triangles, geometry.x.shape[0])[:owned]
    far = source.largest_distance(image_nodes[:owned], start=start)
    return far / size if size > 0 else 0.0
