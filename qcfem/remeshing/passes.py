"""The passes of a remesh after each map (paper Section 6.2), on numpy arrays.

:func:`qcfem.remesh` runs, for each tried blend weight and start, a QC
Iteration (the *map*, :mod:`qcfem.remeshing.driver`) and then these passes on
its result, each with one job:

1. :func:`project`: put the interior vertices back onto the input surface
   (the normal constraint is linearised at the source, so tangential moves
   leave a curved surface by a second-order amount), and sliding boundary
   vertices onto their boundary loop;
2. :func:`repair`: give folded cells back their input positions, ring by ring
   (:func:`repair_folds`, and :func:`unslide_folds` for sliding vertices);
3. :func:`restore`: keep the input within ``max_deviation`` of the output
   (:func:`restore_fidelity`), then repair again;
4. :func:`finish`: tangential smoothing and angle polishing
   (:mod:`qcfem.remeshing.polish`; quadrilaterals: :mod:`qcfem.remeshing.quads`,
   by corner angles), kept only if neither figure gets worse;
5. :func:`lift`: with ``projection="smooth"`` (and ``"auto"``, the default, under
   the normal constraint), the moved vertices of the run taken from the input's
   triangles onto its smooth (Phong) surface;
6. :func:`uncross`: on the run taken, moves taken back where the output
   crosses itself and the input does not (:func:`uncross_image`);
7. :func:`measure` and :func:`acceptable`: the result's figures, and whether
   a blend may be taken ("never worse").

Every pass reads the input from a :class:`RemeshInput`.  In one process it is
the whole input.  Under MPI (:meth:`RemeshInput.prepare`) it is each rank's part
(:mod:`qcfem.remeshing.halo`): the vertices the rank owns, every cell around them
and their other vertices as ghosts.  Each rank computes its owned rows from their
complete stars, ghosts follow their owners, closest points are searched over
every rank's part (:mod:`qcfem.geometry.parallel_search`), and decisions use
reductions; no rank holds an array of the input's length.  The owned rows (on a
surface that crosses itself, with no walk settling a point next to its crossings,
:data:`SETTLE_RINGS`; ``docs/remeshing.md``, "Under MPI") are
those one process computes from the same map, bit for bit, with three
exceptions, all round-off: the input's size (:func:`qcfem.remeshing.halo.extent`,
a centroid summed over the ranks), so the deviation limit and the reported
deviations; the spread of the angles; and a closest point as near on two triangles
(to round-off, :func:`qcfem.geometry.projection.tie_tolerance`), taken on the
lower-numbered one.  A sliding boundary's loops are held whole on every rank
(:class:`qcfem.remeshing.sliding.PartCurves`): the boundary, not the input.  Nothing
here needs dolfinx.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from qcfem.geometry.creases import crease_edges
from qcfem.geometry.metrics import (
    BAD_ANGLE_DEG,
    distance_to_surface,
    folds,
    interior_angles,
    largest_distance_to_surface,
    triangulate,
)
from qcfem.geometry.parallel_search import DistributedSurface
from qcfem.geometry.projection import (
    CentroidTree,
    centroid_tree,
    closest_points,
    vertex_triangles,
)
from qcfem.geometry.smooth import PhongSurface, feature_vertices, vertex_normals
from qcfem.mesh.validate import validate_surface
from qcfem.options import RemeshOptions
from qcfem.remeshing.crease_sliding import crease_neighbours, polish_creases
from qcfem.remeshing.halo import (
    Halo,
    angle_statistics,
    anywhere,
    closest_on_input,
    component_sizes,
    count_owned,
    crossing_pairs,
    distances_to_image,
    distribute,
    fold_count,
    largest_distance_to_image,
    update,
)
from qcfem.remeshing.polish import Slides, best_smoothing, neighbour_mean, polish_angles
from qcfem.remeshing.quads import best_quad_smoothing, polish_quad_angles
from qcfem.remeshing.sliding import (
    BoundaryCurves,
    PartCurves,
    single_cell_vertices,
    slide_corner_angle,
)
from qcfem.reports import AngleFigures, FinishFigures, MeshFigures, RemeshRun, betters

if TYPE_CHECKING:  # pragma: no cover
    from qcfem.mesh.surface import SurfaceMesh

__all__ = [
    "Finished",
    "RemeshInput",
    "acceptable",
    "finish",
    "input_crossings",
    "lift",
    "lifts",
    "measure",
    "movable_count",
    "project",
    "project_to_surface",
    "repair",
    "repair_folds",
    "restore",
    "restore_fidelity",
    "uncross",
    "uncross_image",
    "unslide_folds",
]


#: Rounds of fidelity restoration and fold repair in :func:`restore`: the repair's
#: relaxation moves vertices, which can leave the input farther than the limit again
#: (the last round's repair only puts vertices back).
RESTORE_ROUNDS = 4


@dataclass(frozen=True)
class RemeshInput:
    """The input of a remesh and what every pass needs of it, the same on every rank.

    Every position here is relative to :attr:`centre`, the centre of the input's
    bounding box: the passes' moves are then rounded to the size's digits, not the
    position's (a unit square 1e8 from the origin, remeshed sliding its sides, came out
    1.8e-3 of its size from the same square at the origin: the round-off of 2e-8 in its
    smoothed positions changed which polishing moves were taken).

    Attributes:
        points: ``(n, 3)`` input positions (relative to :attr:`centre`).
        cells: ``(m, 3)`` or ``(m, 4)`` cells.
        used: ``(n,)`` bool, the vertices of some cell.
        boundary_vertices: ``(n,)`` bool, the boundary vertices.
        boundary_edges: ``(k, 2)`` boundary edges.
        movable: ``(n,)`` bool, the vertices the passes may move (used, interior,
            on no crease).
        tree: The input's :func:`qcfem.geometry.projection.centroid_tree`.
        sizes: ``(n,)`` per vertex, the size of its connected component
            (:func:`qcfem.remeshing.halo.component_sizes`; of the input, when it
            has one component).
        components: The number of connected components.
        limit: ``(n,)`` ``options.max_deviation`` times ``sizes`` (distances): how
            far each input vertex may end from the output.
        curves: The boundary loops sliding vertices move along (``None`` when
            none slides: ``options.slide_boundary`` ``"none"``, or ``"straight"``
            and no straight run).
        options: The remesh's options.
        finishes: Whether :func:`finish` runs its passes (normal constraint,
            projection on, ``options.finish``; triangles and quadrilaterals).
        comm: The ranks of the remesh.
        angles: The input's own angle figures.
        halo: This rank's part (:mod:`qcfem.remeshing.halo`): the arrays above are
            then of the local vertices and cells; ``None``: of the whole input.
        crossings: ``(k, 2)`` the input's pairs of crossing cells (global indices,
            those with a cell of this rank; :func:`input_crossings`).
        creases: Input indices of the vertices of the input's sharp creases
            (:func:`qcfem.geometry.creases.crease_vertex_ids` at
            ``options.crease_angle``), on every rank: fixed in the map, left out of
            :attr:`movable`; the finishing passes slide them along their creases
            (:attr:`crease_curves`).
        crease_curves: The creases as curves whose sliding vertices the finishing
            passes move along them (:mod:`qcfem.remeshing.crease_sliding`; ``None``
            without creases): their corners, branch and boundary vertices stay.
        crease_edges: ``(k, 2)`` the crease edges (rows; of this rank's part with a
            halo).
        centre: ``(3,)`` the centre of the input's bounding box (every rank's).
        input_points: ``(n, 3)`` the input positions as given (:meth:`absolute`).
        near_crossing_cells: Global indices of the cells next to them, on every rank.
            No walk over the input's neighbouring triangles settles a point on one
            of their triangles (:attr:`qcfem.geometry.projection.CentroidTree.settles`
            of :attr:`tree`): near another sheet the walk's answer depends on the
            partition; the exact search's does not.
    """

    points: np.ndarray
    cells: np.ndarray
    used: np.ndarray
    boundary_vertices: np.ndarray
    boundary_edges: np.ndarray
    movable: np.ndarray
    tree: cKDTree
    sizes: np.ndarray
    components: int
    limit: np.ndarray
    curves: BoundaryCurves | PartCurves | None
    options: RemeshOptions
    finishes: bool
    comm: MPI.Comm
    angles: AngleFigures
    halo: Halo | None = None
    crossings: np.ndarray = field(default_factory=lambda: np.empty((0, 2), dtype=np.int64))
    near_crossing_cells: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    creases: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    crease_curves: BoundaryCurves | PartCurves | None = None
    crease_edges: np.ndarray = field(default_factory=lambda: np.empty((0, 2), dtype=np.int64))
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    input_points: np.ndarray | None = None

    @property
    def given(self) -> np.ndarray:
        """``(n, 3)`` the input positions as given (:attr:`input_points`)."""
        assert self.input_points is not None  # set by prepare
        return self.input_points

    def absolute(self, image: np.ndarray) -> np.ndarray:
        """``image`` (relative to :attr:`centre`) as given positions: a vertex where the
        input has it is the input's, bit for bit."""
        same = np.all(image == self.points, axis=1)
        return np.where(same[:, None], self.given, image + self.centre)

    @property
    def sliding(self) -> np.ndarray:
        """``(n,)`` bool, the vertices that move along a curve: sliding boundary
        vertices and crease vertices (their rows)."""
        out = np.zeros(self.points.shape[0], dtype=bool)
        for curves in (self.curves, self.crease_curves):
            if curves is not None:
                out |= curves.sliding
        return out

    @property
    def crease_rows(self) -> np.ndarray:
        """``(n,)`` bool, the rows of :attr:`creases` (local ones with a halo)."""
        rows = np.arange(self.points.shape[0]) if self.halo is None else self.halo.vertices
        return np.isin(rows, self.creases)

    @classmethod
    def prepare(cls, surface: SurfaceMesh, options: RemeshOptions) -> RemeshInput:
        """The passes' input of ``surface`` on each rank (collective): its part
        (:meth:`distribute`) under MPI, the whole input (:meth:`broadcast`) in one
        process."""
        if surface.comm.size > 1:
            return cls.distribute(surface, options)
        return cls.broadcast(surface, options)

    @classmethod
    def distribute(cls, surface: SurfaceMesh, options: RemeshOptions) -> RemeshInput:
        """This rank's part of ``surface``'s input (:func:`qcfem.remeshing.halo.distribute`;
        collective): nothing of the input's length is held."""
        halo, given, cells = distribute(surface)
        centre = _centre(given, surface.comm)
        points = given - centre
        n = points.shape[0]
        edges = np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2)
        key = edges.min(axis=1).astype(np.int64) * n + edges.max(axis=1)
        _, first, counts = np.unique(key, return_index=True, return_counts=True)
        # an edge with an owned vertex has all its cells here; a boundary edge keeps
        # the direction of its cell
        boundary_edges = edges[first[counts == 1]]
        boundary_edges = boundary_edges[halo.owned[boundary_edges].any(axis=1)]  # not the rim
        boundary = np.zeros(n, dtype=bool)
        boundary[boundary_edges.ravel()] = True
        boundary = halo.update(boundary)
        used = np.ones(n, dtype=bool)
        sizes, components = component_sizes(halo, points, cells, used)
        edges_found = crease_edges(
            points, cells, sizes, options.crease_angle, vertex_ids=halo.vertices, comm=surface.comm
        )
        creases = np.unique(edges_found)
        on_crease = np.isin(halo.vertices, creases)
        local_edges = _local_edges(halo.vertices, edges_found)
        crease_curves = None
        if creases.size:  # the same on every rank
            crease_curves = PartCurves(halo, points, local_edges, boundary, pieces=True)
        triangles = triangulate(cells)
        tree = centroid_tree(points, triangles)
        assert halo.triangle_ids is not None
        halo.surface = DistributedSurface(surface.comm, points, triangles, halo.triangle_ids, tree)
        crossings, near_cells = input_crossings(halo, points, cells, tree)
        return cls(
            points=points,
            cells=cells,
            used=used,
            boundary_vertices=boundary,
            boundary_edges=boundary_edges,
            movable=~boundary & ~on_crease,
            tree=tree,
            sizes=sizes,
            components=components,
            limit=options.max_deviation * sizes,
            curves=_sliding(
                options,
                lambda angle, pieces: PartCurves(
                    halo,
                    points,
                    boundary_edges,
                    single_cell_vertices(cells, n) | on_crease,
                    pieces=pieces,
                    corner_angle=angle,
                ),
            ),
            options=options,
            finishes=options.finish and options.constraint == "normal" and options.project,
            comm=surface.comm,
            angles=AngleFigures.from_dict(angle_statistics(halo, points, cells)),
            halo=halo,
            crossings=crossings,
            near_crossing_cells=near_cells,
            creases=creases,
            crease_curves=crease_curves,
            crease_edges=local_edges,
            centre=centre,
            input_points=given,
        )

    @classmethod
    def broadcast(cls, surface: SurfaceMesh, options: RemeshOptions) -> RemeshInput:
        """Rank 0's validated input of ``surface``, on every rank of its communicator
        (each rank runs the passes on the whole of it, as one process).

        A surface without input on rank 0 (read in parallel, or a dolfinx mesh) is
        gathered onto every rank.
        """
        src, comm = surface.source, surface.comm
        if not surface.has_input:  # read in parallel, or a dolfinx mesh: gathered
            gathered = surface.gather_input(everywhere=True)
            assert gathered is not None  # on every rank
            src = validate_surface(*gathered, name=surface.name)
        fields = None
        if src is not None:
            fields = (src.points, src.cells, src.used, src.boundary_vertices, src.boundary_edges)
        if surface.has_input:
            fields = comm.bcast(fields, root=0)
        assert fields is not None  # broadcast, or gathered here
        given, cells, used, boundary_vertices, boundary_edges = fields
        centre = _centre(given[used])
        points = given - centre
        sizes, components = component_sizes(None, points, cells, used)
        edges_found = crease_edges(points, cells, sizes, options.crease_angle)
        creases = np.unique(edges_found)
        on_crease = np.zeros(points.shape[0], dtype=bool)
        on_crease[creases] = True
        crease_curves = None
        if creases.size:
            crease_curves = BoundaryCurves(
                points, edges_found, pinned=boundary_vertices, pieces=True
            )
        pinned = single_cell_vertices(cells, points.shape[0]) | on_crease
        curves = _sliding(
            options,
            lambda angle, pieces: BoundaryCurves(
                points, boundary_edges, corner_angle=angle, pinned=pinned, pieces=pieces
            ),
        )
        finishes = options.finish and options.constraint == "normal" and options.project
        tree = centroid_tree(points, triangulate(cells))
        crossings, near_cells = input_crossings(None, points, cells, tree)
        return cls(
            points=points,
            cells=cells,
            used=used,
            boundary_vertices=boundary_vertices,
            boundary_edges=boundary_edges,
            movable=used & ~boundary_vertices & ~on_crease,
            tree=tree,
            sizes=sizes,
            components=components,
            limit=options.max_deviation * sizes,
            curves=curves,
            options=options,
            finishes=finishes,
            comm=comm,
            angles=AngleFigures.from_dict(angle_statistics(None, points, cells)),
            crossings=crossings,
            near_crossing_cells=near_cells,
            creases=creases,
            crease_curves=crease_curves,
            crease_edges=edges_found,
            centre=centre,
            input_points=given,
        )


def _centre(points: np.ndarray, comm: MPI.Comm | None = None) -> np.ndarray:
    """``(3,)`` the centre of the bounding box of ``points`` (of every rank's, with
    ``comm``): the same bits on any number of ranks."""
    lo = np.asarray(points.min(axis=0, initial=np.inf), dtype=np.float64)
    hi = np.asarray(points.max(axis=0, initial=-np.inf), dtype=np.float64)
    if comm is not None:
        comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
    return np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), 0.0)


def _sliding(
    options: RemeshOptions, curves: Callable[[float, bool], BoundaryCurves | PartCurves]
) -> BoundaryCurves | PartCurves | None:
    """The boundary curves of ``options.slide_boundary`` (``curves(corner_angle,
    pieces)``; :func:`qcfem.remeshing.sliding.slide_corner_angle`; a vertex of a
    straight run stays on its own run, ``pieces``), or ``None`` when no vertex slides:
    ``"none"``, the area constraint, or no straight run (the same on every rank: the
    curves hold the whole boundary)."""
    angle = slide_corner_angle(options.slide_boundary)
    if angle is None or options.constraint != "normal":
        return None
    found = curves(angle, options.slide_boundary == "straight")
    return found if found.num_sliding > 0 or options.slide_boundary == "all" else None


def _local_edges(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The ``edges`` (input indices) with both vertices among a part's ``vertices``,
    in its local rows."""
    if vertices.size == 0 or edges.size == 0:
        return np.empty((0, 2), dtype=np.int64)
    order = np.argsort(vertices)
    where = np.minimum(np.searchsorted(vertices[order], edges), vertices.size - 1)
    found = (vertices[order][where] == edges).all(axis=1)
    return order[where[found]].reshape(-1, 2)


def movable_count(src: RemeshInput) -> int:
    """The vertices a remesh may move (every rank's; collective): the interior ones
    and the sliding boundary vertices."""
    sliding = 0 if src.curves is None else int(src.curves.num_sliding)
    return count_owned(src.halo, src.movable) + sliding


def crease_vertices_slid(src: RemeshInput, image: np.ndarray) -> int:
    """The crease vertices ``image`` moved (along their creases; every rank's,
    collective)."""
    moved = src.crease_rows & np.any(image != src.points, axis=1)
    return count_owned(src.halo, moved)


def cannot_better(src: RemeshInput, low: float, share: float) -> bool:
    """Whether no move can better a mesh of smallest angle ``low`` and share ``share``
    of angles below 30 degrees (:func:`qcfem.reports.betters`): none is below 30 and
    the smallest is that of a cell with no vertex free to move (:func:`fixed_min_angle`;
    collective)."""
    if share > 0.0:
        return False
    locked = fixed_min_angle(src)
    return locked is not None and locked <= low * (1 + 1e-6)


def fixed_min_angle(src: RemeshInput) -> float | None:
    """The smallest angle (degrees) of the input's cells none of whose vertices may
    move (every vertex on a fixed boundary or a crease; collective): no remesh raises
    an angle below it.  ``None`` when every cell has a vertex that may move."""
    free = src.movable | src.sliding
    fixed = ~np.any(free[src.cells], axis=1)
    if src.halo is not None:
        fixed &= src.halo.owned_cells
    angles = interior_angles(src.points, src.cells[fixed])
    low = float(np.degrees(angles.min(initial=np.inf)))
    low = low if src.halo is None else src.halo.min(low)
    return low if np.isfinite(low) else None


def project_to_surface(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    tree: cKDTree | None = None,
    halo: Halo | None = None,
) -> np.ndarray:
    """``image`` with the ``movable`` vertices moved to their closest points on the source.

    ``tree`` is the source's :func:`qcfem.geometry.projection.centroid_tree`, when projecting
    repeatedly onto the same surface; ``halo``: the arrays are this rank's part
    (:mod:`qcfem.remeshing.halo`; collective).  Each vertex's search walks from a
    triangle of its own input star first, then from its nearest centroid's
    (:func:`qcfem.geometry.projection.closest_points`), before the k-d tree search.
    """
    out = image.copy()
    triangles = triangulate(cells)
    rows = movable if halo is None else movable & halo.owned
    start = vertex_triangles(triangles, source.shape[0])[rows]
    out[rows] = closest_on_input(halo, image[rows], source, triangles, tree, start=start)[0]
    return update(halo, out)


def _cell_vertices(halo: Halo | None, cells: np.ndarray, which: np.ndarray, n: int) -> np.ndarray:
    """``(n,)`` bool, the vertices of the cells ``which`` (indices; collective)."""
    out = np.zeros(n, dtype=bool)
    out[cells[which].ravel()] = True
    return update(halo, out)


def _ring_around(halo: Halo | None, cells: np.ndarray, marked: np.ndarray) -> np.ndarray:
    """The ``marked`` vertices (of some cell) and their neighbours: the vertices of every
    cell with a marked one (collective)."""
    out = marked.copy()
    out[cells[np.any(marked[cells], axis=1)].ravel()] = True
    return update(halo, out)


def _next_ring(
    halo: Halo | None,
    cells: np.ndarray,
    marked: np.ndarray,
    allowed: np.ndarray,
    rings: tuple[int, ...] = (0, 1),
) -> tuple[np.ndarray, bool]:
    """The vertices a ring-by-ring pass takes next (:func:`restore_fidelity`,
    :func:`unslide_folds`, :func:`uncross_image`; :func:`repair_folds` grows its region
    by :func:`_ring_around` alone): the ``allowed`` ones among ``marked`` grown by each
    count of ``rings`` in turn, the first count that gives some on some rank; with none,
    every allowed vertex, the last resort (collective).

    Returns:
        The vertices, and whether they are the last resort.
    """
    grown, done = marked, 0
    for count in rings:
        for _ in range(count - done):
            grown = _ring_around(halo, cells, grown)
        done = count
        new = grown & allowed
        if anywhere(halo, new.any()):
            return new, False
    return allowed.copy(), True


def repair_folds(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    relax: int = 3,
    tree: cKDTree | None = None,
    halo: Halo | None = None,
    keep_stuck: bool = False,
) -> tuple[np.ndarray, int]:
    """Remove the folds of a remeshed image, locally.

    Around the folded cells (their vertices, growing by one ring each pass),
    first ``relax`` passes move the vertices to the mean of their neighbours,
    projected onto the source surface (a local Laplacian relaxation, which
    usually untangles a fold and keeps the cells good); what is still folded
    then gets its input positions back, ring by ring.  The input is
    fold-free, so the loop ends: at the latest when the region stops growing
    (every movable vertex it reaches is back), and a fold left then is made
    by vertices that are not ``movable`` (sliding boundary vertices).

    ``tree`` is the source's :func:`qcfem.geometry.projection.centroid_tree` (built here
    when not given); ``halo``: the arrays are this rank's part
    (:mod:`qcfem.remeshing.halo`; collective).

    Args:
        keep_stuck: Return such folds as they are (for :func:`unslide_folds` to
            put their sliding vertices back) instead of putting every movable
            vertex back.

    Returns:
        The repaired image and the number of vertices moved by the repair (all ranks).
    """
    tree = centroid_tree(source, triangulate(cells)) if tree is None else tree
    out = image.copy()
    touched = np.zeros(source.shape[0], dtype=bool)
    region = np.zeros_like(touched)
    owned = np.ones_like(touched) if halo is None else halo.owned
    total = source.shape[0] if halo is None else halo.num_vertices
    for attempt in range(relax + total):
        bad = folds(source, out, cells)
        if not anywhere(halo, bad.size > 0):
            return out, count_owned(halo, touched)
        grow = _ring_around(halo, cells, _cell_vertices(halo, cells, bad, touched.size)) & movable
        if not anywhere(halo, region.any() or grow.any()):
            break
        if attempt > relax and not anywhere(halo, (grow & ~region).any()):
            if keep_stuck:  # stuck: every movable vertex near the folds is back
                return out, count_owned(halo, touched)
            break
        region |= grow
        if attempt < relax:
            rows = region & owned
            target = neighbour_mean(out, cells)[rows]
            out[rows] = closest_on_input(halo, target, source, triangulate(cells), tree)[0]
            out = update(halo, out)
        else:
            out[region] = source[region]
        touched |= region
    out[movable] = source[movable]
    return out, count_owned(halo, movable)


def restore_fidelity(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    limit: float | np.ndarray,
    halo: Halo | None = None,
    back_to: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Put input vertices back where the input is farther than ``limit`` from the output.

    A remeshed surface whose vertices lie on the input can still cut across
    a sharp or strongly curved region, leaving input vertices off it.  Those
    vertices (then their neighbours, ring by ring) get their input positions
    back until every input vertex is within ``limit`` (a distance, or one per
    vertex: the limit of its component) of the output; the input itself
    satisfies that, so the loop ends.  ``halo``: the
    arrays are this rank's part (:mod:`qcfem.remeshing.halo`; collective).

    Args:
        back_to: The positions the ``movable`` vertices go back to (default:
            ``source``, the input's); the loop then ends where they keep the
            input within ``limit``, or with every movable vertex back.

    Returns:
        The image and the number of vertices put back (all ranks).
    """
    source_back = source if back_to is None else back_to
    out = image.copy()
    back = np.zeros(source.shape[0], dtype=bool)
    while True:
        far = distances_to_image(halo, source, out, cells, limit) > limit
        if not anywhere(halo, far.any()):
            return out, count_owned(halo, back)
        new, last = _next_ring(halo, cells, far, movable & ~back)  # or one ring around
        if last:
            out[movable] = source_back[movable]
            return out, count_owned(halo, movable)
        out[new] = source_back[new]
        back |= new


#: Halvings of a vertex's move in :func:`uncross_image` before it is put back whole.
UNCROSS_HALVINGS = 4

#: Rings of cells around the input's own crossings whose pairs :func:`uncross_image`
#: leaves alone.
UNCROSS_RINGS = 2

#: Rings of cells around the input's own crossings on whose triangles no walk settles a
#: point (:func:`input_crossings`): there another sheet can be nearer than the walk's
#: answer, which then depends on the partition.  Measured on Bohemian domes (crossing
#: at a shallow angle along a curve) on 2 and 3 processes: 2 rings were enough for
#: pyvista's 50 x 50 grid, a 40 x 40 one needed 6.
SETTLE_RINGS = 8


def uncross_image(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    limit: float | np.ndarray | None = None,
    tree: cKDTree | None = None,
    halo: Halo | None = None,
    whole: np.ndarray | None = None,
    onto_input: bool = True,
    crossings: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, int, int]:
    """Take moves back where the output crosses itself and the input does not.

    Where two sheets come closer than a cell's size, a move along one can take a cell
    through the other.  The vertices of the cells of such new pairs
    (:func:`qcfem.geometry.intersections.self_intersections`; not a pair of the
    input's, nor of a cell within :data:`UNCROSS_RINGS` rings of one, where the
    input's line of crossings moves with the vertices) have their moves halved and
    projected onto the input, up to :data:`UNCROSS_HALVINGS` times, then undone,
    ring by ring, until no new pair is left, no cell is folded or sharper than both
    the image's sharpest and itself in the input, and, with ``limit``, the input is
    within ``limit`` of the output (:func:`restore_fidelity`).  Moves only shrink,
    so the loop ends (at worst with the input).

    Args:
        tree: The input's :func:`qcfem.geometry.projection.centroid_tree`.
        halo: The arrays are this rank's part (:mod:`qcfem.remeshing.halo`;
            collective); pairs are found across the ranks.
        whole: Vertices whose moves are undone at once (sliding boundary vertices).
        onto_input: Whether a halved move is projected onto the input's triangles.
        crossings: The input's pairs and the cells next to them
            (:func:`input_crossings`; found here when not given).

    Returns:
        The image, the number of vertices moved back and the pairs of cells that
        still cross (the input's or next to them; all ranks).
    """
    out = image.copy()
    ids = np.arange(cells.shape[0]) if halo is None else halo.cell_ids
    pairs = crossing_pairs(halo, out, cells)
    if not anywhere(halo, pairs.size > 0):
        return out, 0, 0
    if onto_input and tree is None:
        tree = centroid_tree(source, triangulate(cells))
    scale = np.int64(cells.shape[0] if halo is None else halo.num_cells)
    if crossings is None:
        crossings = input_crossings(halo, source, cells)
    known, near = crossings  # the input's own pairs, and the cells next to them
    known = known[:, 0] * scale + known[:, 1]
    smallest = _angle_floor(halo, image, source, cells)
    level = np.zeros(source.shape[0], dtype=np.int64)  # halvings so far
    jump = np.zeros_like(movable) if whole is None else whole
    step = partial(
        _step_back, image=image, source=source, cells=cells, movable=movable, level=level
    )
    while True:
        fresh = ~np.isin(pairs[:, 0] * scale + pairs[:, 1], known)
        fresh &= ~np.isin(pairs, near).any(axis=1)
        bad = np.isin(ids, pairs[fresh])
        bad |= np.degrees(interior_angles(out, cells)).min(axis=1) < smallest
        bad[folds(source, out, cells)] = True
        if anywhere(halo, bad.any()):
            out, new = step(out, bad=bad, jump=jump, tree=tree if onto_input else None, halo=halo)
        elif limit is not None:
            before = out
            free = movable & (level <= UNCROSS_HALVINGS)
            out, _ = restore_fidelity(out, source, cells, free, limit, halo=halo)
            new = np.any(out != before, axis=1)
            level[new] = UNCROSS_HALVINGS + 1
        else:
            new = np.zeros_like(movable)
        if not anywhere(halo, new.any()):
            moved = count_owned(halo, np.any(out != image, axis=1))
            return out, moved, _pair_count(halo, ids, pairs)
        # the pairs again, of every cell that moved or was in one (a pair's other cell
        # may be another rank's: its new position comes with it)
        again = np.any(new[cells], axis=1) | np.isin(ids, pairs)
        pairs = crossing_pairs(halo, out, cells, among=again)


def _angle_floor(
    halo: Halo | None, image: np.ndarray, source: np.ndarray, cells: np.ndarray
) -> np.ndarray:
    """Per cell, how sharp :func:`uncross_image` lets it be (degrees): the smaller of the
    image's sharpest angle (every rank's) and the cell's own in the input."""
    sharpest = float(np.degrees(interior_angles(image, cells)).min(initial=180.0))
    floor = sharpest if halo is None else halo.min(sharpest)
    return np.minimum(floor, np.degrees(interior_angles(source, cells)).min(axis=1))


def _near_crossings(
    halo: Halo | None, ids: np.ndarray, cells: np.ndarray, known: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """The cells near the input's crossing pairs ``known`` (``n`` local vertices;
    collective): the global indices of those within :data:`UNCROSS_RINGS` rings, on every
    rank, and which of this rank's cells are within :data:`SETTLE_RINGS` rings (one
    growth, ring by ring)."""
    near = np.isin(ids, known)
    if not anywhere(halo, known.size > 0):
        return np.empty(0, dtype=np.int64), near
    close = near
    for ring in range(max(UNCROSS_RINGS, SETTLE_RINGS)):
        if ring == UNCROSS_RINGS:
            close = near
        touched = np.zeros(n, dtype=bool)
        touched[cells[near].ravel()] = True
        near = np.any(update(halo, touched)[cells], axis=1)
    if UNCROSS_RINGS >= SETTLE_RINGS:
        close = near
    if halo is None:
        return ids[close], near
    mine = ids[close & halo.owned_cells]
    return np.unique(np.concatenate(halo.comm.allgather(mine))), near


def input_crossings(
    halo: Halo | None, points: np.ndarray, cells: np.ndarray, tree: CentroidTree | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Where the input crosses itself (collective): its crossing pairs (global cell
    indices, those with a cell of this rank) and the global indices of the cells within
    :data:`UNCROSS_RINGS` rings of them (on every rank; where the input crosses itself,
    the line along which it does moves with the vertices, and the pairs of cells that
    straddle it change without a new crossing).  ``tree``: the input's
    :class:`~qcfem.geometry.projection.CentroidTree` (of ``triangulate(cells)``), whose
    walks then settle no point on the triangles of the cells within
    :data:`SETTLE_RINGS` rings."""
    ids = np.arange(cells.shape[0]) if halo is None else halo.cell_ids
    known = crossing_pairs(halo, points, cells)
    near_ids, settle = _near_crossings(halo, ids, cells, known, points.shape[0])
    if tree is not None and settle.any():
        tree.settles = ~np.tile(settle, tree.n // max(cells.shape[0], 1))
    return known, near_ids


def _step_back(
    out: np.ndarray,
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    movable: np.ndarray,
    bad: np.ndarray,
    level: np.ndarray,
    jump: np.ndarray,
    tree: cKDTree | None,
    halo: Halo | None,
) -> tuple[np.ndarray, np.ndarray]:
    """One round of :func:`uncross_image`: the movable vertices of the ``bad`` cells
    (or, with all of them back, of the ring around) take their next halving
    (``level``, in place), projected onto the input (with its ``tree``; none: not
    projected), or their input position (at once for the ``jump`` vertices)."""
    last = UNCROSS_HALVINGS + 1  # the move undone
    near = _cell_vertices(halo, cells, bad, movable.size)
    new, _ = _next_ring(halo, cells, near, movable & (level < last))  # last: the input
    level[new] += 1
    level[new & jump] = last
    half = new & (level < last)
    out = out.copy()
    out[new] = source[new]
    if anywhere(halo, half.any()):
        shrink = 0.5 ** level[half][:, None]
        out[half] = source[half] + shrink * (image[half] - source[half])
        if tree is not None:
            out = project_to_surface(out, source, cells, half, tree, halo)
    return out, new


def _pair_count(halo: Halo | None, ids: np.ndarray, pairs: np.ndarray) -> int:
    """The number of ``pairs`` over the ranks: each counted by its lower cell's owner."""
    if halo is None:
        return int(pairs.shape[0])
    return halo.sum(int(np.count_nonzero(np.isin(pairs[:, 0], ids[halo.owned_cells]))))


def unslide_folds(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    curves: BoundaryCurves | PartCurves,
    movable: np.ndarray,
    tree: cKDTree,
    halo: Halo | None = None,
    relax: int = 3,
) -> tuple[np.ndarray, int]:
    """Give sliding boundary vertices of still-folded cells their input positions back.

    :func:`repair_folds` moves interior vertices only; a fold that a sliding
    vertex causes is undone here, ring by ring, then repaired again (the
    interior kept where it does not fold: ``keep_stuck``).  ``halo``: the
    arrays are this rank's part (collective).

    Returns:
        The image and the number of sliding vertices put back (all ranks).
    """
    out, back = image.copy(), np.zeros(source.shape[0], dtype=bool)
    while True:
        bad = folds(source, out, cells)
        if not anywhere(halo, bad.size > 0):
            return out, count_owned(halo, back)
        near = _cell_vertices(halo, cells, bad, back.size)
        new, last = _next_ring(halo, cells, near, curves.sliding & ~back, rings=(1,))
        if last and not anywhere(halo, new.any()):  # every sliding vertex is back
            return out, count_owned(halo, back)
        out[new] = source[new]
        back |= new
        out, _ = repair_folds(
            out, source, cells, movable, relax, tree=tree, halo=halo, keep_stuck=not last
        )


def project(src: RemeshInput, image: np.ndarray) -> np.ndarray:
    """Sliding vertices onto their boundary loop; under the normal constraint (with
    ``options.project``) the interior vertices onto the input surface."""
    if src.curves is not None:
        image = src.curves.project(image)
    if src.options.project and src.options.constraint == "normal":
        image = project_to_surface(
            image, src.points, src.cells, src.movable, src.tree, halo=src.halo
        )
    return image


def repair(src: RemeshInput, image: np.ndarray) -> tuple[np.ndarray, int]:
    """No folds: :func:`repair_folds`, then :func:`unslide_folds` when sliding.

    Returns:
        The image and the number of vertices put back.
    """
    return _repair(src, image, relax=3)


def _repair(src: RemeshInput, image: np.ndarray, relax: int) -> tuple[np.ndarray, int]:
    """:func:`repair` with ``relax`` relaxation passes."""
    pts, tri, movable, sliding = src.points, src.cells, src.movable, src.curves is not None
    image, reverted = repair_folds(
        image, pts, tri, movable, relax=relax, tree=src.tree, halo=src.halo, keep_stuck=sliding
    )
    if src.curves is not None:
        image, back = unslide_folds(image, pts, tri, src.curves, movable, src.tree, src.halo, relax)
        reverted += back
    return image, reverted


def restore(src: RemeshInput, image: np.ndarray) -> tuple[np.ndarray, int]:
    """Under the normal constraint, keep the input within ``limit`` of the output
    (:func:`restore_fidelity`, sliding vertices included), then repair what that folds.

    Returns:
        The image and the number of vertices put back.
    """
    if src.options.constraint != "normal":
        return image, 0
    pts, tri, movable = src.points, src.cells, src.movable
    either = movable | src.sliding
    total = 0
    for round in range(RESTORE_ROUNDS):  # the repair's relaxation may move the surface again
        image, kept = restore_fidelity(image, pts, tri, either, src.limit, halo=src.halo)
        relax = 3 if round < RESTORE_ROUNDS - 1 else 0  # the last only puts vertices back
        image, again = _repair(src, image, relax)
        total += kept + again
        if again == 0:
            break
    return image, total


@dataclass(frozen=True)
class Finished:
    """What :func:`finish` returns.

    Attributes:
        image: The finished image (the map's result when nothing was kept).
        figures: The map's own figures and what the passes did.
        seconds: Time spent in the finishing passes (0 when they did not run).
    """

    image: np.ndarray
    figures: FinishFigures
    seconds: float


def finish(src: RemeshInput, image: np.ndarray, slide: bool = True) -> Finished:
    """The finishing passes on a repaired result, when ``src.finishes``.

    Smoothing (:func:`qcfem.remeshing.polish.best_smoothing`) then polishing
    (:func:`qcfem.remeshing.polish.polish_angles`), else polishing alone, each
    followed by :func:`restore` (fidelity and folds); the first
    whose result is fold-free, makes neither the smallest angle nor the
    share below 30 degrees worse than the map's and betters one of them is kept.
    A pass that betters neither is not taken: its moves only trade one cell's
    angles for another's (a square graded towards a corner, whose smallest angle
    is a boundary cell's: 62 vertices polished, the largest angle 90 -> 149
    degrees), and the input then comes back as it was.  The sliding boundary vertices
    are smoothed and polished along their curves, unless not ``slide`` (a run with the
    boundary kept fixed).
    """
    halo = src.halo
    angles = angle_statistics(halo, image, src.cells)
    low, share = angles["min_angle_deg"], angles["share_below_30_deg"]
    if not src.finishes or cannot_better(src, low, share):
        return Finished(image, FinishFigures(low, share), 0.0)
    t0 = time.perf_counter()
    pts, tri, movable, tree = src.points, src.cells, src.movable, src.tree
    figures = FinishFigures(low, share)
    out = image
    quads = tri.shape[1] == 4  # corner angles of quadrilaterals (qcfem.remeshing.quads)
    smoothing = best_quad_smoothing if quads else best_smoothing
    polishing = polish_quad_angles if quads else polish_angles
    # the sliding boundary vertices are smoothed along their curves too, and polished
    # along them after the crease vertices
    boundary = _along(src.curves, src.boundary_edges, pts.shape[0]) if slide else None
    creases = _along(src.crease_curves, src.crease_edges, pts.shape[0])
    along = [s for s in (creases, boundary) if s is not None]
    for smooth in (True, False):
        trial, sweeps = image, 0
        if smooth:
            trial, sweeps = smoothing(
                trial, pts, tri, movable, src.limit, tree=tree, halo=halo, slides=boundary
            )
        trial, polished = polishing(trial, pts, tri, movable, tree=tree, limit=src.limit, halo=halo)
        for slides in along:  # then along the curves, and around them again
            trial, slid = polish_creases(
                trial, pts, tri, slides, tree=tree, limit=src.limit, halo=halo
            )
            if anywhere(halo, slid > 0):
                trial, again = polishing(
                    trial, pts, tri, movable, tree=tree, limit=src.limit, halo=halo
                )
                polished += slid + again
        trial, kept = restore(src, trial)
        after = angle_statistics(halo, trial, tri)
        low1, share1 = after["min_angle_deg"], after["share_below_30_deg"]
        if (
            low1 >= low
            and share1 <= share
            and betters(low, share, low1, share1)
            and fold_count(halo, pts, trial, tri) == 0
        ):
            out = trial
            figures = FinishFigures(low, share, sweeps, polished, kept)
            break
    return Finished(out, figures, time.perf_counter() - t0)


def _along(curves: BoundaryCurves | PartCurves | None, edges: np.ndarray, n: int) -> Slides | None:
    """The sliding vertices of ``curves`` (``None``: none) with their two neighbours
    along its ``edges`` (rows of the ``n`` vertices)."""
    return None if curves is None else Slides(curves, crease_neighbours(edges, n))


def uncross(src: RemeshInput, image: np.ndarray) -> tuple[np.ndarray, int, int]:
    """No new crossings: :func:`uncross_image`, with the input kept within the deviation
    limit under the normal constraint (sliding vertices go back too).

    Returns:
        The image, the vertices put back and the pairs of cells that still cross.
    """
    sliding = src.sliding
    movable = src.movable | sliding
    limit = src.limit if src.options.constraint == "normal" else None
    onto = src.options.project and src.options.constraint == "normal"
    crossings = (src.crossings, src.near_crossing_cells)
    return uncross_image(
        image, src.points, src.cells, movable, limit, src.tree, src.halo, sliding, onto, crossings
    )


def lift(src: RemeshInput, image: np.ndarray) -> tuple[np.ndarray, int]:
    """With ``options.projection`` ``"smooth"`` or ``"auto"`` (normal constraint,
    ``project``): the vertices that moved, from the input's triangles onto its smooth
    surface (:class:`qcfem.geometry.smooth.PhongSurface`).  A vertex the lift would
    take farther than its deviation limit from the triangles stays on them (the Phong
    offset, ``h^2 kappa / 8``, can exceed 0.5% on a coarse mesh), so the output stays
    within ``max_deviation`` of the input both ways.  The vertices of cells the lift
    would fold or make worse (:func:`_guard_lift`) stay on the triangles, ring by
    ring (a fold of ``image`` itself is left as it is), and so do those around an
    input vertex the lift would take farther than ``max_deviation`` from the
    output (:func:`restore_fidelity`, back to ``image``): the lift keeps a finished
    run acceptable (before, a finish whose deviation limit binds was dropped with
    its lift: ``fertility-femus`` 10.49 instead of 14.58 degrees), and neither of
    its figures gets worse (``gpp-knot``: the share of angles below 30 degrees
    rose 13.8% -> 15.1% when every moved vertex was lifted).

    Returns:
        The image and the number of vertices lifted.
    """
    if not lifts(src.options):
        return image, 0
    halo = src.halo
    mine = src.movable if halo is None else src.movable & halo.owned
    moved = np.flatnonzero(mine & np.any(image != src.points, axis=1))
    triangles = triangulate(src.cells)
    # a moved vertex is near its own input triangles: the search walks from one
    start = vertex_triangles(triangles, src.points.shape[0])[moved]
    if halo is None:
        feet = closest_points(
            image[moved], src.points, triangles, tree=src.tree, start=start, return_triangles=True
        )[2]
        lifted = PhongSurface(src.points, triangles).lift(image[moved], feet)
    else:
        lifted = _lift_parts(halo, src.points, triangles, image[moved], start)
    out = image.copy()
    # a vertex the lift takes farther than its limit from the triangles stays on them
    keep = np.linalg.norm(lifted - image[moved], axis=1) <= src.limit[moved]
    before = _CellFigures(src, image)
    while True:
        out, keep = _guard_lift(src, image, out, moved, lifted, keep, before)
        on = np.zeros(image.shape[0], dtype=bool)
        on[moved[keep]] = True
        out, back = restore_fidelity(
            out, src.points, src.cells, update(halo, on), src.limit, halo, back_to=image
        )
        if back == 0:  # counted: the vertices the lift moved (none on a planar mesh)
            changed = mine & np.any(out != image, axis=1)
            return out, count_owned(halo, changed)
        keep &= np.all(out[moved] != image[moved], axis=1)  # the ones put back stay


def lifts(options: RemeshOptions) -> bool:
    """Whether :func:`lift` runs: ``projection`` ``"smooth"`` or ``"auto"``, the normal
    constraint and ``project``."""
    smooth = options.projection in ("smooth", "auto")
    return smooth and options.constraint == "normal" and options.project


class _CellFigures:
    """Per cell of an image: its smallest angle and its angles below
    :data:`~qcfem.geometry.metrics.BAD_ANGLE_DEG` (degrees), and the smallest angle of
    every rank's cells (collective)."""

    def __init__(self, src: RemeshInput, image: np.ndarray) -> None:
        angles = np.degrees(interior_angles(image, src.cells))
        self.low = angles.min(axis=1, initial=np.inf)
        self.bad = np.count_nonzero(angles < BAD_ANGLE_DEG, axis=1)
        halo = src.halo
        own = self.low if halo is None else self.low[halo.owned_cells]
        smallest = float(own.min(initial=np.inf))
        self.smallest = smallest if halo is None else halo.min(smallest)

    def worse(self, other: _CellFigures) -> np.ndarray:
        """The cells whose figures in ``other`` are worse than these: more angles below
        30 degrees, or an angle below the smallest of every cell here."""
        return (other.bad > self.bad) | (other.low < self.smallest)


def _guard_lift(
    src: RemeshInput,
    image: np.ndarray,
    out: np.ndarray,
    moved: np.ndarray,
    lifted: np.ndarray,
    keep: np.ndarray,
    before: _CellFigures,
) -> tuple[np.ndarray, np.ndarray]:
    """The lift of the vertices ``moved[keep]`` (positions ``lifted``, the others at
    ``image``, whose cells' figures are ``before``), less those of the cells it folds
    or makes worse (:meth:`_CellFigures.worse`: neither the smallest angle nor the
    share below 30 degrees of ``image`` can get worse), ring by ring; the image and
    which of ``moved`` stay lifted (collective)."""
    halo = src.halo
    while True:
        out[moved] = np.where(keep[:, None], lifted, image[moved])
        out = update(halo, out)
        bad = np.union1d(
            folds(src.points, out, src.cells), np.flatnonzero(before.worse(_CellFigures(src, out)))
        )
        if not anywhere(halo, bad.size > 0) or not anywhere(halo, keep.any()):
            return out, keep
        near = np.zeros(src.points.shape[0], dtype=bool)
        near[src.cells[bad].ravel()] = True
        kept = keep & ~update(halo, near)[moved]
        if not anywhere(halo, (kept != keep).any()):  # folded before the lift
            return out, keep
        keep = kept


def _lift_parts(
    halo: Halo, points: np.ndarray, triangles: np.ndarray, queries: np.ndarray, start: np.ndarray
) -> np.ndarray:
    """The Phong lift of this rank's ``queries`` (collective): the vertex normals of
    the owned vertices from their stars, the ghosts' from their owners; a point whose
    closest triangle is another rank's is lifted there.  ``start``: a local triangle
    near each query, where its search walks from."""
    assert halo.surface is not None
    normals = halo.update(vertex_normals(points, triangles))
    features = halo.update(feature_vertices(points, triangles, normals))
    phong = PhongSurface(points, triangles, normals=normals, features=features)
    _, _, feet, ranks = halo.surface.closest_points(queries, start=start, return_ranks=True)
    out = np.empty_like(queries)
    here = feet >= 0
    out[here] = phong.lift(queries[here], feet[here])
    elsewhere = np.flatnonzero(~here)
    out[elsewhere] = halo.surface.evaluate(queries[elsewhere], ranks[elsewhere], phong.lift)
    return out


def measure(src: RemeshInput, image: np.ndarray) -> MeshFigures:
    """Quality of ``image`` against the input: angles, folds and the two deviations
    (collective)."""
    used, halo = src.used, src.halo
    angles = AngleFigures.from_dict(angle_statistics(halo, image, src.cells))
    count = fold_count(halo, src.points, image, src.cells)
    if src.components > 1:
        return MeshFigures(angles, count, *_component_deviations(src, image))
    size = float(src.sizes.max(initial=0.0))  # one component: the input's extent
    size = size if halo is None else halo.max(size)
    if halo is None:
        near = np.flatnonzero(used)  # each vertex is near its own image
        out_to_in = largest_distance_to_surface(image[used], src.points, src.cells, near=near)
        in_to_out = largest_distance_to_surface(src.points[used], image, src.cells, near=near)
    else:  # the input's own search for the first
        out_to_in = largest_distance_to_image(halo, image, src.points, src.cells, halo.surface)
        in_to_out = largest_distance_to_image(halo, src.points, image, src.cells)
    return MeshFigures(angles, count, out_to_in / size, in_to_out / size)


def _component_deviations(src: RemeshInput, image: np.ndarray) -> tuple[float, float]:
    """The largest distance of an output vertex from the input and of an input vertex
    from the output, each over the size of its component (collective)."""
    halo = src.halo
    mine = src.used if halo is None else src.used & halo.owned
    rows = np.flatnonzero(mine)
    if halo is None:
        out_to_in = distance_to_surface(image[rows], src.points, src.cells, near=rows)
    else:
        assert halo.surface is not None
        start = vertex_triangles(triangulate(src.cells), src.points.shape[0])[rows]
        out_to_in = halo.surface.closest_points(image[rows], start=start)[1]
    in_to_out = distances_to_image(halo, src.points, image, src.cells, None)[rows]
    sizes = src.sizes[rows]
    ratios = [float((d / sizes).max(initial=0.0)) for d in (out_to_in, in_to_out)]
    if halo is not None:
        ratios = [halo.max(r) for r in ratios]
    return ratios[0], ratios[1]


def acceptable(run: RemeshRun, before: AngleFigures, max_deviation: float) -> bool:
    """Fold-free, neither figure worse than the input's (``before``), one of them
    better, and the input within ``max_deviation`` of the output ("never worse")."""
    out = run.output
    low, share = out.angles.min_angle_deg, out.angles.share_below_30_deg
    low0, share0 = before.min_angle_deg, before.share_below_30_deg
    close = out.deviation_input_to_output <= max_deviation
    return (
        out.folds == 0
        and low >= low0
        and share <= share0
        and close
        and betters(low0, share0, low, share)
    )
