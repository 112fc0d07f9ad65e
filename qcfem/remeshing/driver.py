"""Quasiconformal remeshing (paper, Section 6.2): same connectivity, better cells.

The QC Iteration (Algorithm 2) under the normal constraint (Section 4.1) maps
the surface to itself, quasiconformally with respect to an ideal reference
structure (Algorithm 5's valence angles by default): the image's cells take
shapes close to the ideal ones, with the distortion spread evenly.  Then:

* *surface fidelity*: the normal constraint is linearised at the source, so
  tangential moves leave a curved surface by a second-order amount.  Every
  interior vertex of the result is projected onto the input triangles (a
  quadrilateral as its two triangles along the diagonal 0-2)
  (:func:`qcfem.geometry.projection.closest_points`) and folds are counted again;
* *no folds*: folded cells of the projected result get their vertices back
  from the input, ring by ring, until none is left (:func:`repair_folds`);
* *never worse*: with ``structure="auto"`` the target angles are blended
  between the source's own angles and the ideal ones
  (:class:`qcfem.lsqc.structure.BlendedStructure`), starting from the ideal:
  the first weight in :data:`AUTO_WEIGHTS` whose projected result is
  fold-free, makes neither the smallest angle nor the share of angles below
  30 degrees worse than the input's, improves one of them, and keeps the
  input within ``max_deviation`` (0.5% of its size) of the output is taken.  Each
  weight starts from ``mu = 0`` (the paper) and, if that result folds, from
  the input's own coefficient (``f_0`` is the identity, fold-free).
  Weight 0 is the native structure, whose result is the input itself, so
  the rule always ends;
* *finishing* (``finish=True``, normal constraint): the map evens out the
  distortion, not the worst cells.  Its result is finished by tangential
  smoothing, with the best sweep count that folds nothing, keeps the input
  within ``max_deviation`` and does not raise the share of angles below 30
  degrees (0 sweeps when none helps), then by accept-if-better moves of
  the vertices with the worst stars (:mod:`qcfem.remeshing.polish`).  Each blend is
  judged after its finishing; the report gives the map's own figures too.

Boundary vertices keep their positions.

Under MPI the maps run on the distributed mesh; the projections, repairs,
finishing passes and figures run on every rank with the same copy of the
input and the map's result, each rank computing a block of the rows
(:mod:`qcfem.parallel`), so that they take as long as the number of
processes allows and give the result of one process.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from qcfem.api import Surface, as_surface, beltrami_coefficient, teichmuller_map
from qcfem.errors import InputError
from qcfem.geometry.metrics import (
    angle_statistics,
    distance_to_surface,
    extent,
    folds,
    largest_distance_to_surface,
    mu_statistics,
    triangulate,
)
from qcfem.geometry.projection import centroid_tree, closest_points
from qcfem.iteration.qc import MU_BOUND, IterationRecord
from qcfem.lsqc.linear import ReusePolicy
from qcfem.lsqc.structure import (
    BlendedStructure,
    EquiangularStructure,
    NativeStructure,
    ReferenceStructure,
    ValenceStructure,
)
from qcfem.mesh.surface import SurfaceMesh
from qcfem.remeshing.polish import best_smoothing, neighbour_mean, polish_angles
from qcfem.remeshing.sliding import BoundaryCurves

#: The QC Iteration limit of a remeshing run.  The map's ``|mu|`` keeps moving
#: towards the Teichmüller map for hundreds of iterations, but the finished
#: remeshed cells do not improve with it; on the kitten scan they get worse
#: (80k cells, smallest angle 20.40, 20.32, 20.17, 20.07 degrees after 10, 20,
#: 30, 50 iterations).  On the 18 shared triangle meshes
#: (``benchmarks/bench_remesh.py --max-iter 20``, against 50) both figures
#: (smallest angle, share below 30 degrees) were at least as good on 12, the
#: smallest angle better on 7 and worse on 5 (by at most 0.65 degrees), the
#: share better on 9 and worse on 2; 200 iterations had taken 7x as long as 50
#: for figures within a few percent either way.
REMESH_MAX_ITER = 20

#: The linear solves of a remeshing run (:class:`qcfem.lsqc.linear.ReusePolicy`):
#: Krylov tolerance ``1e-6`` relative to the identity map's residual instead of
#: the ``1e-10`` of a map.  The result is a mesh, projected onto the input and
#: measured in degrees, not a map compared to round-off.  With the reused factor
#: it needs a third of the factorisations for about as many Krylov iterations
#: (kitten scan, 20 iterations: 80k cells 9 -> 3 factorisations, map 30.7 -> 18.9
#: s; 320k cells 10 -> 4, 152.4 -> 85.7 s; ``benchmarks/README.md``), and the
#: finished meshes were the same to the digits of the figures.  At this
#: tolerance a warm-started solve takes 4-6 iterations with a new factor and
#: 6-8 with the first one, all through the 20 iterations; so a solve refactorises
#: after more than 12 (a jump of ``mu``), not 6, which would buy 1-3 iterations
#: a solve with a factorisation worth 20-40 of them (115k-cell ``igl-3holes``:
#: 4 -> 1 factorisations, 94 -> 133 iterations, map 37.5 -> 31.0 s).
REMESH_REUSE = ReusePolicy(rtol=1e-6, refactor_after=12)

#: Weights of the ideal structure tried by ``structure="auto"``, in order.
AUTO_WEIGHTS = (1.0, 0.5, 0.25, 0.0)

#: Named ideal structures.
STRUCTURES = {
    "valence": ValenceStructure,
    "equiangular": EquiangularStructure,
    "native": NativeStructure,
}


@dataclass
class RemeshResult:
    """A remeshed surface.

    Attributes:
        points: ``(n, 3)`` new vertex positions, input vertex order (rank 0).
        mu: ``(m,)`` Beltrami coefficient of the map from the input, relative
            to the reference structure used (rank 0).
        report: Figures of the input and the result (every rank), see
            :func:`remesh`.
        input_mu: ``(m,)`` Beltrami coefficient of the input itself relative to
            the same structure (rank 0): how far its cells are from the ideal.
        history: Per-iteration records of the accepted run.
    """

    points: np.ndarray | None
    mu: np.ndarray | None
    report: dict
    input_mu: np.ndarray | None = None
    history: list[IterationRecord] = field(default_factory=list)


def project_to_surface(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    tree: cKDTree | None = None,
    comm: MPI.Comm | None = None,
) -> np.ndarray:
    """``image`` with the ``movable`` vertices moved to their closest points on the source.

    ``tree`` is the source's :func:`qcfem.geometry.projection.centroid_tree`, when projecting
    repeatedly onto the same surface; ``comm``: ranks that share the work
    (:func:`qcfem.geometry.projection.closest_points`).
    """
    out = image.copy()
    triangles = triangulate(cells)
    out[movable] = closest_points(image[movable], source, triangles, tree=tree, comm=comm)[0]
    return out


def repair_folds(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    relax: int = 3,
    tree: cKDTree | None = None,
    comm: MPI.Comm | None = None,
) -> tuple[np.ndarray, int]:
    """Remove the folds of a remeshed image, locally.

    Around the folded cells (their vertices, growing by one ring each pass),
    first ``relax`` passes move the vertices to the mean of their neighbours,
    projected onto the source surface (a local Laplacian relaxation, which
    usually untangles a fold and keeps the cells good); what is still folded
    then gets its input positions back, ring by ring.  The input is
    fold-free, so the loop ends.

    ``tree`` is the source's :func:`qcfem.geometry.projection.centroid_tree` (built here
    when not given); ``comm``: ranks that share the projections
    (:func:`qcfem.geometry.projection.closest_points`).

    Returns:
        The repaired image and the number of vertices moved by the repair.
    """
    tree = centroid_tree(source, triangulate(cells)) if tree is None else tree
    out = image.copy()
    touched = np.zeros(source.shape[0], dtype=bool)
    region = np.zeros_like(touched)
    for attempt in range(relax + source.shape[0]):
        bad = folds(source, out, cells)
        if bad.size == 0:
            return out, int(touched.sum())
        grow = np.zeros_like(touched)
        grow[cells[bad].ravel()] = True
        grow[cells[np.any(grow[cells], axis=1)].ravel()] = True  # and their neighbours
        region |= grow & movable
        if not region.any():
            break
        if attempt < relax:
            target = neighbour_mean(out, cells)[region]
            found = closest_points(target, source, triangulate(cells), tree=tree, comm=comm)
            out[region] = found[0]
        else:
            out[region] = source[region]
        touched |= region
    out[movable] = source[movable]
    return out, int(movable.sum())


def restore_fidelity(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    limit: float,
    comm: MPI.Comm | None = None,
) -> tuple[np.ndarray, int]:
    """Put input vertices back where the input is farther than ``limit`` from the output.

    A remeshed surface whose vertices lie on the input can still cut across
    a sharp or strongly curved region, leaving input vertices off it.  Those
    vertices (then their neighbours, ring by ring) get their input positions
    back until every input vertex is within ``limit`` (a distance) of the
    output; the input itself satisfies that, so the loop ends.  ``comm``: ranks
    that share the distances (:func:`qcfem.geometry.metrics.distance_to_surface`).

    Returns:
        The image and the number of vertices put back.
    """
    out = image.copy()
    back = np.zeros(source.shape[0], dtype=bool)
    near = np.arange(source.shape[0])
    while True:
        distances = distance_to_surface(source, out, cells, near=near, within=limit, comm=comm)
        far = distances > limit
        if not far.any():
            return out, int(back.sum())
        new = far & movable & ~back
        if not new.any():  # grow by one ring around what is still far
            new[cells[np.any(far[cells], axis=1)].ravel()] = True
            new &= movable & ~back
            if not new.any():
                out[movable] = source[movable]
                return out, int(movable.sum())
        out[new] = source[new]
        back |= new


def _unslide_folds(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    curves: BoundaryCurves,
    movable: np.ndarray,
    tree: cKDTree,
    comm: MPI.Comm | None = None,
) -> tuple[np.ndarray, int]:
    """Give sliding boundary vertices of still-folded cells their input positions back.

    :func:`repair_folds` moves interior vertices only; a fold that a sliding
    vertex causes is undone here, ring by ring, then repaired again.
    """
    out, back = image.copy(), np.zeros(source.shape[0], dtype=bool)
    while True:
        bad = folds(source, out, cells)
        if bad.size == 0:
            return out, int(back.sum())
        near = np.zeros_like(back)
        near[cells[bad].ravel()] = True
        near[cells[np.any(near[cells], axis=1)].ravel()] = True
        new = near & curves.sliding & ~back
        if not new.any():
            new = curves.sliding & ~back  # the last resort: every sliding vertex
            if not new.any():
                return out, int(back.sum())
        out[new] = source[new]
        back |= new
        out, _ = repair_folds(out, source, cells, movable, tree=tree, comm=comm)


@dataclass(frozen=True)
class _Input:
    """What the passes after a map need of the input, on every rank."""

    points: np.ndarray
    cells: np.ndarray
    used: np.ndarray
    boundary_vertices: np.ndarray
    boundary_edges: np.ndarray

    @classmethod
    def broadcast(cls, surface: SurfaceMesh) -> _Input:
        """Rank 0's validated input, on every rank of the surface's communicator."""
        src = surface.source
        fields = None
        if src is not None:
            fields = (src.points, src.cells, src.used, src.boundary_vertices, src.boundary_edges)
        return cls(*surface.comm.bcast(fields, root=0))


def _figures(src: _Input, image: np.ndarray, comm: MPI.Comm | None = None) -> dict:
    """Quality of ``image`` against the input (``comm``: ranks that share the work)."""
    used = src.used
    size = extent(src.points[used])
    out = {f"output_{k}": v for k, v in angle_statistics(image, src.cells).items()}
    out["folds"] = int(folds(src.points, image, src.cells).size)
    near = np.flatnonzero(used)  # each vertex is near its own image
    out["deviation_output_to_input"] = (
        largest_distance_to_surface(image[used], src.points, src.cells, near=near, comm=comm) / size
    )
    out["deviation_input_to_output"] = (
        largest_distance_to_surface(src.points[used], image, src.cells, near=near, comm=comm) / size
    )
    return out


def _ideal(structure: str | ReferenceStructure) -> tuple[ReferenceStructure, tuple[float, ...]]:
    """The ideal structure and the blend weights to try."""
    if isinstance(structure, ReferenceStructure):
        return structure, (1.0,)
    if structure == "auto":
        return ValenceStructure(), AUTO_WEIGHTS
    if structure not in STRUCTURES:
        choices = ", ".join(["auto", *STRUCTURES])
        raise InputError(f"structure must be one of {choices}, got {structure!r}")
    return STRUCTURES[structure](), (1.0,)


def remesh(
    surface: Surface,
    cells: np.ndarray | None = None,
    *,
    structure: str | ReferenceStructure = "auto",
    constraint: str = "normal",
    max_iter: int = REMESH_MAX_ITER,
    tol: float = 5e-3,
    project: bool = True,
    max_deviation: float = 5e-3,
    finish: bool = True,
    slide_boundary: bool = False,
    petsc_options: dict | None = None,
    reuse: ReusePolicy | None = REMESH_REUSE,
    callback: Callable[[IterationRecord], None] | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> RemeshResult:
    """Remesh a surface by a quasiconformal map onto itself (paper, Section 6.2).

    Args:
        surface: SurfaceMesh, mesh file or ``(n, 3)`` points (with ``cells``).
        cells: Cells, when ``surface`` is an array.
        structure: ``"auto"`` (valence angles, blended towards the input's own
            until the smallest angle does not get worse), ``"valence"``,
            ``"equiangular"``, ``"native"`` or a :class:`ReferenceStructure`.
        constraint: ``"normal"`` (stay on the surface, Section 4.1) or
            ``"area"`` (keep the area, 4.2: the shape may round off; the
            report says how far).
        max_iter, tol: QC Iteration limits (:func:`qcfem.teichmuller_map`).
        project: Project interior vertices onto the input surface.
        max_deviation: Keep the input within this distance of the output
            (over the input's size) under the normal constraint: vertices
            where the remeshed surface cuts across a curved or sharp region
            go back to their input positions (:func:`restore_fidelity`), and
            with ``structure="auto"`` a blend must meet it.
        finish: Under the normal constraint, on triangle meshes, finish the map's result by
            tangential smoothing (the best admissible sweep count, which may
            be 0) and local accept-if-better moves of the worst vertices
            (:mod:`qcfem.remeshing.polish`); the report keeps the map's own figures
            as ``map_min_angle_deg`` and ``map_share_below_30_deg``.
        slide_boundary: Let boundary vertices slide along their boundary
            loop (:class:`qcfem.remeshing.sliding.BoundaryCurves`: corners and two
            vertices of a smooth loop stay fixed; under the normal
            constraint).
        petsc_options: Solver options.
        reuse: The linear solves' reuse policy (default :data:`REMESH_REUSE`:
            Krylov tolerance ``1e-6``; ``None`` is that of a map, ``1e-10``).
        callback: Called with each iteration's record.
        comm: Communicator for a new mesh.

    Returns:
        The new positions, the Beltrami coefficient and a report with the map
        report's ``|mu|`` statistics, ``input_*`` and ``output_*`` angle
        statistics (min, max, std, share below 30 degrees), ``folds``,
        ``deviation_output_to_input`` and ``deviation_input_to_output`` (the
        largest distance of a vertex of one to the other surface over the
        input's size, :func:`qcfem.geometry.metrics.extent`), ``structure`` (the one
        used), ``weight`` (its blend weight), ``tried`` (every weight tried
        with its figures), ``iterations``, ``stop_reason``, ``solver`` (what
        the accepted run's linear solves did, as in a map's report),
        ``best_iteration``, ``vertices_put_back`` (by :func:`repair_folds`),
        ``input_mu_abs_*`` (the input's own ``|mu|`` against the structure),
        ``finish_sweeps`` and ``finish_vertices_polished`` (what ``finish``
        did), ``seconds``, and of them ``seconds_map`` (the QC Iterations) and
        ``seconds_finish`` (the finishing passes; the rest is projection,
        repairs and figures).
    """
    t0 = time.perf_counter()
    if constraint not in ("normal", "area"):
        raise InputError(f"remeshing needs the normal or area constraint, got {constraint!r}")
    s = as_surface(surface, cells, comm)
    ideal, weights = _ideal(structure)
    comm = s.comm
    if slide_boundary and constraint != "normal":
        raise InputError("sliding boundary vertices need the normal constraint")
    # the passes after each map run on every rank, each computing a block of the rows
    src = _Input.broadcast(s)
    base = {f"input_{k}": v for k, v in angle_statistics(src.points, src.cells).items()}
    movable = src.used & ~src.boundary_vertices
    tree = centroid_tree(src.points, triangulate(src.cells))
    limit = max_deviation * extent(src.points[src.used])
    curves = fixed = sliding = None
    if slide_boundary:
        curves = BoundaryCurves(src.points, src.boundary_edges)
        fixed = curves.fixed if comm.rank == 0 else None
        sliding = [int(curves.fixed.sum()), int(curves.sliding.sum())]

    # the finishing passes are written for triangles
    finishing = finish and constraint == "normal" and project and s.cell_type == "triangle"
    clock = {"map": 0.0, "finish": 0.0}  # seconds spent in the maps and in finishing

    def finished(image: np.ndarray) -> tuple[np.ndarray, dict]:
        """The map's result after the finishing passes, and what they did."""
        angles = angle_statistics(image, src.cells)
        info = {
            "map_min_angle_deg": angles["min_angle_deg"],
            "map_share_below_30_deg": angles["share_below_30_deg"],
            "finish_sweeps": 0,
            "finish_vertices_polished": 0,
        }
        if not finishing:
            return image, info
        t_finish = time.perf_counter()
        out, info = _finish(image, angles, info)
        clock["finish"] += time.perf_counter() - t_finish
        return out, info

    def _finish(image: np.ndarray, angles: dict, info: dict) -> tuple[np.ndarray, dict]:
        """:func:`finished`'s passes, given the map's angle figures."""
        # smoothing then polishing, else polishing alone; each only if neither figure
        # gets worse after the fidelity check puts vertices back
        pts, tri = src.points, src.cells
        for smooth in (True, False):
            out, sweeps = image, 0
            if smooth:
                out, sweeps = best_smoothing(out, pts, tri, movable, limit, tree=tree, comm=comm)
            out, polished = polish_angles(out, pts, tri, movable, tree=tree, comm=comm)
            out, kept = restore_fidelity(out, pts, tri, movable, limit, comm=comm)
            out, again = repair_folds(out, pts, tri, movable, tree=tree, comm=comm)
            figures = angle_statistics(out, tri)
            if (
                figures["min_angle_deg"] >= angles["min_angle_deg"]
                and figures["share_below_30_deg"] <= angles["share_below_30_deg"]
                and folds(pts, out, tri).size == 0
            ):
                info.update(finish_sweeps=sweeps, finish_vertices_polished=polished)
                info["finish_vertices_put_back"] = kept + again
                return out, info
        return image, info

    def attempt(structure_w: ReferenceStructure, start: str) -> tuple[dict, list, np.ndarray]:
        """One QC Iteration run and its projected, measured result (every rank)."""
        mu0 = None
        if start == "input":  # the input's own coefficient: f_0 is the identity
            mu0 = beltrami_coefficient(
                s, image=src.points if comm.rank == 0 else None, structure=structure_w
            )
            if comm.rank == 0:
                modulus = np.abs(mu0)
                mu0 = np.where(modulus > MU_BOUND, mu0 * MU_BOUND / modulus, mu0)
        t_map = time.perf_counter()
        result = teichmuller_map(
            s,
            mu0=mu0,
            structure=structure_w,
            constraint=constraint,
            fixed=fixed,
            max_iter=max_iter,
            tol=tol,
            petsc_options=petsc_options,
            reuse=reuse,
            callback=callback,
        )
        clock["map"] += time.perf_counter() - t_map
        # the factor and matrices are not needed again: free them before the finishing
        # passes (collective; out of core, this removes the factor's files)
        result.problem.destroy()
        keys = ("iterations", "stop_reason", "best_iteration", "solver")
        run = {k: result.report[k] for k in keys}
        image = np.empty_like(src.points)
        if comm.rank == 0:
            image[:] = result.points
        comm.Bcast(image, root=0)
        pts, tri = src.points, src.cells
        if curves is not None:
            image = curves.project(image)
        if project and constraint == "normal":
            image = project_to_surface(image, pts, tri, movable, tree, comm=comm)
        image, reverted = repair_folds(image, pts, tri, movable, tree=tree, comm=comm)
        if curves is not None:
            image, back = _unslide_folds(image, pts, tri, curves, movable, tree, comm=comm)
            reverted += back
        if constraint == "normal" and max_deviation > 0:
            either = movable if curves is None else movable | curves.sliding
            image, kept = restore_fidelity(image, pts, tri, either, limit, comm=comm)
            image, again = repair_folds(image, pts, tri, movable, tree=tree, comm=comm)
            reverted += kept + again
        image, info = finished(image)
        run["vertices_put_back"] = reverted
        run.update(info)
        return {"start": start, **run, **_figures(src, image, comm)}, result.history, image

    def acceptable(figures: dict) -> bool:
        """Fold-free, neither figure worse than the input's, one of them better."""
        low, share = figures["output_min_angle_deg"], figures["output_share_below_30_deg"]
        low0, share0 = base["input_min_angle_deg"], base["input_share_below_30_deg"]
        better = low > low0 * (1 + 1e-6) or share < share0 - 1e-9  # not round-off
        close = figures["deviation_input_to_output"] <= max_deviation
        return figures["folds"] == 0 and low >= low0 and share <= share0 and better and close

    tried = []
    for weight in weights:
        used_structure = BlendedStructure(ideal, weight) if len(weights) > 1 else ideal
        if weight == 0.0:  # the native structure maps the input onto itself
            image, info = finished(src.points.copy())
            figures = _figures(src, image, comm)
            run = {"start": "input", "iterations": 0, "stop_reason": "native", "best_iteration": 0}
            run["vertices_put_back"], run["solver"] = 0, None  # no map, no solve
            run.update(info)
            history = []
            tried.append({"weight": weight, **run, **figures})
            break
        # the paper's start (mu = 0) first; if its result folds, start from the input
        # (fold-free, and the iteration keeps its best iterate fold-free)
        candidates = []
        for start in ("zero", "input"):
            figures, history, image = attempt(used_structure, start)
            tried.append({"weight": weight, **figures})
            candidates.append((figures, history, image))
            if figures["folds"] == 0:
                break
        good = [c for c in candidates if acceptable(c[0])]
        pick = max(good or candidates, key=lambda c: (-c[0]["folds"], c[0]["output_min_angle_deg"]))
        figures, history, image = pick
        keys = ("start", "iterations", "stop_reason", "best_iteration", "vertices_put_back")
        keys += ("solver",)
        keys += tuple(k for k in figures if k.startswith(("map_", "finish_")))
        run = {k: figures[k] for k in keys}
        if good or len(weights) == 1:
            break
    image = image if comm.rank == 0 else None  # as the map's points: rank 0
    mu = beltrami_coefficient(s, image=image, structure=used_structure)
    input_mu = beltrami_coefficient(
        s, image=src.points if comm.rank == 0 else None, structure=used_structure
    )
    report = None
    if comm.rank == 0:
        report = {
            "vertices": int(s.num_input_vertices),
            "cells": int(s.num_input_cells),
            "constraint": constraint,
            "components": s.summary.get("components"),
            "slide_boundary": bool(slide_boundary),
            "boundary_vertices_fixed": None if sliding is None else sliding[0],
            "boundary_vertices_sliding": None if sliding is None else sliding[1],
            "boundary_loops": s.summary.get("boundary_loops"),
            "structure": used_structure.name,
            "weight": weight,
            **base,
            **figures,
            **mu_statistics(mu),
            **{f"input_{k}": v for k, v in mu_statistics(input_mu).items()},
            **run,
            "tried": tried,
            "processes": comm.size,
        }
    report = comm.bcast(report, root=0)
    report["seconds"] = time.perf_counter() - t0
    report["seconds_map"] = clock["map"]
    report["seconds_finish"] = comm.bcast(clock["finish"], root=0)
    return RemeshResult(image, mu, report, input_mu, history)
