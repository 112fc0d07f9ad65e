"""Boundary vertices that slide along their boundary curve (``qcfem remesh --slide-boundary``).

A fixed boundary vertex keeps its cells: a square graded towards its sides has
its worst cells there.  A sliding boundary vertex is free in the QC Iteration
(the normal constraint keeps it near the surface, a penalty on the tangent line
of the boundary keeps it near the boundary) and is then put back onto the
input's boundary polyline, at its closest point on the same boundary loop.
Corners stay fixed: the vertices where the boundary turns by more than the
corner angle, so that the outline keeps its shape; a loop with fewer than two
corners keeps two of its vertices fixed (its first and the one half-way round),
which takes away the rotation a smooth loop would otherwise be free to make.

By default (``slide_boundary="straight"``) the corner angle is
:data:`STRAIGHT_ANGLE`: only the vertices of straight runs of the boundary
slide, along the straight lines they are on, and the outline is the input's
exactly.  With ``"all"`` it is :data:`CORNER_ANGLE`: curved boundaries slide
too, along their polylines (their outline then cuts the input's corners below
30 degrees, within the deviation limit).

Nothing here needs dolfinx.  Under MPI every rank holds the whole boundary (not
the whole input): :class:`PartCurves` gathers the loops and answers for the rank's
part of the mesh (:mod:`qcfem.remeshing.halo`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from qcfem.options import CORNER_ANGLE, STRAIGHT_ANGLE

if TYPE_CHECKING:  # pragma: no cover
    from qcfem.remeshing.halo import Halo

__all__ = [
    "CORNER_ANGLE",
    "STRAIGHT_ANGLE",
    "BoundaryCurves",
    "PartCurves",
    "position_marker",
    "single_cell_vertices",
    "slide_corner_angle",
]


def slide_corner_angle(mode: str) -> float | None:
    """The corner angle (degrees) of a ``slide_boundary`` mode (``None``: no vertex
    slides)."""
    return {"straight": STRAIGHT_ANGLE, "all": CORNER_ANGLE}.get(mode)


class BoundaryCurves:
    """The boundary loops of a surface: which vertices slide, and where to.

    Args:
        points: ``(n, 3)`` input positions.
        boundary_edges: ``(b, 2)`` vertex pairs of the boundary edges.
        corner_angle: Turning angle (degrees) above which a vertex is a corner.
        pinned: ``(n,)`` bool, boundary vertices fixed whatever their turning:
            those of a single cell (:func:`single_cell_vertices`), whose two
            boundary edges are that cell's, so that sliding either way can only
            flatten it (``gpp-face.obj``: 165 -> 179.8 degrees).
        pieces: A sliding vertex stays on its own piece of curve, between fixed
            vertices, not only on its own loop (for the creases of
            :mod:`qcfem.geometry.creases`, whose networks branch: past a branch
            vertex the nearest point can be on another branch).
    """

    def __init__(
        self,
        points: np.ndarray,
        boundary_edges: np.ndarray,
        corner_angle: float = CORNER_ANGLE,
        pinned: np.ndarray | None = None,
        pieces: bool = False,
    ) -> None:
        n = points.shape[0]
        e = np.asarray(boundary_edges, dtype=np.int64).reshape(-1, 2)
        self.points = points
        self.edges = e
        on = np.zeros(n, dtype=bool)
        on[e.ravel()] = True
        graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        self.loop = np.where(on, labels, -1)  # loop label of each boundary vertex
        self.edge_loop = self.loop[e[:, 0]]
        # turning angle at each boundary vertex: between its two boundary edges
        t = points[e[:, 1]] - points[e[:, 0]]
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        incoming = np.zeros((n, 3))
        outgoing = np.zeros((n, 3))
        incoming[e[:, 1]] = t
        outgoing[e[:, 0]] = t
        cos_turn = np.clip((incoming * outgoing).sum(axis=1), -1.0, 1.0)
        turn = np.degrees(np.arccos(cos_turn))
        degree = np.bincount(e.ravel(), minlength=n)
        fixed = on & ((turn > corner_angle) | (degree != 2))
        if pinned is not None:
            fixed |= on & pinned
        for label in np.unique(self.loop[on]):
            members = np.flatnonzero(self.loop == label)
            if np.count_nonzero(fixed[members]) < 2:
                fixed[members[0]] = True
                fixed[members[len(members) // 2]] = True
        self.fixed = fixed
        self.sliding = on & ~fixed
        self._classes = _edge_classes(points, e)
        # a vertex at a fixed one's position (the other side of a seam cut open) is
        # fixed too, as the map of a distributed mesh marks them (marker)
        twins = self.sliding & self.marker()(points.T)
        self.fixed = fixed | twins
        self.sliding &= ~twins
        if pieces:
            self._split_at_fixed()

    def _split_at_fixed(self) -> None:
        """:attr:`loop` and :attr:`edge_loop` by pieces: the sliding vertices joined by
        edges between sliding vertices, with the edges from them to their fixed ends
        (an edge of two fixed vertices is on none, -1)."""
        e, s, n = self.edges, self.sliding, self.points.shape[0]
        inner = s[e[:, 0]] & s[e[:, 1]]
        graph = coo_matrix((np.ones(inner.sum()), (e[inner, 0], e[inner, 1])), shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        self.loop = np.where(s, labels, -1)
        self.edge_loop = np.where(
            s[e[:, 0]], labels[e[:, 0]], np.where(s[e[:, 1]], labels[e[:, 1]], -1)
        )

    @property
    def num_fixed(self) -> int:
        """The number of fixed boundary vertices."""
        return int(self.fixed.sum())

    @property
    def num_sliding(self) -> int:
        """The number of sliding boundary vertices."""
        return int(self.sliding.sum())

    def fixed_input(self, n: int) -> np.ndarray:
        """``(n,)`` bool: the fixed boundary vertices (``fixed``: already in input
        numbering, ``n`` of them), as :meth:`PartCurves.fixed_input`."""
        assert self.fixed.size == n
        return self.fixed

    def marker(self) -> Callable[[np.ndarray], np.ndarray]:
        """``x -> (N,)`` bool: the points ``x`` (``(3, N)``, dof coordinates) at a fixed
        boundary vertex's input position, to a millionth of the shortest boundary edge
        (for a map of a distributed mesh, :class:`qcfem.fenicsx.FunctionBoundary`)."""
        lengths = np.linalg.norm(
            self.points[self.edges[:, 1]] - self.points[self.edges[:, 0]], axis=1
        )
        return position_marker(self.points[self.fixed], float(lengths.min(initial=np.inf)))

    def project(self, image: np.ndarray) -> np.ndarray:
        """``image`` with every sliding vertex at its closest point on its input loop.

        Exact: the candidates are the edges of the loop whose midpoints are within
        the vertex's distance from its input position (on the loop) plus half their
        length (a ball search per class of edge length, since edges of a graded
        boundary differ by orders of magnitude and the nearest midpoints can all be
        on another side).
        """
        out = image.copy()
        v = np.flatnonzero(self.sliding)
        if v.size == 0:
            return out
        q = image[v]
        bound = np.linalg.norm(q - self.points[v], axis=1) * (1 + 1e-12)
        rows, near = [], []
        for tree, ids, half in self._classes:
            lists = tree.query_ball_point(q, bound + half)
            counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
            rows.append(np.repeat(np.arange(v.size), counts))
            near.append(ids[np.fromiter(itertools.chain.from_iterable(lists), np.int64)])
        row, edge = np.concatenate(rows), np.concatenate(near)
        keep = self.edge_loop[edge] == self.loop[v][row]  # stay on the own loop
        row, edge = row[keep], edge[keep]
        a, b = self.points[self.edges[edge, 0]], self.points[self.edges[edge, 1]]
        ab = b - a
        t = ((q[row] - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-300)
        c = a + np.clip(t, 0.0, 1.0)[:, None] * ab
        d = ((c - q[row]) ** 2).sum(axis=1)
        order = np.lexsort((d, row))  # by row, nearest first
        first = order[np.r_[True, row[order][1:] != row[order][:-1]]] if order.size else order
        out[v] = self.points[v]  # no candidate: back to the input (only if at the input)
        out[v[row[first]]] = c[first]
        return out


def position_marker(positions: np.ndarray, edge: float) -> Callable[[np.ndarray], np.ndarray]:
    """``x -> (N,)`` bool: the points ``x`` (``(3, N)``, dof coordinates) at one of
    ``positions`` (``(k, 3)``), to a millionth of ``edge`` (the shortest edge there):
    dof coordinates come through the geometry map (round-off), vertices are an edge
    apart (the boundary condition of a map of a distributed mesh,
    :class:`qcfem.fenicsx.FunctionBoundary`)."""
    tree = cKDTree(positions)
    tol = 1e-6 * edge

    def marked(x: np.ndarray) -> np.ndarray:
        if tree.n == 0:
            return np.zeros(np.asarray(x).shape[1], dtype=bool)
        return np.asarray(tree.query(np.asarray(x).T, k=1)[0] <= tol)

    return marked


def single_cell_vertices(cells: np.ndarray, n: int) -> np.ndarray:
    """``(n,)`` bool: the vertices of exactly one of ``cells`` (the ``pinned`` of
    :class:`BoundaryCurves`)."""
    return np.bincount(np.asarray(cells).ravel(), minlength=n) == 1


def _edge_classes(points: np.ndarray, edges: np.ndarray) -> list[tuple[cKDTree, np.ndarray, float]]:
    """The boundary edges by half-length, in classes a factor 2 apart: a tree of their
    midpoints, their indices and the class's largest half-length."""
    if edges.size == 0:
        return []
    a, b = points[edges[:, 0]], points[edges[:, 1]]
    half = 0.5 * np.linalg.norm(b - a, axis=1)
    smallest = max(float(half.min()), 1e-300)
    label = np.floor(np.log2(np.maximum(half, smallest) / smallest)).astype(np.int64)
    classes = []
    for c in np.unique(label):
        ids = np.flatnonzero(label == c)
        classes.append((cKDTree(0.5 * (a[ids] + b[ids])), ids, float(half[ids].max())))
    return classes


class PartCurves:
    """The :class:`BoundaryCurves` of the whole boundary, on every rank, seen from its
    part of the mesh (collective).

    Every rank gathers the boundary edges (input indices) and the positions of the
    boundary vertices: the boundary's length, not the input's.  The loops are then
    those of one process (the vertices of a loop in the same order, so the same
    corners and fixed vertices).

    Args:
        halo: The rank's part (:class:`qcfem.remeshing.halo.Halo`).
        points: ``(n_local, 3)`` the local vertices' input positions.
        boundary_edges: ``(b_local, 2)`` the local boundary edges (local indices),
            each in its cell's direction; together, the ranks' hold every one.
        pinned: ``(n_local,)`` bool, as :class:`BoundaryCurves`' (right on the owned
            vertices, whose stars are complete).
        pieces: As :class:`BoundaryCurves`'.
        corner_angle: As :class:`BoundaryCurves`'.

    Attributes:
        fixed, sliding: ``(n_local,)`` bool, as :class:`BoundaryCurves`'.
        num_fixed, num_sliding: Their counts over the whole boundary.
        vertices: The boundary vertices' input indices, increasing (every rank).
    """

    def __init__(
        self,
        halo: Halo,
        points: np.ndarray,
        boundary_edges: np.ndarray,
        pinned: np.ndarray | None = None,
        pieces: bool = False,
        corner_angle: float = CORNER_ANGLE,
    ) -> None:
        comm = halo.comm
        pinned = np.zeros(points.shape[0], dtype=bool) if pinned is None else pinned
        mine = halo.vertices[boundary_edges]  # input indices
        edges = np.unique(np.concatenate(comm.allgather(mine)).reshape(-1, 2), axis=0)
        own = np.flatnonzero(halo.owned)
        # by sorting: isin's default table spans the ids' range, the input's length
        on = own[np.isin(halo.vertices[own], edges, kind="sort")]
        triples = comm.allgather((halo.vertices[on], points[on], pinned[on]))
        ids = np.concatenate([i for i, _, _ in triples])
        order = np.argsort(ids)
        self.vertices = ids[order]
        compact = np.concatenate([p for _, p, _ in triples])[order]
        pins = np.concatenate([q for _, _, q in triples])[order]
        self.curves = BoundaryCurves(
            compact,
            np.searchsorted(self.vertices, edges),
            corner_angle=corner_angle,
            pinned=pins,
            pieces=pieces,
        )
        self.halo = halo
        self.num_fixed = int(self.curves.fixed.sum())
        self.num_sliding = int(self.curves.sliding.sum())
        where = np.searchsorted(self.vertices, halo.vertices)
        on_boundary = np.zeros(halo.vertices.size, dtype=bool)
        if self.vertices.size:
            near = np.minimum(where, self.vertices.size - 1)
            on_boundary = self.vertices[near] == halo.vertices
        self._local = np.flatnonzero(on_boundary)  # local boundary vertices
        self._compact = where[on_boundary]
        self.fixed = np.zeros(halo.vertices.size, dtype=bool)
        self.sliding = np.zeros_like(self.fixed)
        self.fixed[self._local] = self.curves.fixed[self._compact]
        self.sliding[self._local] = self.curves.sliding[self._compact]

    def project(self, image: np.ndarray) -> np.ndarray:
        """``image`` with every sliding vertex at its closest point on its input loop
        (:meth:`BoundaryCurves.project`; collective)."""
        trial = self.curves.points.copy()
        trial[self._compact] = image[self._local]
        projected = self.curves.project(trial)
        out = image.copy()
        out[self._local] = projected[self._compact]
        return self.halo.update(out)

    def marker(self) -> Callable[[np.ndarray], np.ndarray]:
        """:meth:`BoundaryCurves.marker` of the whole boundary."""
        return self.curves.marker()

    def fixed_input(self, n: int) -> np.ndarray:
        """``(n,)`` bool: the fixed boundary vertices in input numbering (for the map's
        boundary condition on rank 0)."""
        out = np.zeros(n, dtype=bool)
        out[self.vertices[self.curves.fixed]] = True
        return out
