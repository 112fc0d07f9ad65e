"""Boundary data of an LSQC problem: which coordinates are prescribed, and to what.

:class:`qcfem.lsqc.problem.LSQCProblem` takes a :class:`BoundaryData` strategy
and asks it three things, in this order (all collective):

1. :meth:`BoundaryData.prepare`: check the data against the surface and count
   the prescribed coordinates;
2. :meth:`BoundaryData.pin`, only when nothing is prescribed but a
   constraint fixes the shape up to a translation: prescribe one vertex
   (paper, Remark 4.2);
3. :meth:`BoundaryData.local`: the prescribed coordinates and their values
   for the local dofs of the map's P1 space, from which the problem makes
   its Dirichlet conditions.

:class:`PrescribedBoundary` takes numpy arrays on rank 0 in the input's vertex
order (the numpy API, the default); :mod:`qcfem.fenicsx` has its own strategy
for distributed dolfinx data.  A strategy is bound to one problem at a time:
:meth:`BoundaryData.prepare` starts afresh.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import dolfinx.fem
import numpy as np

from qcfem.errors import InputError, format_indices
from qcfem.geometry.metrics import corner_normals
from qcfem.mesh.surface import SurfaceMesh
from qcfem.mesh.validate import ValidSurface
from qcfem.parallel import run_on_root

__all__ = ["BoundaryData", "PrescribedBoundary"]


class BoundaryData(ABC):
    """A strategy giving the prescribed coordinates of the map ``f`` (Dirichlet data)."""

    @abstractmethod
    def prepare(self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace) -> int:
        """Check the data for ``surface``; the number of prescribed coordinates.

        Args:
            surface: The source surface.
            V: The map's P1 vector space on it.

        Returns:
            The number of prescribed coordinates of the whole surface (every rank).

        Raises:
            InputError: On every rank, when the data do not fit the surface.
        """

    @abstractmethod
    def pin(self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace) -> None:
        """Prescribe all three coordinates of one vertex to its source position (Remark 4.2)."""

    @abstractmethod
    def local(
        self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(num_local_dofs, 3)`` prescribed coordinates (bool) and their values.

        One row per local (block) dof of ``V``, ghosts included; the values
        are the source positions where nothing is prescribed.
        """

    def set_target(self, surface: SurfaceMesh, target: np.ndarray | None) -> None:
        """New values for the same prescribed coordinates (rank 0, input order).

        Raises:
            InputError: When the strategy does not take rank-0 positions.
        """
        raise InputError(f"{type(self).__name__} does not take new target positions")

    def check_unfolded(self, surface: SurfaceMesh) -> None:
        """InputError (collective) when every map with these boundary values folds,
        as far as the strategy can tell (:meth:`PrescribedBoundary.check_unfolded`);
        by default it cannot."""
        return None


def _checked_fixed(surface: SurfaceMesh, fixed: np.ndarray | None) -> np.ndarray:
    """``fixed`` as ``(n, 3)`` bool (default: every coordinate of the boundary vertices)."""
    n = surface.num_input_vertices
    if fixed is None:
        assert surface.boundary_vertices is not None  # rank 0 of a surface from input
        fixed = np.repeat(surface.boundary_vertices[:, None], 3, axis=1)
    fixed = np.asarray(fixed)
    if fixed.shape == (n,):
        fixed = np.repeat(fixed[:, None], 3, axis=1)
    if fixed.shape != (n, 3) or fixed.dtype != bool:
        raise InputError(
            f"fixed must be a boolean array of shape ({n}, 3) (or ({n},)) for "
            f"{surface.name}, got {fixed.dtype} {fixed.shape}"
        )
    return fixed


def _checked_target(
    surface: SurfaceMesh, fixed: np.ndarray, target: np.ndarray | None
) -> np.ndarray:
    """``target`` as ``(n, 3)`` float (default the source), finite where prescribed."""
    n = surface.num_input_vertices
    source = surface.source.points if surface.source is not None else None
    target = np.asarray(source if target is None else target, dtype=np.float64)
    if target.shape != (n, 3):
        raise InputError(
            f"target positions must have shape ({n}, 3) for {surface.name}, got {target.shape}"
        )
    bad = np.flatnonzero(np.any(fixed & ~np.isfinite(target), axis=1))
    if bad.size:
        raise InputError(
            f"target positions of prescribed vertices {format_indices(bad)} are not finite"
        )
    if surface.source is not None:
        _check_not_collapsed(surface.source.points, fixed, target)
    return target


def _check_not_collapsed(source: np.ndarray, fixed: np.ndarray, target: np.ndarray) -> None:
    """InputError when the fully prescribed vertices' targets collapse their source
    positions: all onto one point, or from a plane onto one line (the map would then
    collapse every cell, and its Beltrami coefficient be undefined)."""
    rows = np.flatnonzero(fixed.all(axis=1))
    if rows.size < 2:
        return
    spans = []
    for points in (source[rows], target[rows]):
        spans.append(np.linalg.svd(points - points.mean(axis=0), compute_uv=False))
    (s, t), scale = spans, max(spans[0][0], spans[1][0])
    if scale == 0.0:
        return
    tiny = 1e-12 * scale
    if t[0] <= tiny < s[0]:
        where = ", ".join(f"{x:.6g}" for x in target[rows[0]])
        raise InputError(
            f"the target positions of the {rows.size} prescribed vertices all coincide (at "
            f"({where})): the map would collapse the surface to a point"
        )
    if t[1] <= tiny < s[1]:
        raise InputError(
            f"the target positions of the {rows.size} prescribed vertices lie on one line, "
            "their source positions do not: the map would collapse the surface onto it"
        )


#: A source whose points lie within this share of its size from a plane is planar
#: (:func:`_check_turning`).
PLANAR = 1e-9


def boundary_loops(boundary_edges: np.ndarray) -> list[np.ndarray] | None:
    """The boundary loops, each as its vertices in the order of ``boundary_edges``
    (:attr:`qcfem.mesh.validate.ValidSurface.boundary_edges`: as their reoriented cells
    traverse them, the surface on the left); ``None`` when a boundary vertex has more
    than one boundary edge out of it (the loops are not determined)."""
    edges = np.asarray(boundary_edges, dtype=np.int64).reshape(-1, 2)
    if np.unique(edges[:, 0]).size != edges.shape[0]:
        return None
    after = dict(zip(edges[:, 0].tolist(), edges[:, 1].tolist(), strict=True))
    loops, seen = [], set()
    for first in edges[:, 0].tolist():
        if first in seen:
            continue
        loop, v = [], first
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = after.get(v, first)
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def turning_number(loop: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> float:
    """How many times the closed polygon ``loop`` ``(p, 3)`` turns in the plane of the
    orthonormal ``e1``, ``e2`` (projected onto it): +1 for a simple counter-clockwise
    one, -1 clockwise, 0 for a figure eight.  Edges of no projected length are left out."""
    edges = np.roll(loop, -1, axis=0) - loop
    uv = np.stack([edges @ e1, edges @ e2], axis=1)
    uv = uv[np.linalg.norm(uv, axis=1) > 1e-12 * np.abs(uv).max(initial=0.0)]
    if uv.shape[0] < 3:
        return 0.0
    angle = np.arctan2(uv[:, 1], uv[:, 0])
    turn = np.angle(np.exp(1j * (np.roll(angle, -1) - angle)))
    return float(turn.sum() / (2.0 * np.pi))


def signed_area(loop: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> float:
    """The signed area the closed polygon ``loop`` ``(p, 3)`` encloses in the plane of the
    orthonormal ``e1``, ``e2`` (projected onto it; positive counter-clockwise)."""
    u, v = (loop - loop[0]) @ e1, (loop - loop[0]) @ e2
    return float(0.5 * np.sum(u * np.roll(v, -1) - np.roll(u, -1) * v))


def _check_turning(source: ValidSurface, fixed: np.ndarray, target: np.ndarray) -> None:
    """InputError when a planar source's fully prescribed boundary is mirrored or goes
    round the wrong number of times: every map with it folds.

    A fold-free map of a planar source is, seen along the source's normal, an
    orientation-preserving immersion into the plane.  So the area its boundary
    loops enclose (the sum of its cells' signed areas) is positive, and
    (Gauss-Bonnet) their turning numbers add up to the source's own (its Euler
    characteristic): 1 for a disk.  A mirrored disk's target gives -1, a figure
    eight 0.  Checked when every boundary vertex is prescribed in all three
    coordinates.
    """
    points = source.points[source.used]
    centred = points - points.mean(axis=0)
    _, sigma, vt = np.linalg.svd(centred, full_matrices=False)
    if sigma.size < 3 or sigma[0] == 0.0 or sigma[2] > PLANAR * sigma[0]:
        return
    loops = boundary_loops(source.boundary_edges)
    if not loops or not all(fixed[loop].all() for loop in loops):
        return
    normal = vt[2]
    facing = corner_normals(np.take(source.points, source.cells[:, :3], axis=0)) @ normal
    if facing.sum() < 0:
        normal = -normal
    e1 = vt[0]
    e2 = np.cross(normal, e1)
    firsts = format_indices(np.array([loop[0] for loop in loops]))
    which = (
        f"the loop from vertex {firsts}, {loops[0].size} vertices"
        if len(loops) == 1
        else f"{len(loops)} loops, from vertices {firsts}"
    )
    turns = [round(turning_number(target[loop], e1, e2)) for loop in loops]
    own = [round(turning_number(source.points[loop], e1, e2)) for loop in loops]
    if sum(turns) != sum(own):
        if len(loops) == 1 and turns[0] == -own[0]:
            what = "mirrored (reverse it, or the order of its vertices)"
        elif turns == [0]:
            what = "crossing itself (a figure eight?)"
        else:
            what = "not the source's"
        raise InputError(
            f"the target boundary ({which}) turns {sum(turns):+d} times around the planar "
            f"source's normal, the source's boundary {sum(own):+d}: it is {what}, and every "
            "map onto it folds"
        )
    area = sum(signed_area(target[loop], e1, e2) for loop in loops)
    if area <= 0.0:
        own_area = sum(signed_area(source.points[loop], e1, e2) for loop in loops)
        what = (
            "mirrored (reverse it, or the order of its vertices)"
            if area < -1e-9 * own_area
            else "doubling back on itself"
        )
        raise InputError(
            f"the target boundary ({which}) encloses an area of {area:.3g} seen along the "
            f"planar source's normal, the source's {own_area:.3g}: it is {what}, and every "
            "map onto it folds"
        )


class PrescribedBoundary(BoundaryData):
    """Prescribed coordinates and positions as numpy arrays on rank 0, in input order.

    Args:
        fixed: ``(n, 3)`` bool, prescribed coordinates per input vertex;
            ``(n,)`` prescribes all three coordinates of the marked vertices;
            default every coordinate of every boundary vertex.
        target: ``(n, 3)`` positions giving the prescribed values; default the
            source positions.

    Attributes:
        fixed: The checked ``(n, 3)`` bool array, after :meth:`prepare` (rank 0;
            ``None`` elsewhere), with the pinned vertex if one was pinned.
        target: The checked ``(n, 3)`` positions, after :meth:`prepare` (rank 0).
    """

    def __init__(self, fixed: np.ndarray | None = None, target: np.ndarray | None = None) -> None:
        self._fixed_given, self._target_given = fixed, target
        self.fixed: np.ndarray | None = None
        self.target: np.ndarray | None = None

    def prepare(self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace) -> int:
        """Check ``fixed`` and ``target`` on rank 0; the number of prescribed coordinates."""

        def check() -> tuple[np.ndarray, np.ndarray]:
            fixed = _checked_fixed(surface, self._fixed_given)
            return fixed, _checked_target(surface, fixed, self._target_given)

        checked = run_on_root(surface.comm, check)
        self.fixed, self.target = checked if surface.comm.rank == 0 else (None, None)
        count = int(self.fixed.sum()) if self.fixed is not None else None
        return int(surface.comm.bcast(count, root=0))

    def pin(self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace) -> None:
        """Prescribe the first vertex referenced by a cell."""
        if surface.comm.rank == 0:
            assert surface.source is not None and self.fixed is not None  # rank 0, prepared
            first = int(np.flatnonzero(surface.source.used)[0])
            self.fixed = self.fixed.copy()
            self.fixed[first] = True

    def local(
        self, surface: SurfaceMesh, V: dolfinx.fem.FunctionSpace
    ) -> tuple[np.ndarray, np.ndarray]:
        """The rank-0 arrays sent to the local dofs of ``V``."""
        values = None
        if surface.comm.rank == 0:
            # rank 0, prepared
            assert surface.source is not None and self.fixed is not None
            assert self.target is not None
            values = np.where(self.fixed, self.target, surface.source.points)
        local_fixed = surface.local_vertex_values(V, self.fixed)
        return local_fixed, surface.local_vertex_values(V, values)

    def check_unfolded(self, surface: SurfaceMesh) -> None:
        """InputError (collective, after :meth:`prepare`) when the source is planar, its
        whole boundary is prescribed and every map onto the target boundary folds: a
        mirrored target, or one crossing itself (:func:`_check_turning`).  The QC
        Iteration checks it; an LSQC map of such a boundary is computed, folded."""
        source = surface.source  # rank 0, with the prepared arrays

        def check() -> None:
            assert source is not None and self.fixed is not None and self.target is not None
            _check_turning(source, self.fixed, self.target)

        run_on_root(surface.comm, check)

    def set_target(self, surface: SurfaceMesh, target: np.ndarray | None) -> None:
        """New positions for the same prescribed coordinates (rank 0; checked)."""
        fixed = self.fixed
        checked = run_on_root(surface.comm, _checked_target, surface, fixed, target)
        self._target_given = target
        self.target = checked if surface.comm.rank == 0 else None
