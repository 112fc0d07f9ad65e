"""Typed reports of a map and of a remesh: the figures ``qcfem map/remesh --report`` write.

A report is a frozen dataclass with one field per figure.  :meth:`Report.as_dict`
gives the JSON dictionary (the keys in the order of the fields, the figures of
a Teichmüller map only for one), and item access ``report["folds"]`` reads a
field by its key, read-only, so that code indexing a report keeps working.
Each report formats its own one-line summary (:meth:`MapReport.summary`), the
line the command line logs.

This module imports neither dolfinx nor PETSc: reports are plain data.
"""

from __future__ import annotations

import copy
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import MISSING, dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar, Self

if TYPE_CHECKING:
    pass

__all__ = [
    "AngleFigures",
    "FinishFigures",
    "MapReport",
    "MeshFigures",
    "MuFigures",
    "RemeshReport",
    "RemeshRun",
    "Report",
    "TriedRun",
]


class Report:
    """What every report shares: read-only item access and :meth:`as_dict`.

    A subclass is a frozen dataclass.  Fields listed in ``_OPTIONAL`` are left
    out of :meth:`as_dict` (and of item access) while they are ``None``.
    """

    #: Fields that are figures only of some runs (``None`` otherwise).
    _OPTIONAL: frozenset[str] = frozenset()

    def keys(self) -> list[str]:
        """The keys of :meth:`as_dict`, in order."""
        return [
            f.name
            for f in fields(self)  # type: ignore[arg-type]
            if not (f.name in self._OPTIONAL and getattr(self, f.name) is None)
        ]

    def as_dict(self) -> dict[str, Any]:
        """The report as a JSON-ready dictionary (a copy: changing it leaves the report)."""
        return {key: copy.deepcopy(getattr(self, key)) for key in self.keys()}

    def __getitem__(self, key: str) -> Any:
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        """The figure ``key``, or ``default`` when the report has none."""
        return self[key] if key in self else default

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and key in self.keys()

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())


#: A Teichmüller gap above this is spelled out in the summary line ("|mu| max 13%
#: above its mean"): a Teichmüller map has ``|mu|`` constant.  It need not be 0 on a
#: mesh: the quick start's cylinder converges to 0.134 at 1536 cells, 0.104, 0.095 and
#: 0.091 at 3k, 12k and 47k (its largest ``|mu|`` in a few cells), so it is a figure,
#: not a verdict.
FAR_FROM_TEICHMULLER = 0.1

#: A map that turns some cell's tangent plane by more than this (degrees) says so in
#: the summary line: its ``|mu|`` includes the turn (:attr:`MapReport.normal_turn_max_deg`).
TURNED_DEG = 30.0

#: A map whose ``|mu|`` is at most this on every cell (or within the round-off of its
#: positions, :func:`qcfem.geometry.metrics.within_round_off`) is "conformal" in the
#: summary line, and its Teichmüller gap (a ratio of round-off) not flagged.
CONFORMAL_MU = 1e-8

#: How the summary line words each stop reason (:data:`qcfem.iteration.stopping.REASONS`).
_STOPPED = {
    "converged": "converged",
    "exact": "exact",
    "stalled": "stalled (the line search made no step)",
    "no_progress": "no progress",
    "max_iter": "stopped at max_iter, not converged",
}

#: The figures of a Teichmüller map (Algorithm 2) that an LSQC map has not.
_ITERATION_FIELDS = frozenset(
    {
        "iterations",
        "stop_reason",
        "stop_detail",
        "best_iteration",
        "teichmuller_gap",
        "stopping",
        "solves",
        "history",
        "timings",
    }
)


@dataclass(frozen=True)
class MapReport(Report):
    """The figures of a computed map, identical on every rank.

    Made by :func:`qcfem.post.report.map_report`.

    Attributes:
        vertices, cells: Size of the input.
        cell_type: ``"triangle"`` or ``"quadrilateral"``.
        method: ``"lsqc"`` (Algorithm 1) or ``"teichmuller"`` (Algorithm 2).
        constraint: ``"none"``, ``"normal"`` (Section 4.1) or ``"area"`` (4.2).
        structure: Name of the reference structure.
        prescribed_coordinates: Number of prescribed coordinates.
        pinned_vertex: A vertex was fixed because nothing was prescribed
            (Remark 4.2).
        qc_distortion: ``QC_mu(f)`` for the ``mu`` of the last solve.
        mu_abs_mean, mu_abs_max, mu_abs_min, mu_abs_std: ``|mu|`` of the map's
            Beltrami coefficient (Algorithm 3).
        folds: Cells whose image orientation disagrees with the source normal.
        fold_cells: The first 100 of them.
        min_angle_deg, max_angle_deg: Interior angles of the image.
        area_ratio: Area of the image over that of the source.
        max_deviation: Largest distance from an output vertex to the input
            surface over the input's size (:func:`qcfem.geometry.metrics.extent`).
        normal_residual: ``|<v, N>|_L2 / |v|_L2`` of the displacement.
        seconds: Wall time of the whole computation.
        setup_seconds: Of which setting up the problem.
        processes: MPI processes.
        mesh: The input's topology (components, genus, notes, ...).
        solver: The strategy (``"direct"`` or ``"reuse"``), the Krylov method
            and the counters of :class:`qcfem.lsqc.linear.SolverStats`.
        iterations: Teichmüller maps: iterations run.
        stop_reason: A key of :data:`qcfem.iteration.stopping.REASONS`.
        stop_detail: Its meaning.
        best_iteration: The returned iterate (fewest folds, then lowest
            ``|mu|`` max up to a band, then lowest QC).
        teichmuller_gap: How far the map is from Teichmüller form (``|mu|``
            constant): ``(|mu| max - |mu| mean) / |mu| mean``, 0 for a
            Teichmüller map (issue 24).
        stopping: The stopping tolerances.
        solves: Iterations plus backtracks.
        history: One record per iteration (:meth:`IterationRecord.as_dict`).
        timings: Seconds per phase (:meth:`qcfem.lsqc.problem.Timings.as_dict`).
        normal_turn_max_deg: The largest angle (degrees) between a source cell's
            normal and its image's, of the cells not folded (``None``: not
            recorded).  ``mu`` compares the image with the source through the
            *source's* normal (paper
            Definition 3.3), so where the map turns the tangent plane, ``|mu|``
            includes the turn: a rigid rotation of a plane out of itself has
            ``|mu| > 0``.  The summary says so above :data:`TURNED_DEG`.
        conformal: Every cell's ``|mu|`` is at most :data:`CONFORMAL_MU`, or
            within ten times the ``|mu|`` that round-off in its positions alone
            can give (:func:`qcfem.geometry.metrics.round_off_mu`: it grows with
            the distance from the origin, 2e-8 on a unit cap 1e7 from it);
            ``None``: not recorded.
    """

    _OPTIONAL = _ITERATION_FIELDS

    vertices: int
    cells: int
    cell_type: str
    method: str
    constraint: str
    structure: str
    prescribed_coordinates: int
    pinned_vertex: bool
    qc_distortion: float
    mu_abs_mean: float
    mu_abs_max: float
    mu_abs_min: float
    mu_abs_std: float
    folds: int
    fold_cells: list[int]
    min_angle_deg: float
    max_angle_deg: float
    area_ratio: float
    max_deviation: float
    normal_residual: float
    seconds: float
    setup_seconds: float
    processes: int
    mesh: dict[str, Any]
    solver: dict[str, Any]
    iterations: int | None = None
    stop_reason: str | None = None
    stop_detail: str | None = None
    best_iteration: int | None = None
    teichmuller_gap: float | None = None
    stopping: dict[str, Any] | None = None
    solves: int | None = None
    history: list[dict[str, Any]] | None = None
    timings: dict[str, float] | None = None
    normal_turn_max_deg: float | None = None
    conformal: bool | None = None

    def summary(self, source: str, output: str, seconds: float | None = None) -> str:
        """The one line ``qcfem map`` logs for this map.

        A Teichmüller map's line says how the QC Iteration ended
        (:meth:`iteration_summary`).

        Args:
            source: The input's name (the command's source file).
            output: Where the map was written.
            seconds: The wall time to print; default :attr:`seconds`.
        """
        return (
            f"{self.method} map of {source}: {self.cells:d} cells, QC {self.qc_distortion:.3e}, "
            f"|mu| mean {self.mu_abs_mean:.4f} max {self.mu_abs_max:.4f}, {self.folds:d} "
            f"folds, {self.iteration_summary()}{self._turned()}"
            f"{self.seconds if seconds is None else seconds:.1f} s -> {output}"
        )

    def _turned(self) -> str:
        """The note of a map that turns tangent planes by more than :data:`TURNED_DEG`."""
        turn = self.normal_turn_max_deg
        if turn is None or turn <= TURNED_DEG:
            return ""
        return (
            f"image planes turned up to {turn:.0f} deg from the source's (|mu| is measured "
            "through the source normal and includes the turn), "
        )

    def iteration_summary(self) -> str:
        """How the QC Iteration ended, for :meth:`summary` (empty for an LSQC map).

        The iterations and the stop reason (plainly ``stopped at max_iter, not
        converged`` at the limit), the returned iterate when it is not the last
        one, and the Teichmüller gap, spelled out above
        :data:`FAR_FROM_TEICHMULLER` (a :attr:`conformal` map is "conformal"
        instead: its gap is a ratio of round-off); e.g. "25 iterations,
        converged, returned iterate 14, Teichmüller gap 0.0204, ".
        """
        if self.iterations is None or self.stop_reason is None:
            return ""
        text = f"{self.iterations:d} iterations, {_STOPPED.get(self.stop_reason, self.stop_reason)}"
        if self.best_iteration is not None and self.best_iteration != self.iterations - 1:
            text += f", returned iterate {self.best_iteration:d}"
        conformal = self.mu_abs_max <= CONFORMAL_MU if self.conformal is None else self.conformal
        if self.teichmuller_gap is not None and conformal:
            text += f", conformal (|mu| max {self.mu_abs_max:.1e})"
        elif self.teichmuller_gap is not None:
            text += f", Teichmüller gap {self.teichmuller_gap:.4f}"
            if self.teichmuller_gap > FAR_FROM_TEICHMULLER:
                text += f" (|mu| max {100 * self.teichmuller_gap:.0f}% above its mean)"
        return text + ", "


# ---------------------------------------------------------------------------------------
# RemeshReport and its parts
# ---------------------------------------------------------------------------------------


class _Figures:
    """Named float figures, read from and written to the flat dicts of
    :mod:`qcfem.geometry.metrics` (subclasses are dataclasses).

    The fields named in ``_TAIL`` were added later: a dict without them still
    loads (they default to ``None``), and they are left out of :meth:`as_dict`
    (whose keys keep their order in the reports) and given by :meth:`tail_dict`,
    which the reports append at their end.
    """

    #: Fields given by :meth:`tail_dict` instead of :meth:`as_dict`.
    _TAIL: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def from_dict(cls, figures: Mapping[str, Any]) -> Self:
        """From the metrics' dict (its keys are the field names; a field with a
        default may be missing)."""
        known = fields(cls)  # type: ignore[arg-type]
        return cls(
            **{f.name: figures[f.name] for f in known if f.name in figures or f.default is MISSING}
        )

    def as_dict(self, prefix: str = "") -> dict[str, float]:
        """The figures as a dict whose keys start with ``prefix`` (``"input_"``)."""
        names = [f.name for f in fields(self) if f.name not in self._TAIL]  # type: ignore[arg-type]
        return {f"{prefix}{name}": getattr(self, name) for name in names}

    def tail_dict(self, prefix: str = "") -> dict[str, Any]:
        """The ``_TAIL`` figures that are set, keys starting with ``prefix``."""
        return {
            f"{prefix}{name}": getattr(self, name)
            for name in self._TAIL
            if getattr(self, name) is not None
        }


@dataclass(frozen=True)
class AngleFigures(_Figures):
    """Interior angles of a mesh (:func:`qcfem.geometry.metrics.angle_statistics`).

    Attributes:
        min_angle_deg: Smallest interior angle, degrees.
        max_angle_deg: Largest interior angle, degrees.
        angle_std_deg: Standard deviation of the angles, degrees.
        share_below_30_deg: Share of the angles below 30 degrees (a fraction
            of all the cells' angles).
        cells_below_10_deg: Cells whose smallest angle is below 10 degrees
            (``None``: not measured, a dict from before they were).
        cells_below_30_deg: Cells whose smallest angle is below 30 degrees.
    """

    _TAIL = ("cells_below_10_deg", "cells_below_30_deg")

    min_angle_deg: float
    max_angle_deg: float
    angle_std_deg: float
    share_below_30_deg: float
    cells_below_10_deg: int | None = None
    cells_below_30_deg: int | None = None


def betters(low0: float, share0: float, low: float, share: float) -> bool:
    """Whether ``(low, share)`` (smallest angle, share of angles below 30 degrees)
    betters ``(low0, share0)`` on one figure by more than round-off: the rule a remesh
    takes a run or a finishing pass by."""
    return low > low0 * (1 + 1e-6) or share < share0 - 1e-9


@dataclass(frozen=True)
class MuFigures(_Figures):
    """``|mu|`` of a Beltrami coefficient (:func:`qcfem.geometry.metrics.mu_statistics`)."""

    mu_abs_mean: float
    mu_abs_max: float
    mu_abs_min: float
    mu_abs_std: float


@dataclass(frozen=True)
class MeshFigures:
    """Quality of a remeshed image against the input.

    Attributes:
        angles: The image's angles (``output_*`` keys).
        folds: Folded cells.
        deviation_output_to_input: Largest distance of an output vertex to the
            input surface, over the input's size
            (:func:`qcfem.geometry.metrics.extent`); of an input of several
            components, over the size of the vertex's component.
        deviation_input_to_output: The same of the input's vertices to the output.
    """

    angles: AngleFigures
    folds: int
    deviation_output_to_input: float
    deviation_input_to_output: float

    def as_dict(self) -> dict[str, Any]:
        """``output_*``, ``folds`` and the two deviations, in the report's order."""
        return {
            **self.angles.as_dict("output_"),
            "folds": self.folds,
            "deviation_output_to_input": self.deviation_output_to_input,
            "deviation_input_to_output": self.deviation_input_to_output,
        }


@dataclass(frozen=True)
class FinishFigures:
    """The map's own figures and what the finishing passes did to its result.

    Attributes:
        map_min_angle_deg: Smallest angle of the result before finishing.
        map_share_below_30_deg: Its share of angles below 30 degrees.
        finish_sweeps: Tangential smoothing sweeps kept (0: none).
        finish_vertices_polished: Vertices moved by the angle polishing.
        finish_vertices_put_back: Vertices the finished result's repairs put
            back; ``None`` (no key) when the finishing passes were not kept.
        finish_vertices_lifted: With ``projection="smooth"``, the vertices the
            lift put on the smooth surface (the others of those that moved stay
            on the input's triangles: the lift would fold a cell or leave the
            input beyond ``max_deviation`` there); ``None`` (no key) otherwise.
        finish_vertices_uncrossed: Vertices put back so that the output does not
            cross itself where the input does not
            (:func:`qcfem.remeshing.passes.uncross`); ``None`` (no key) when not
            checked: a run not taken, or the native structure's (the input itself).
        output_crossing_pairs: Pairs of cells of the output that intersect (each
            one the input's, or within two rings of one); ``None`` (no key) when not
            checked.
    """

    map_min_angle_deg: float
    map_share_below_30_deg: float
    finish_sweeps: int = 0
    finish_vertices_polished: int = 0
    finish_vertices_put_back: int | None = None
    finish_vertices_lifted: int | None = None
    finish_vertices_uncrossed: int | None = None
    output_crossing_pairs: int | None = None

    def as_dict(self) -> dict[str, Any]:
        """The ``map_*`` and ``finish_*`` keys."""
        out: dict[str, Any] = {
            "map_min_angle_deg": self.map_min_angle_deg,
            "map_share_below_30_deg": self.map_share_below_30_deg,
            "finish_sweeps": self.finish_sweeps,
            "finish_vertices_polished": self.finish_vertices_polished,
        }
        if self.finish_vertices_put_back is not None:
            out["finish_vertices_put_back"] = self.finish_vertices_put_back
        if self.finish_vertices_lifted is not None:
            out["finish_vertices_lifted"] = self.finish_vertices_lifted
        if self.finish_vertices_uncrossed is not None:
            out["finish_vertices_uncrossed"] = self.finish_vertices_uncrossed
        if self.output_crossing_pairs is not None:
            out["output_crossing_pairs"] = self.output_crossing_pairs
        return out


@dataclass(frozen=True)
class RemeshRun:
    """One run of a remesh: a QC Iteration from one start and the passes after it.

    Attributes:
        start: ``"zero"`` (``mu = 0``, the paper), ``"input"`` (the input's own
            coefficient) or, for the native structure, ``"input"`` with no map.
        iterations: QC iterations run (0 without a map).
        stop_reason: Why the iteration stopped; ``"native"`` when no map ran.
        best_iteration: The iteration whose map was kept.
        solver: What the run's linear solves did, as in a map's report
            (``None`` without a map).
        vertices_put_back: Vertices the repairs after the map put back.
        finish: The finishing passes.
        output: The result's figures.
        boundary: With sliding boundary vertices: ``"sliding"``, or ``"fixed"`` for a
            run with the boundary kept fixed because no sliding run of its weight was
            acceptable (``slide_boundary="all"``); ``None`` (no key) when no boundary
            vertex slides.
    """

    start: str
    iterations: int
    stop_reason: str
    best_iteration: int
    solver: dict[str, Any] | None
    vertices_put_back: int
    finish: FinishFigures
    output: MeshFigures
    boundary: str | None = None

    @property
    def mapped(self) -> bool:
        """Whether a map ran (not the native structure's identity)."""
        return self.stop_reason != "native"

    def run_dict(self) -> dict[str, Any]:
        """The run's keys without the output figures, in today's order (a map's
        ``solver`` comes before ``vertices_put_back``, the native run's after)."""
        out: dict[str, Any] = {
            "start": self.start,
            "iterations": self.iterations,
            "stop_reason": self.stop_reason,
            "best_iteration": self.best_iteration,
        }
        solver = copy.deepcopy(self.solver)
        if self.mapped:
            out.update(solver=solver, vertices_put_back=self.vertices_put_back)
        else:
            out.update(vertices_put_back=self.vertices_put_back, solver=solver)
        out.update(self.finish.as_dict())
        if self.boundary is not None:
            out["boundary"] = self.boundary
        return out

    def as_dict(self) -> dict[str, Any]:
        """The run's keys and its output figures (the cell counts last)."""
        return {
            **self.run_dict(),
            **self.output.as_dict(),
            **self.output.angles.tail_dict("output_"),
        }


@dataclass(frozen=True)
class TriedRun:
    """An entry of the remesh report's ``tried`` list: a blend weight and its run."""

    weight: float
    run: RemeshRun

    def as_dict(self) -> dict[str, Any]:
        """``{"weight": ..., **run}``."""
        return {"weight": self.weight, **self.run.as_dict()}


#: Deviations (over the input's size) at most this count as "the output is the input".
_SAME_DEVIATION = 1e-12


def _pair(before: float, after: float, digits: int = 2) -> str:
    """``"before -> after"`` with ``digits`` decimals, more (up to 6) when two different
    values would print the same."""
    while digits < 6 and before != after and f"{before:.{digits}f}" == f"{after:.{digits}f}":
        digits += 1
    return f"{before:.{digits}f} -> {after:.{digits}f}"


@dataclass(frozen=True)
class RemeshReport(Report):
    """The figures of a remesh (:func:`qcfem.remesh`), on every rank.

    Its keys are those of :meth:`as_dict` (the JSON of ``qcfem remesh
    --report``), not its fields: the input's, the accepted run's and the
    ``|mu|`` figures are nested typed values (:class:`AngleFigures`,
    :class:`RemeshRun`, :class:`MuFigures`), whose keys :meth:`as_dict` spreads
    out in today's order.  ``report["key"]``, ``report.get("key")`` and
    ``"key" in report`` read those keys, read-only.

    Attributes:
        vertices: Input vertices.
        cells: Input cells.
        constraint: ``"normal"`` or ``"area"``.
        components: Connected components of the input.
        slide_boundary: Which boundary vertices could slide: ``"straight"`` (those
            on straight runs of the boundary), ``"all"`` (all but corners) or
            ``"none"`` (:attr:`qcfem.options.RemeshOptions.slide_boundary`; ``"none"``
            too when no boundary vertex is on a straight run).
        boundary_vertices_fixed: Boundary vertices kept fixed when sliding
            (``None`` when not sliding).
        boundary_vertices_sliding: Boundary vertices that could slide.
        boundary_loops: Boundary loops of the input.
        movable_vertices: The vertices a remesh may move: interior ones, and the
            sliding boundary vertices (``None``: not recorded).  With none, the
            output is the input and no map is run.
        crease_vertices: The vertices of the input's sharp creases, kept where they
            are (:attr:`qcfem.options.RemeshOptions.crease_angle`; ``None``: not
            recorded).
        crease_vertices_slid: Of :attr:`crease_vertices`, those the finishing passes
            slid along their crease (``None``: not recorded).
        fixed_min_angle_deg: The smallest angle (degrees) of the input's cells none of
            whose vertices may move (on a fixed boundary or a crease): no remesh raises
            an angle below it (``None``: every cell has a vertex that may move, or not
            recorded).
        structure: Name of the reference structure used.
        weight: Its blend weight of the ideal structure.
        input_angles: The input's angles (``input_*`` keys).
        accepted: The accepted run (its keys, ``output_*``, ``folds`` and the
            deviations).
        mu: ``|mu|`` of the map from the input (``mu_abs_*``).
        input_mu: The input's own ``|mu|`` against the structure
            (``input_mu_abs_*``).
        tried: Every run tried, in order.
        processes: MPI processes.
        seconds: Wall time of the remesh.
        seconds_map: Of it, the QC Iterations.
        seconds_finish: Of it, the finishing passes (the rest is projection,
            repairs and figures).
        max_deviation: The option ``max_deviation``: how far (over the input's
            size) the output may leave the input for a run to be accepted
            (``None``: not recorded).
        unchanged: Whether the output is the input, bit for bit (``None``: not
            recorded; :attr:`output_equals_input` then judges from the figures).
    """

    vertices: int
    cells: int
    constraint: str
    components: int | None
    slide_boundary: str
    boundary_vertices_fixed: int | None
    boundary_vertices_sliding: int | None
    boundary_loops: int | None
    structure: str
    weight: float
    input_angles: AngleFigures
    accepted: RemeshRun
    mu: MuFigures
    input_mu: MuFigures
    tried: tuple[TriedRun, ...]
    processes: int
    seconds: float = 0.0
    seconds_map: float = 0.0
    seconds_finish: float = 0.0
    max_deviation: float | None = None
    unchanged: bool | None = None
    movable_vertices: int | None = None
    crease_vertices: int | None = None
    fixed_min_angle_deg: float | None = None
    crease_vertices_slid: int | None = None

    @property
    def output_equals_input(self) -> bool:
        """Whether the output is the input: :attr:`unchanged` when recorded, else
        the output's angle figures equal the input's and both deviations are 0."""
        if self.unchanged is not None:
            return self.unchanged
        out = self.accepted.output
        return out.angles == self.input_angles and (
            max(out.deviation_output_to_input, out.deviation_input_to_output) <= _SAME_DEVIATION
        )

    @property
    def worse_than_input(self) -> bool:
        """Whether the output's smallest angle is below the input's (``auto`` never
        is; an explicit structure can be)."""
        return self.accepted.output.angles.min_angle_deg < self.input_angles.min_angle_deg

    def as_dict(self) -> dict[str, Any]:
        """Today's report dict, key for key and in order (the CLI's JSON); the keys
        added since at the end.

        A map's run comes before the output figures; the native structure's
        (no map) after the ``|mu|`` figures.
        """
        head = {
            "vertices": self.vertices,
            "cells": self.cells,
            "constraint": self.constraint,
            "components": self.components,
            "slide_boundary": self.slide_boundary,
            "boundary_vertices_fixed": self.boundary_vertices_fixed,
            "boundary_vertices_sliding": self.boundary_vertices_sliding,
            "boundary_loops": self.boundary_loops,
            "structure": self.structure,
            "weight": self.weight,
            **self.input_angles.as_dict("input_"),
        }
        run, output = self.accepted.run_dict(), self.accepted.output.as_dict()
        mu = {**self.mu.as_dict(), **self.input_mu.as_dict("input_")}
        body = {**run, **output, **mu} if self.accepted.mapped else {**output, **mu, **run}
        return {
            **head,
            **body,
            "tried": [t.as_dict() for t in self.tried],
            "processes": self.processes,
            "seconds": self.seconds,
            "seconds_map": self.seconds_map,
            "seconds_finish": self.seconds_finish,
            **self.input_angles.tail_dict("input_"),
            **self.accepted.output.angles.tail_dict("output_"),
            "max_deviation": self.max_deviation,
            "output_equals_input": self.output_equals_input,
            "worse_than_input": self.worse_than_input,
            "movable_vertices": self.movable_vertices,  # added later: last
            "crease_vertices": self.crease_vertices,
            "fixed_min_angle_deg": self.fixed_min_angle_deg,
            "crease_vertices_slid": self.crease_vertices_slid,
        }

    def keys(self) -> list[str]:
        """The keys of :meth:`as_dict`, in order."""
        return list(self.as_dict())

    def __getitem__(self, key: str) -> Any:
        figures = self.as_dict()
        if key not in figures:
            raise KeyError(key)
        return figures[key]

    def summary(self, source: str, output: str) -> str:
        """The line ``qcfem remesh`` logs: ``source``'s figures before and after, to ``output``.

        The smallest angle and the share of angles below 30 degrees, input ->
        output; what improved (:meth:`verdict`: plainly ``no improvement: output
        = input (why)`` when nothing did); the cells with an angle below 10 and
        below 30 degrees; folds; the deviation; the time.
        """
        out, before = self.accepted.output, self.input_angles
        deviation = max(out.deviation_output_to_input, out.deviation_input_to_output)
        return (
            f"remesh of {source} ({self.structure}): min angle "
            f"{before.min_angle_deg:.2f} -> {out.angles.min_angle_deg:.2f} deg, "
            f"below 30 deg {100 * before.share_below_30_deg:.1f}% -> "
            f"{100 * out.angles.share_below_30_deg:.1f}%, {self.verdict()}, "
            f"{self._cell_counts()}{out.folds:d} folds, deviation {deviation:.2e} of "
            f"{self._size_of()}, {self._lifted()}{self._creases()}{self._crossings()}"
            f"{self._kept_fixed()}{self._fixed_cells()}"
            f"{self.seconds:.1f} s -> {output}"
        )

    def _kept_fixed(self) -> str:
        """``"boundary kept fixed (no sliding run was acceptable at this weight), "`` when
        ``slide_boundary="all"`` was asked for and the run taken kept its boundary."""
        if self.accepted.boundary != "fixed":
            return ""
        return "boundary kept fixed (no sliding run was acceptable at this weight), "

    def _locked(self) -> bool:
        """Whether the input's smallest angle is that of a cell with no vertex free to
        move (:attr:`fixed_min_angle_deg`)."""
        low = self.fixed_min_angle_deg
        return low is not None and low <= self.input_angles.min_angle_deg * (1 + 1e-6)

    def _fixed_cells(self) -> str:
        """``"the smallest angle is in a cell with no vertex free to move (--slide-boundary
        all lets boundary vertices slide), "`` when the input's smallest angle is that of
        such a cell (:attr:`fixed_min_angle_deg`) and the output's is no larger: nothing
        could raise it."""
        low = self.fixed_min_angle_deg
        if low is None or not self._locked() or self.accepted.output.angles.min_angle_deg > low:
            return ""
        if self.output_equals_input and not any(t.run.mapped for t in self.tried):
            return ""  # the reason said it (unchanged_reason)
        return f"the smallest angle is in a cell with no vertex free to move{self._free_hint()}, "

    def _free_hint(self) -> str:
        """``" (--slide-boundary all lets boundary vertices slide)"`` with a boundary not
        sliding along its curves, else with creases the option that lets their vertices
        move, else nothing."""
        if self.slide_boundary != "all" and (self.boundary_loops or 0) > 0:
            return " (--slide-boundary all lets boundary vertices slide)"
        if self.crease_vertices:
            return " (--crease-angle 180 lets crease vertices move)"
        return ""

    def _crossings(self) -> str:
        """``"12 vertices put back where the output crossed itself, "`` and ``"3 pairs of
        cells cross where the input does, "`` when there were any."""
        finish = self.accepted.finish
        parts = []
        if finish.finish_vertices_uncrossed:
            parts.append(
                f"{finish.finish_vertices_uncrossed:d} vertices put back where the output "
                "crossed itself"
            )
        if finish.output_crossing_pairs:
            pairs = finish.output_crossing_pairs
            plural = "s" if pairs > 1 else ""
            parts.append(f"{pairs:d} pair{plural} of cells cross where the input does")
        return "".join(f"{part}, " for part in parts)

    def _lifted(self) -> str:
        """``"1234 vertices on the smooth surface, "`` with the smooth projection (none
        lifted, as on a planar mesh: nothing)."""
        lifted = self.accepted.finish.finish_vertices_lifted
        return "" if not lifted else f"{lifted:d} vertices on the smooth surface, "

    def _creases(self) -> str:
        """``"92 vertices on creases kept, "`` when the input has sharp creases
        (:mod:`qcfem.geometry.creases`; none: nothing), ``"92 vertices on creases kept
        on them (72 slid along), "`` when the finishing passes slid some along them."""
        n, slid = self.crease_vertices, self.crease_vertices_slid
        if not n:
            return ""
        if not slid:
            return f"{n:d} vertices on creases kept, "
        return f"{n:d} vertices on creases kept on them ({slid:d} slid along), "

    def verdict(self) -> str:
        """What the remesh did to the two figures, for :meth:`summary`.

        ``"no improvement: output = input (...)"`` with the reason
        (:meth:`unchanged_reason`) when :attr:`output_equals_input`; else which
        figures improved (``"improved: smallest angle and share below 30
        deg"``), and which got worse than the input's (``"smallest angle worse
        than the input's: 25.80 -> 25.50 deg"``).
        """
        if self.output_equals_input:
            return f"no improvement: output = input ({self.unchanged_reason()})"
        before, after = self.input_angles, self.accepted.output.angles
        improved = [
            name
            for name, better in (
                ("smallest angle", after.min_angle_deg > before.min_angle_deg),
                ("share below 30 deg", after.share_below_30_deg < before.share_below_30_deg),
            )
            if better
        ]
        parts = ["improved: " + " and ".join(improved) if improved else "neither figure improved"]
        if self.worse_than_input:
            pair = _pair(before.min_angle_deg, after.min_angle_deg)
            parts.append(f"smallest angle worse than the input's: {pair} deg")
        if after.share_below_30_deg > before.share_below_30_deg:
            parts.append("share below 30 deg worse than the input's")
        return "; ".join(parts)

    def _size_of(self) -> str:
        """What the deviations are relative to: the input's size, or with several
        components each one's own."""
        several = self.components is not None and self.components > 1
        return "its component's size" if several else "the input's size"

    def unchanged_reason(self) -> str:
        """Why the output is the input: what became of the maps tried (each was
        rejected, :meth:`rejection`), e.g. ``"every blend tried folded"``."""
        if self.movable_vertices == 0 and self.crease_vertices:
            return (
                "no vertex can move: every vertex is on a boundary or a sharp crease "
                "(--crease-angle 180 lets crease vertices move)"
            )
        if self.movable_vertices == 0:
            why = "no vertex can move: every vertex is on a boundary"
            if self.slide_boundary != "all":
                why += " and fixed; --slide-boundary all lets them slide"
            if self.components is not None and self.components > 1:
                why += (
                    f"; {self.components} components: cells whose shared vertices are duplicated?"
                )
            return why
        reasons = [self.rejection(t.run) for t in self.tried if t.run.mapped]
        if not reasons and self._locked() and self.input_angles.share_below_30_deg == 0.0:
            return (
                "no angle is below 30 deg and the smallest is in a cell with no vertex "
                f"free to move: no remesh betters either figure{self._free_hint()}"
            )
        if not reasons:
            return "the native structure keeps the input, and the finishing passes moved nothing"
        counts = Counter(reasons)
        if len(counts) == 1:
            return f"every blend tried {reasons[0]}"
        listed = ", ".join(f"{n:d} {reason}" for reason, n in counts.items())
        return f"of the {len(reasons):d} maps tried, {listed}"

    def rejection(self, run: RemeshRun) -> str:
        """Why ``run`` was not accepted, the first that applies: it folded, moved the
        surface more than :attr:`max_deviation`, made the smallest angle or the share
        below 30 degrees worse than the input's, or improved neither."""
        out, before = run.output, self.input_angles
        low, share = out.angles.min_angle_deg, out.angles.share_below_30_deg
        if out.folds > 0:
            return "folded"
        if self.max_deviation is not None and out.deviation_input_to_output > self.max_deviation:
            return f"moved the surface more than max_deviation {self.max_deviation:g}"
        if low < before.min_angle_deg:
            return "made the smallest angle worse"
        if share > before.share_below_30_deg:
            return "raised the share below 30 deg"
        if not betters(before.min_angle_deg, before.share_below_30_deg, low, share):
            return "improved neither figure"
        if self.max_deviation is None:  # better on both figures: only the deviation is left
            return "moved the surface more than max_deviation"
        return "was not kept"

    def _cell_counts(self) -> str:
        """``"cells below 10 deg 5 -> 0, below 30 deg 120 -> 31, "`` (empty when the
        figures have no counts)."""
        before, after = self.input_angles, self.accepted.output.angles
        pairs = [
            (before.cells_below_10_deg, after.cells_below_10_deg),
            (before.cells_below_30_deg, after.cells_below_30_deg),
        ]
        if any(a is None or b is None for a, b in pairs):
            return ""
        (a10, b10), (a30, b30) = pairs
        return f"cells below 10 deg {a10} -> {b10}, below 30 deg {a30} -> {b30}, "
