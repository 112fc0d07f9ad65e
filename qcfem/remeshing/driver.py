"""Quasiconformal remeshing (paper, Section 6.2): same connectivity, better cells.

The QC Iteration (Algorithm 2) under the normal constraint (Section 4.1) maps
the surface to itself, quasiconformally with respect to an ideal reference
structure (Algorithm 5's valence angles by default): the image's cells take
shapes close to the ideal ones, with the distortion spread evenly.
:func:`remesh` runs, for each blend weight it tries, the pipeline

    map -> project -> repair -> restore fidelity -> measure -> accept

and finishes the run it takes (``finish -> uncross -> measure``),

whose passes after the map live in :mod:`qcfem.remeshing.passes`:

* *surface fidelity*: the normal constraint is linearised at the source, so
  tangential moves leave a curved surface by a second-order amount.  Every
  interior vertex of the result is projected onto the input triangles (a
  quadrilateral as its two triangles along the diagonal 0-2)
  (:func:`qcfem.geometry.projection.closest_points`) and folds are counted again;
* *no folds*: folded cells of the projected result get their vertices back
  from the input, ring by ring, until none is left
  (:func:`qcfem.remeshing.passes.repair_folds`);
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
  the rule always ends.  A weight whose map is not acceptable after
  :data:`PROBE` iterations is given up there (``igl-camelhead``: three
  weights tried in 30 iterations instead of 59);
* *finishing* (``finish=True``, normal constraint): the map evens out the
  distortion, not the worst cells.  Its result is finished by tangential
  smoothing, with the best sweep count that folds nothing, keeps the input
  within ``max_deviation`` and does not raise the share of angles below 30
  degrees (0 sweeps when none helps), then by accept-if-better moves of
  the vertices with the worst stars that keep the input near the surface
  (:mod:`qcfem.remeshing.polish`).  The passes never make a result worse, so
  each blend is judged before them and only the run taken is finished (the
  finishing took 12 of 16 s on ``fertility-femus`` when every run was); the
  report gives the map's own figures too;
* *no new crossings*: where two sheets come closer than a cell's size, a move
  along one can take cells through the other; the run taken has those moves
  taken back (:func:`qcfem.remeshing.passes.uncross`).

Boundary vertices keep their positions.

Under MPI the maps run on the distributed mesh, and the passes after them on
each rank's part of it (:mod:`qcfem.remeshing.halo`): no rank holds the whole
input, and the result is that of one process from the same map (the exceptions,
all round-off, are listed in :mod:`qcfem.remeshing.passes`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import dolfinx.la
import numpy as np
from mpi4py import MPI

from qcfem.api import (
    Surface,
    as_surface,
    beltrami_coefficient,
    local_beltrami,
    local_mu,
    map_problem,
    map_result,
)
from qcfem.errors import InputError
from qcfem.fenicsx import FunctionBoundary
from qcfem.geometry.metrics import MuStatistics, mu_statistics
from qcfem.iteration.qc import IterationRecord, run_iteration
from qcfem.lsqc.beltrami import mu_to_input
from qcfem.lsqc.problem import LSQCProblem
from qcfem.lsqc.structure import (
    BlendedStructure,
    EquiangularStructure,
    NativeStructure,
    ReferenceStructure,
    ValenceStructure,
)
from qcfem.mesh.surface import SurfaceMesh
from qcfem.options import RemeshOptions, with_overrides
from qcfem.post.output import input_cells
from qcfem.post.parallel_output import write_result
from qcfem.post.report import distributed_mu_statistics
from qcfem.remeshing import passes
from qcfem.remeshing.halo import Halo
from qcfem.remeshing.passes import RemeshInput
from qcfem.remeshing.sliding import position_marker
from qcfem.reports import (
    FinishFigures,
    MuFigures,
    RemeshReport,
    RemeshRun,
    TriedRun,
)

__all__ = ["AUTO_WEIGHTS", "STRUCTURES", "RemeshResult", "remesh"]

#: Weights of the ideal structure tried by ``structure="auto"``, in order.
AUTO_WEIGHTS = (1.0, 0.5, 0.25, 0.0)

#: Under ``structure="auto"`` each blend's map is judged after this many QC
#: iterations too: one that is not acceptable then is given up (it seldom becomes
#: so); an acceptable one runs on undisturbed.
PROBE = 5

#: Named ideal structures.
STRUCTURES: dict[str, type[ReferenceStructure]] = {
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
        source: ``(n, 3)`` the input's vertex positions (rank 0).
        cells: ``(m, 3)`` or ``(m, 4)`` the input's cells, as listed (rank 0).
        local_points: ``(num_local_nodes, 3)`` the new positions of this rank's
            geometry nodes (every rank).
        local_mu: ``(num_local_cells,)`` the coefficient on this rank's cells
            (every rank; dolfinx's vertex order).
        surface: The distributed input.

    ``points``, ``mu``, ``input_mu``, ``source`` and ``cells`` are ``None`` everywhere
    when the result is not gathered (:func:`remesh`'s ``gather``).
    """

    points: np.ndarray | None
    mu: np.ndarray | None
    report: RemeshReport
    input_mu: np.ndarray | None = None
    history: list[IterationRecord] = field(default_factory=list)
    source: np.ndarray | None = None
    cells: np.ndarray | None = None
    local_points: np.ndarray | None = None
    local_mu: np.ndarray | None = None
    surface: SurfaceMesh | None = None

    def local_image(self) -> np.ndarray:
        """``(num_local_nodes, 3)`` the new positions of this rank's geometry nodes."""
        assert self.local_points is not None  # set by remesh
        return self.local_points

    def save(self, path: str | os.PathLike[str]) -> list[Path]:
        """Write the remeshed surface with every field ``qcfem remesh`` writes (collective).

        As :meth:`qcfem.MapResult.save` (:func:`qcfem.post.parallel_output.write_result`):
        ``.bp``, and ``.xdmf`` of a distributed surface or of a result not gathered,
        from every rank; the other formats by rank 0, in the input's vertex and cell
        order.

        Returns:
            The files written (every rank).

        Raises:
            MeshError: The file could not be written.
        """
        assert self.surface is not None and self.local_points is not None  # set by remesh
        return write_result(
            path, self.surface, self.local_points, self.local_mu, self.points, self.mu
        )


def _from_nodes(halo: Halo, surface: SurfaceMesh, nodes: np.ndarray) -> np.ndarray:
    """Rows of the local vertices from ``(num_local_nodes, ...)`` values of ``surface``'s
    geometry nodes, each owned node's row taken (collective)."""
    n = surface.mesh.geometry.index_map().size_local
    out = np.zeros((halo.vertices.size, *nodes.shape[1:]), dtype=nodes.dtype)
    out[halo.local(surface.node_input_index[:n])] = nodes[:n]
    return halo.update(out)


def _to_nodes(halo: Halo, surface: SurfaceMesh, values: np.ndarray) -> np.ndarray:
    """``(num_local_nodes, 3)`` rows of ``surface``'s geometry nodes, owned and ghost, from
    the local vertices' ``(n_local, 3)`` ``values`` (collective)."""
    geometry = surface.mesh.geometry
    imap = geometry.index_map()
    n = imap.size_local
    vector = dolfinx.la.vector(imap, 3)
    vector.array.reshape(-1, 3)[:n] = values[halo.local(surface.node_input_index[:n])]
    vector.scatter_forward()
    return np.array(vector.array.reshape(-1, 3))


@dataclass(frozen=True)
class Seconds:
    """Wall time of one run, in the maps and in the finishing passes."""

    map: float = 0.0
    finish: float = 0.0

    def __add__(self, other: Seconds) -> Seconds:
        return Seconds(self.map + other.map, self.finish + other.finish)


@dataclass(frozen=True)
class Candidate:
    """One run of a blend: its report entry, iteration history, image (every rank), time."""

    run: RemeshRun
    history: list[IterationRecord]
    image: np.ndarray
    seconds: Seconds


class _Rejected(Exception):  # noqa: N818  (not an error: the probe's verdict)
    """A probing run's map is not acceptable after :data:`PROBE` iterations."""

    def __init__(self, candidate: Candidate) -> None:
        super().__init__("probe not acceptable")
        self.candidate = candidate


@dataclass(frozen=True)
class Blend:
    """The runs of one blend weight and the one taken.

    Attributes:
        weight: Weight of the ideal structure.
        structure: The (blended) structure the runs mapped to.
        candidates: The runs, in the order tried.
        chosen: The run taken.
        final: Whether the remesh stops at this weight (a run was acceptable,
            the only weight, or the native structure).
    """

    weight: float
    structure: ReferenceStructure
    candidates: tuple[Candidate, ...]
    chosen: Candidate
    final: bool


@dataclass(frozen=True)
class MapPass:
    """The QC Iteration of one run and the passes after it (:mod:`qcfem.remeshing.passes`).

    The runs share one problem (its forms, matrices and solver,
    :meth:`qcfem.lsqc.problem.LSQCProblem.set_structure`), whose factor is freed
    after each run; :meth:`close` destroys it, before the finishing passes.  With a
    sliding boundary, the runs with the boundary kept fixed (``fixed``) share a second
    one.

    Attributes:
        surface: The distributed input.
        src: The input on every rank.
        callback: Called with each iteration's record; its ``begin(label)``, if it
            has one, before each run with the run's structure and start.
    """

    surface: SurfaceMesh
    src: RemeshInput
    callback: Callable[[IterationRecord], None] | None
    _shared: dict[str, LSQCProblem] = field(default_factory=dict)

    def __call__(
        self, structure: ReferenceStructure, start: str, probe: bool = False, fixed: bool = False
    ) -> Candidate:
        """Map from ``start`` (``"zero"``: ``mu = 0``; ``"input"``: the input's own
        coefficient, ``f_0`` the identity), then project, repair and restore
        (:mod:`qcfem.remeshing.passes`).  With ``probe``, the run stops after
        :data:`PROBE` iterations if its map then is not acceptable (stop reason
        ``"probe"``); an acceptable one goes on undisturbed.  ``fixed``: with a
        sliding boundary, keep it fixed in this run."""
        src, options = self.src, self.src.options
        mu0 = self._input_mu(structure) if start == "input" else None
        label = f"{structure.name}, from {'mu = 0' if start == 'zero' else 'the input'}"
        self._begin(label + (", boundary fixed" if fixed else ""))
        t_map = time.perf_counter()
        problem = self._problem(structure, fixed)
        try:
            callback = self._probe(problem, start, t_map, fixed) if probe else self.callback
            try:
                outcome = run_iteration(problem, mu0, options.iteration, callback=callback)
            except _Rejected as rejected:
                return rejected.candidate
            result = map_result(problem, "teichmuller", t_map, outcome, gather=src.halo is None)
        except BaseException:
            self.close()
            raise
        finally:
            if self._shared:  # the factor is freed after each run (collective; out of
                problem.system.release()  # core, this removes the factor's files)
        report = result.report
        return self._candidate(
            result.points if src.halo is None else result.local_image(),
            start,
            (report["iterations"], report["stop_reason"], report["best_iteration"]),
            report["solver"],
            result.history,
            time.perf_counter() - t_map,
            fixed,
        )

    def _problem(self, structure: ReferenceStructure, fixed: bool = False) -> LSQCProblem:
        """The map's problem, the previous run's with ``structure``'s frames if there is
        one: with a sliding boundary (and not ``fixed``), only its fixed vertices are
        prescribed (rank 0's array; for a distributed input, marked by position)."""
        key = "fixed" if fixed else "problem"
        shared = self._shared.get(key)
        if shared is not None:
            shared.set_structure(structure)
            return shared
        curves, surface, options = self.src.curves, self.surface, self.src.options
        if fixed:
            curves = None  # every boundary vertex where it is
        creases = self.src.creases  # prescribed too, where they are
        if not surface.has_input and (curves is not None or creases.size):
            boundary = FunctionBoundary(
                fixed=None if curves is None else _boundary_marker(self.src),
                also=_crease_marker(self.src) if creases.size else None,
            )
            problem = LSQCProblem(
                surface,
                structure,
                constraint=options.constraint,
                boundary=boundary,
                solver=options.solver,
                slide=curves is not None,
            )
        else:
            corners = None  # the fixed vertices: of a sliding boundary, creases
            if self.src.comm.rank == 0:
                n = surface.num_input_vertices
                if curves is not None:
                    corners = curves.fixed_input(n).copy()
                if creases.size:
                    assert surface.source is not None  # the input is on rank 0
                    if corners is None:
                        corners = surface.source.boundary_vertices.copy()
                    corners[creases] = True
            problem = map_problem(
                surface,
                structure,
                options.constraint,
                corners,
                None,
                options.solver,
                curves is not None,
            )
        self._shared[key] = problem
        return problem

    def close(self) -> None:
        """Destroy the runs' problems (collective; idempotent): their matrices go before
        the finishing passes."""
        for key in ("problem", "fixed"):
            problem = self._shared.pop(key, None)
            if problem is not None:
                problem.destroy()

    def _probe(
        self, problem: LSQCProblem, start: str, t_map: float, fixed: bool = False
    ) -> Callable[[IterationRecord], None]:
        """The callback of a probing run: after :data:`PROBE` iterations (of more), the
        current map is projected, repaired, restored and measured, and the run is
        given up (:class:`_Rejected`) if that is not acceptable."""
        src, history = self.src, []
        budget = src.options.iteration.max_iter

        def callback(record: IterationRecord) -> None:
            history.append(record)
            if self.callback is not None:
                self.callback(record)
            if record.iteration != PROBE - 1 or budget <= PROBE:
                return
            figures = (PROBE, "probe", PROBE - 1)
            seconds = time.perf_counter() - t_map
            stats = problem.timings.solver.as_dict()
            points = problem.image() if src.halo is None else problem.local_image()
            candidate = self._candidate(points, start, figures, stats, history, seconds, fixed)
            if not passes.acceptable(candidate.run, src.angles, src.options.max_deviation):
                raise _Rejected(candidate)

        return callback

    def _begin(self, label: str) -> None:
        """Progress labelled by blend (:class:`qcfem.cli.common.Progress`)."""
        begin = getattr(self.callback, "begin", None)
        if begin is not None:
            begin(label)

    def _candidate(
        self,
        points: np.ndarray | None,
        start: str,
        figures: tuple[int, str, int],
        solver: dict[str, Any] | None,
        history: list[IterationRecord],
        seconds_map: float,
        fixed: bool = False,
    ) -> Candidate:
        """A map's positions (rank 0; with a halo, of this rank's geometry nodes)
        projected, repaired and restored, measured; ``figures``: its iterations, stop
        reason and best iteration; ``fixed``: a run with a sliding boundary kept fixed."""
        src, comm = self.src, self.src.comm
        if src.halo is not None:
            assert points is not None  # every rank's nodes
            image = _from_nodes(src.halo, self.surface, points)
        else:
            image = np.empty_like(src.points)
            if comm.rank == 0:
                image[:] = points
            comm.Bcast(image, root=0)
        image -= src.centre  # the passes' positions (RemeshInput.centre)
        # the vertices that may not move are the input's, bit for bit: a map's fixed
        # boundary values carry solver round-off (1e-16 from a dolfinx mesh's), which
        # parts the two copies of a vertex on a seam that was cut open, and the crossing
        # check then saw cells touching there as crossing and put every vertex back
        moving = src.movable if src.curves is None else src.movable | src.curves.sliding
        image = np.where(moving[:, None], image, src.points)
        image = passes.project(src, image)
        image, reverted = passes.repair(src, image)
        image, kept = passes.restore(src, image)
        angles = passes.measure(src, image)
        iterations, stop_reason, best = figures
        run = RemeshRun(
            start=start,
            iterations=iterations,
            stop_reason=stop_reason,
            best_iteration=best,
            solver=solver,
            vertices_put_back=reverted + kept,
            finish=FinishFigures(angles.angles.min_angle_deg, angles.angles.share_below_30_deg),
            output=angles,
            boundary=None if src.curves is None else ("fixed" if fixed else "sliding"),
        )
        return Candidate(run, list(history), image, Seconds(seconds_map, 0.0))

    def _input_mu(self, structure: ReferenceStructure) -> np.ndarray | None:
        """The input's own coefficient against ``structure``, within the iteration's
        ``mu_bound``, on this rank's cells."""
        src, surface = self.src, self.surface
        mu0: np.ndarray | None
        if src.halo is not None:
            mu0 = local_beltrami(surface, None, structure, nodes=surface.mesh.geometry.x)
        else:
            image = src.given if src.comm.rank == 0 else None
            mu0 = local_mu(surface, beltrami_coefficient(surface, image=image, structure=structure))
        if mu0 is not None:
            bound = src.options.iteration.mu_bound
            modulus = np.abs(mu0)
            mu0 = np.where(modulus > bound, mu0 * bound / modulus, mu0)
        return mu0


def _crease_marker(src: RemeshInput) -> Callable[[np.ndarray], np.ndarray]:
    """``x -> (N,)`` bool: the points ``x`` (``(3, N)``, dof coordinates) at one of this
    rank's crease vertices (:attr:`RemeshInput.creases`), to a millionth of the shortest
    edge there (the dof coordinates are the input positions, through the geometry)."""
    rows = src.crease_rows
    edges = src.cells[np.any(rows[src.cells], axis=1)]
    lengths = np.linalg.norm(src.points[edges] - src.points[np.roll(edges, 1, axis=1)], axis=2)
    return position_marker(src.given[rows], float(lengths.min(initial=np.inf)))


def _boundary_marker(src: RemeshInput) -> Callable[[np.ndarray], np.ndarray]:
    """The fixed boundary vertices' marker (:meth:`BoundaryCurves.marker`, of positions
    relative to :attr:`RemeshInput.centre`) for dof coordinates as given."""
    assert src.curves is not None  # a sliding boundary
    marker, centre = src.curves.marker(), src.centre[:, None]
    return lambda x: marker(np.asarray(x) - centre)


def native(src: RemeshInput) -> Candidate:
    """The native structure's run: no map, the input itself, finished."""
    image = src.points.copy()
    run = RemeshRun(
        start="input",
        iterations=0,
        stop_reason="native",
        best_iteration=0,
        solver=None,  # no map, no solve
        vertices_put_back=0,
        finish=FinishFigures(src.angles.min_angle_deg, src.angles.share_below_30_deg),
        output=passes.measure(src, image),
    )
    return finished(src, Candidate(run, [], image, Seconds()))


def finished(src: RemeshInput, candidate: Candidate) -> Candidate:
    """``candidate`` after the finishing passes (:func:`qcfem.remeshing.passes.finish`)
    and the lift onto the smooth surface (:func:`qcfem.remeshing.passes.lift`),
    measured again; only the run a remesh takes is finished."""
    done = passes.finish(src, candidate.image, slide=candidate.run.boundary != "fixed")
    image, lifted = passes.lift(src, done.image)
    if done.seconds == 0.0 and lifted == 0:  # the passes did not run
        return candidate
    figures = done.figures
    if passes.lifts(src.options):
        figures = replace(figures, finish_vertices_lifted=lifted)
    run = replace(candidate.run, finish=figures, output=passes.measure(src, image))
    seconds = candidate.seconds + Seconds(0.0, done.seconds)
    return Candidate(run, candidate.history, image, seconds)


def uncrossed(src: RemeshInput, candidate: Candidate) -> Candidate:
    """``candidate`` with no new self-intersections (:func:`qcfem.remeshing.passes.uncross`,
    on the run a remesh takes), measured again if a vertex was put back; its
    finishing figures count the vertices and the pairs of cells still crossing."""
    t = time.perf_counter()
    image, count, pairs = passes.uncross(src, candidate.image)
    figures = replace(
        candidate.run.finish, finish_vertices_uncrossed=count, output_crossing_pairs=pairs
    )
    output = passes.measure(src, image) if count else candidate.run.output
    run = replace(candidate.run, finish=figures, output=output)
    seconds = candidate.seconds + Seconds(0.0, time.perf_counter() - t)
    return Candidate(run, candidate.history, image, seconds)


def blend(
    ideal: ReferenceStructure,
    weight: float,
    weights: tuple[float, ...],
    mapper: MapPass,
) -> Blend:
    """The runs of one blend weight of ``ideal``, and the best acceptable one.

    The paper's start (``mu = 0``) first; if its result folds, from the input
    (fold-free, and the iteration keeps its best iterate fold-free).  Under
    ``auto`` (several weights) each start first runs :data:`PROBE` iterations;
    an acceptable probe then runs the rest of the iterations from its result,
    which is taken if it is acceptable too.  With a boundary sliding along its
    curves (``slide_boundary="all"``) and no acceptable run, the same starts run again
    with the boundary kept fixed (``gpp-eight.open.off``: sliding at weight 1 gives a
    smallest angle of 18.89 degrees, below the input's 21.42; fixed, 24.26); along
    straight runs only (``"straight"``, the tangent line of the map's penalty being
    the boundary itself) the sliding runs are the only ones.  The runs are
    judged before the finishing passes, which never make a result worse: the acceptable runs
    (:func:`qcfem.remeshing.passes.acceptable`) are preferred, then the fewest
    folds, then the largest smallest angle; the run taken, and only it, is
    finished (:func:`finished`) and kept from crossing itself where the input
    does not (:func:`uncrossed`).
    """
    structure = BlendedStructure(ideal, weight) if len(weights) > 1 or weight == 0.0 else ideal
    if weight == 0.0:  # the native structure maps the input onto itself
        run = native(mapper.src)
        return Blend(weight, structure, (run,), run, final=True)
    src = mapper.src
    probe = len(weights) > 1  # auto: a blend whose probe is not acceptable is given up
    candidates: list[Candidate] = []
    good: list[Candidate] = []
    # a boundary sliding along curves that makes no run acceptable is kept fixed at the
    # same weight: never worse than without --slide-boundary all there
    fallback = src.curves is not None and src.options.slide_boundary == "all"
    for fixed in (False, True) if fallback else (False,):
        for start in ("zero", "input"):
            candidates.append(mapper(structure, start, probe=probe, fixed=fixed))
            if candidates[-1].run.output.folds == 0:
                break
        good = [
            c for c in candidates if passes.acceptable(c.run, src.angles, src.options.max_deviation)
        ]
        if good:
            break
    chosen = max(
        good or candidates,
        key=lambda c: (-c.run.output.folds, c.run.output.angles.min_angle_deg),
    )
    final = bool(good) or len(weights) == 1
    if final:
        mapper.close()
        done = finished(src, chosen)
        kept = passes.acceptable(done.run, src.angles, src.options.max_deviation) or not good
        taken = uncrossed(src, done if kept else chosen)
        candidates = [taken if c is chosen else c for c in candidates]
        chosen = taken
    return Blend(weight, structure, tuple(candidates), chosen, final)


def _ideal(structure: str | ReferenceStructure) -> tuple[ReferenceStructure, tuple[float, ...]]:
    """The ideal structure and the blend weights to try."""
    if isinstance(structure, ReferenceStructure):
        return structure, (1.0,)
    if structure == "auto":
        return ValenceStructure(), AUTO_WEIGHTS
    return STRUCTURES[structure](), (1.0,)


def _options(
    options: RemeshOptions | None,
    structure: str | ReferenceStructure | None,
    overrides: dict[str, Any],
) -> tuple[RemeshOptions, str | ReferenceStructure]:
    """The options with ``overrides`` (and a structure name) applied, and the structure."""
    if isinstance(structure, str):
        overrides = {**overrides, "structure": structure}
        structure = None
    elif structure is not None and not isinstance(structure, ReferenceStructure):
        raise InputError(
            f"structure must be a name or a ReferenceStructure, got {type(structure).__name__}"
        )
    options = with_overrides(RemeshOptions() if options is None else options, overrides)
    return options, options.structure if structure is None else structure


def _report(
    surface: SurfaceMesh,
    src: RemeshInput,
    blends: list[Blend],
    mu: MuStatistics,
    input_mu: MuStatistics,
    movable: int,
) -> RemeshReport:
    """The remesh report (rank 0) of the blends tried, with the ``|mu|`` statistics of
    the result and the input; the times are filled in later."""
    last, curves = blends[-1], src.curves
    return RemeshReport(
        vertices=int(surface.num_input_vertices),
        cells=int(surface.num_input_cells),
        constraint=src.options.constraint,
        components=surface.summary.get("components"),
        slide_boundary=src.options.slide_boundary if curves is not None else "none",
        boundary_vertices_fixed=None if curves is None else curves.num_fixed,
        boundary_vertices_sliding=None if curves is None else curves.num_sliding,
        boundary_loops=surface.summary.get("boundary_loops"),
        structure=last.structure.name,
        weight=last.weight,
        input_angles=src.angles,
        accepted=last.chosen.run,
        mu=MuFigures.from_dict(mu),
        input_mu=MuFigures.from_dict(input_mu),
        tried=tuple(TriedRun(b.weight, c.run) for b in blends for c in b.candidates),
        processes=src.comm.size,
        max_deviation=src.options.max_deviation,
        unchanged=False,  # set by _result (collective)
        movable_vertices=movable,
        crease_vertices=int(src.creases.size),
    )


def unchanged(src: RemeshInput, image: np.ndarray) -> bool:
    """Whether ``image`` is the input itself (on every rank's part; collective)."""
    same = bool(np.array_equal(image, src.points))
    return same if src.halo is None else not src.halo.any(not same)


def _result(
    surface: SurfaceMesh,
    src: RemeshInput,
    blends: list[Blend],
    t0: float,
    gather: bool,
    movable: int,
) -> RemeshResult:
    """The accepted run's points and coefficients (rank 0, if ``gather``; on the ranks'
    own cells and nodes always) and the report (every rank)."""
    comm, last, halo = src.comm, blends[-1], src.halo
    same = unchanged(src, last.chosen.image)  # collective
    output = src.absolute(last.chosen.image)  # the positions as given
    if halo is not None:
        local_points = _to_nodes(halo, surface, output)
        local_mu = local_beltrami(surface, None, last.structure, nodes=local_points)
        geometry_x = np.asarray(surface.mesh.geometry.x, dtype=np.float64)
        local_input_mu = local_beltrami(surface, None, last.structure, nodes=geometry_x)
        image = source_points = input_cells_ = None
        if gather:
            source = surface.source
            fill = source.points if source is not None else None
            image = surface.gather_node_values(local_points, fill=fill)
            if not surface.has_input:  # read in parallel, or a dolfinx mesh: gathered
                gathered = surface.gather_input()
                if gathered is not None:  # rank 0
                    source_points, input_cells_ = gathered
            elif source is not None:  # rank 0
                source_points = source.points
    else:
        image = output if comm.rank == 0 else None  # as the map's points: rank 0
        source_points = src.given if comm.rank == 0 else None
        input_cells_ = None
        local_points = output[surface.node_input_index]
        local_mu = local_beltrami(surface, image, last.structure)
        local_input_mu = local_beltrami(surface, source_points, last.structure)
    mu = input_mu = None
    if gather:
        mu, input_mu = mu_to_input(surface, local_mu), mu_to_input(surface, local_input_mu)
        figures = None
        if mu is not None and input_mu is not None:  # rank 0
            figures = (mu_statistics(mu), mu_statistics(input_mu))
    else:
        n = surface.num_owned_cells
        figures = (
            distributed_mu_statistics(comm, np.abs(local_mu[:n])),
            distributed_mu_statistics(comm, np.abs(local_input_mu[:n])),
        )
    report = None
    if comm.rank == 0 and figures:
        report = replace(_report(surface, src, blends, *figures, movable), unchanged=same)
    report = comm.bcast(report, root=0)
    fixed_low = passes.fixed_min_angle(src)  # collective
    slid = passes.crease_vertices_slid(src, last.chosen.image)  # collective
    seconds = sum((c.seconds for b in blends for c in b.candidates), Seconds())
    report = replace(
        report,
        seconds=time.perf_counter() - t0,
        seconds_map=seconds.map,
        seconds_finish=comm.bcast(seconds.finish, root=0),
        fixed_min_angle_deg=fixed_low,
        crease_vertices_slid=slid,
    )
    source = surface.source
    cells = input_cells(source.cells, source.flipped) if source is not None else input_cells_
    return RemeshResult(
        image if gather else None,
        mu,
        report,
        input_mu,
        last.chosen.history,
        source_points if gather else None,
        cells if gather else None,
        local_points=local_points,
        local_mu=local_mu,
        surface=surface,
    )


def remesh(
    surface: Surface,
    cells: np.ndarray | None = None,
    *,
    options: RemeshOptions | None = None,
    structure: str | ReferenceStructure | None = None,
    callback: Callable[[IterationRecord], None] | None = None,
    gather: bool | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
    **overrides: Any,
) -> RemeshResult:
    """Remesh a surface by a quasiconformal map onto itself (paper, Section 6.2).

    Example::

        result = qcfem.remesh("kitten.off", constraint="normal", finish=False)
        result = qcfem.remesh(points, cells, options=RemeshOptions(
            iteration=REMESH_ITERATION.replace(max_iter=60)))

    Args:
        surface: SurfaceMesh, mesh file or ``(n, 3)`` points (with ``cells``).
        cells: Cells, when ``surface`` is an array.
        options: What the remesh does (:class:`qcfem.options.RemeshOptions`;
            default ``RemeshOptions()``: ``structure="auto"``, the normal
            constraint, projection, ``max_deviation`` 0.5%, finishing, 20 QC
            iterations and Krylov tolerance ``1e-6``).
        structure: A :class:`ReferenceStructure`, which overrides
            ``options.structure``; a name is the same as the override
            ``structure=name``.
        callback: Called with each iteration's record; its ``begin(label)``, if it has
            one, before each QC Iteration with its blend and start (``"valence*0.5+native*0.5,
            from mu = 0"``).
        gather: Gather ``points``, ``mu``, ``input_mu``, ``source`` and ``cells`` on
            rank 0; default: if the surface was given on rank 0 (a distributed one,
            read in parallel or a dolfinx mesh, is not gathered;
            :meth:`RemeshResult.save` writes ``.xdmf`` and ``.bp`` from every rank).
        comm: Communicator for a new mesh.
        **overrides: :class:`qcfem.options.RemeshOptions` fields replacing
            those of ``options`` (``remesh(P, C, constraint="area")``); an
            unknown keyword is an InputError naming it.

    Returns:
        The new positions, the Beltrami coefficient and a
        :class:`qcfem.reports.RemeshReport`: the map's ``|mu|`` statistics,
        ``input_*`` and ``output_*`` angle statistics, ``folds``, the two
        deviations (over the input's size, :func:`qcfem.geometry.metrics.extent`),
        ``structure`` and ``weight`` (the one used), ``tried`` (every run with
        its figures), the accepted run's ``iterations``, ``stop_reason``,
        ``solver``, ``best_iteration``, ``vertices_put_back``, ``map_*`` and
        ``finish_*`` figures, ``input_mu_abs_*``, and ``seconds``, of them
        ``seconds_map`` (the QC Iterations) and ``seconds_finish`` (the
        finishing passes; the rest is projection, repairs and figures).
    """
    t0 = time.perf_counter()
    options, chosen = _options(options, structure, overrides)
    s = as_surface(surface, cells, comm)
    ideal, weights = _ideal(chosen)
    # the passes after each map: on each rank's part under MPI (qcfem.remeshing.halo)
    src = RemeshInput.prepare(s, options)
    movable = passes.movable_count(src)  # collective
    before = src.angles
    if movable == 0 or passes.cannot_better(src, before.min_angle_deg, before.share_below_30_deg):
        weights = (0.0,)  # every vertex fixed, or no figure to better: the input, without a map
    mapper = MapPass(s, src, callback)
    blends: list[Blend] = []
    try:
        for weight in weights:
            blends.append(blend(ideal, weight, weights, mapper))
            if blends[-1].final:
                break
    finally:
        mapper.close()
    return _result(s, src, blends, t0, s.has_input if gather is None else gather, movable)
