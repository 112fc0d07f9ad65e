"""Crease vertices that slide along their crease in the finishing passes.

The vertices of the input's sharp creases (:mod:`qcfem.geometry.creases`) are
prescribed in the map, so the crease stays where it is; but the cells along it
keep the crease's own spacing, and they are a CAD mesh's worst (on gmsh's
bracket, wedge, cone and capped cylinder every one of the 20 worst cells of the
remesh has crease vertices).  :func:`polish_creases` moves them along the input's
crease polyline, never off it: accept-if-better moves as
:func:`qcfem.remeshing.polish.polish_angles`' (a vertex of a bad star tries steps
towards each of its two crease neighbours, each put back onto its own piece of
crease, :class:`qcfem.remeshing.sliding.BoundaryCurves` with ``pieces``;
the same tests of angles, folds and the input's positions).  The crease's corners
and branch vertices, and those on the boundary, stay fixed.

Nothing here needs dolfinx.  Under MPI each rank passes its part (``halo``) and
the :class:`qcfem.remeshing.sliding.PartCurves` of the creases, which hold every
crease (its length, not the input's).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from qcfem.remeshing.halo import Halo
from qcfem.remeshing.polish import Slides, _Polish, rounds
from qcfem.remeshing.quads import _QuadPolish
from qcfem.remeshing.sliding import BoundaryCurves, PartCurves

__all__ = ["SLIDES", "crease_neighbours", "polish_creases"]


#: The steps a crease vertex tries towards each of its two crease neighbours, as
#: shares of the edge to it: a crease meshed evenly has every vertex at its
#: neighbours' midpoint, and the cells beside it are bettered by moving off it.
SLIDES = (0.3, 0.15, 0.05)


def crease_neighbours(edges: np.ndarray, n: int) -> np.ndarray:
    """``(n, 2)`` each vertex's two neighbours along the crease ``edges`` (vertex
    pairs; itself where it has fewer, the first two where more)."""
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    rows, cols = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    out = np.repeat(np.arange(n)[:, None], 2, axis=1)
    first = np.searchsorted(rows, np.arange(n))
    count = np.bincount(rows, minlength=n)
    has = np.flatnonzero(count >= 1)
    out[has, 0] = cols[first[has]]
    two = np.flatnonzero(count >= 2)
    out[two, 1] = cols[first[two] + 1]
    return out


class _Sliding:
    """The proposals of a polish whose movers slide along curves (mixed into
    :class:`qcfem.remeshing.polish._Polish` or its quadrilateral variant)."""

    out: np.ndarray
    feet: np.ndarray
    curves: BoundaryCurves | PartCurves
    neighbours: np.ndarray

    def _proposals(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each :data:`SLIDES` step of ``idx`` towards each of its two crease
        neighbours, put back onto its piece of crease (collective with a halo):
        ``(2 len(SLIDES), len(idx), 3)`` positions and their (unchanged) input
        triangles."""
        here = self.out[idx]
        trial = self.out.copy()  # the others where they are; only idx's rows are read
        tries = []
        for side in (0, 1):
            towards = self.out[self.neighbours[idx, side]]
            for step in SLIDES:
                trial[idx] = here + step * (towards - here)
                tries.append(self.curves.project(trial)[idx])
        feet = np.tile(self.feet[idx], (len(tries), 1))
        return np.stack(tries).reshape(len(tries), idx.size, 3), feet


class _CreasePolish(_Sliding, _Polish):
    """:class:`qcfem.remeshing.polish._Polish` of crease vertices."""


class _QuadCreasePolish(_Sliding, _QuadPolish):
    """:class:`qcfem.remeshing.quads._QuadPolish` of crease vertices."""


def polish_creases(
    image: np.ndarray,
    source: np.ndarray,
    cells: np.ndarray,
    slides: Slides,
    *,
    tree: cKDTree,
    limit: float | np.ndarray | None = None,
    halo: Halo | None = None,
    max_rounds: int = 100,
) -> tuple[np.ndarray, int]:
    """Raise the smallest angles next to the creases by sliding their vertices along them.

    Args:
        image: ``(n, 3)`` positions on the input surface (a finished result).
        source: ``(n, 3)`` input positions.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals.
        slides: The creases as curves (``pieces``), whose ``sliding`` vertices move,
            with each vertex's two neighbours along them (or the sliding boundary's).
        tree: The input's :func:`qcfem.geometry.projection.centroid_tree` (of its
            triangles).
        limit: The deviation limit (a distance), as
            :func:`qcfem.remeshing.polish.polish_angles`'.
        halo: The arrays are this rank's part (collective).
        max_rounds: Limit on the rounds of independent moves.

    Returns:
        The polished positions and the number of crease vertices moved; every one
        on the input's crease polyline.
    """
    kind = _QuadCreasePolish if cells.shape[1] == 4 else _CreasePolish
    state = kind(image, source, cells, slides.curves.sliding, tree, halo, limit)
    state.curves = slides.curves
    state.neighbours = slides.neighbours
    return rounds(state, max_rounds)
