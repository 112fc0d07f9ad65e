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
from qcfem.mesh.surface import SurfaceMesh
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
    if source is not None:
        _check_not_collapsed(source, fixed, target)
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

    def set_target(self, surface: SurfaceMesh, target: np.ndarray | None) -> None:
        """New positions for the same prescribed coordinates (rank 0; checked)."""
        fixed = self.fixed
        checked = run_on_root(surface.comm, _checked_target, surface, fixed, target)
        self._target_given = target
        self.target = checked if surface.comm.rank == 0 else None
