"""Reference conformal structures: the target shape of every cell.

A structure gives each cell target interior angles ``(a0, a1, a2)``; the cell
is compared with the reference triangle ``w0 = 0, w1 = 1,
w2 = (sin a1 / sin a2) exp(i a0)`` (``docs/conventions.md``, "The
conformal structure of a cell").  Only the conformal class matters, so angles
are all a user gives.

* :class:`NativeStructure`: the cell's own angles (the conformal class of the
  source surface);
* :class:`AngleStructure`: per-cell target angles given as an array;
* :class:`EquiangularStructure`: equilateral triangles;
* :class:`ValenceStructure`: angles from vertex valences (paper Algorithm 5).
  Boundary vertices wish ``pi / m`` by default; ``paper_boundary=True``
  (``qcfem map --structure valence-paper``) keeps the paper's ``2 pi / m``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from qcfem.errors import InputError, format_indices
from qcfem.mesh import run_on_root

if TYPE_CHECKING:
    from qcfem.mesh import SurfaceMesh

#: Column permutation applied to per-vertex data of a reoriented cell:
#: (a, b, c) -> (b, a, c) and (a, b, c, d) -> (b, a, d, c), see qcfem.validate.
FLIP_PERMUTATION = {3: np.array([1, 0, 2]), 4: np.array([1, 0, 3, 2])}


def triangle_angles(points: np.ndarray) -> np.ndarray:
    """Interior angles of triangles.

    Args:
        points: ``(m, 3, 3)`` vertex positions of ``m`` triangles.

    Returns:
        ``(m, 3)`` angles at the three vertices, in radians.
    """
    angles = np.empty(points.shape[:2])
    for i in range(3):
        a = points[:, (i + 1) % 3] - points[:, i]
        b = points[:, (i + 2) % 3] - points[:, i]
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        angles[:, i] = np.arctan2(cross, np.einsum("ij,ij->i", a, b))
    return angles


@dataclass(frozen=True)
class CellFrames:
    """Per-cell data of a structure on the local cells of a mesh.

    Attributes:
        angles: ``(c, 3)`` target interior angles.
        w2: ``(c,)`` complex third vertex of the reference triangle.
        kinv: ``(c, 2, 2)`` inverse of ``K = [[1, Re w2], [0, Im w2]]``.
        edge_theta: ``(c, 3)`` direction of each local edge in the reference
            triangle, for dolfinx's local edge numbering (edge ``i`` is opposite
            vertex ``i``): ``(arg(w2 - 1), arg w2, 0)``.
    """

    angles: np.ndarray
    w2: np.ndarray
    kinv: np.ndarray
    edge_theta: np.ndarray

    @classmethod
    def from_angles(cls, angles: np.ndarray) -> CellFrames:
        """Build the frames of triangles with the given target angles."""
        a0, a1, a2 = angles.T
        w2 = np.sin(a1) / np.sin(a2) * np.exp(1j * a0)
        kinv = np.zeros((angles.shape[0], 2, 2))
        kinv[:, 0, 0] = 1.0
        kinv[:, 0, 1] = -w2.real / w2.imag
        kinv[:, 1, 1] = 1.0 / w2.imag
        theta = np.stack([np.angle(w2 - 1.0), np.angle(w2), np.zeros_like(a0)], axis=1)
        return cls(angles=angles, w2=w2, kinv=kinv, edge_theta=theta)


class ReferenceStructure(ABC):
    """A reference conformal structure: target interior angles of every cell."""

    #: Short name used in reports.
    name: str = "structure"

    @abstractmethod
    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """Target angles of the local cells of ``surface``.

        Returns:
            ``(num_local_cells, 3)`` angles in dolfinx's (reoriented) vertex
            order of each cell.
        """

    def frames(self, surface: SurfaceMesh) -> CellFrames:
        """Per-cell frames of this structure on the local cells of ``surface``."""
        if surface.cell_type != "triangle":
            raise InputError(
                f"{surface.name}: reference structures for {surface.cell_type} cells are "
                "not implemented yet; qcfem solves on triangle meshes"
            )
        return CellFrames.from_angles(self.local_angles(surface))


class NativeStructure(ReferenceStructure):
    """The conformal structure of the source surface: each cell's own angles."""

    name = "native"

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """The interior angles of the local cells."""
        return triangle_angles(surface.local_cell_points())


class AngleStructure(ReferenceStructure):
    """Target interior angles given per cell.

    Args:
        angles: ``(num_cells, 3)`` angles in radians, one row per input cell
            and one column per vertex in the cell's listed order; each row sums
            to pi.  Needed on rank 0 only.
        name: Name used in reports.
    """

    def __init__(self, angles: np.ndarray | None, name: str = "angles") -> None:
        self._angles = None if angles is None else np.asarray(angles, dtype=np.float64)
        self.name = name

    def _checked(self, surface: SurfaceMesh) -> np.ndarray:
        a = self._angles
        if a is None or a.shape != (surface.num_input_cells, 3):
            shape = None if a is None else a.shape
            raise InputError(
                f"target angles must have shape ({surface.num_input_cells}, 3) for "
                f"{surface.name}, got {shape}"
            )
        bad = np.flatnonzero(
            ~np.all(np.isfinite(a), axis=1)
            | np.any(a <= 0.0, axis=1)
            | (np.abs(a.sum(axis=1) - np.pi) > 1e-8)
        )
        if bad.size:
            raise InputError(
                f"target angles of cells {format_indices(bad)} are not positive angles "
                "summing to pi"
            )
        return a

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """The given angles of the local cells, permuted for reoriented cells."""
        angles = run_on_root(surface.comm, self._checked, surface)
        local = surface.local_cell_values(angles)
        flip = surface.local_flipped
        local[flip] = local[flip][:, FLIP_PERMUTATION[3]]
        return local


class EquiangularStructure(ReferenceStructure):
    """Every triangle equilateral (target angles pi/3): the remeshing default."""

    name = "equiangular"

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """``pi/3`` for every corner of every local cell."""
        return np.full((surface.cell_input_index.size, 3), np.pi / 3)


def valence_angles(
    cells: np.ndarray, boundary_vertices: np.ndarray, *, paper_boundary: bool = False
) -> np.ndarray:
    """Target angles of paper Algorithm 5 from vertex valences.

    A vertex with ``m`` cells wants ``2 pi / m`` (interior) or ``pi / m``
    (boundary; the paper's ``2 pi / m`` there asks for twice the available
    angle, kept with ``paper_boundary=True``, CLI ``--structure
    valence-paper``).  In each cell, a strictly largest wish is granted and the
    rest of ``pi`` is shared in proportion to the other wishes; without a strict
    maximum all of ``pi`` is shared in proportion (the paper's lines 11-21).

    One departure from the paper's pseudo-code: when the largest wish is ``pi``
    or more (a boundary corner in one cell, or with the paper's boundary rule a
    boundary vertex in one or two cells), granting it would leave ``pi - wish <=
    0`` for the other two angles, a degenerate or negative reference triangle;
    such a cell shares ``pi`` in proportion instead.  The paper's Algorithm 5
    assumes a closed surface, where no vertex has fewer than three cells in a
    valid mesh, so this never happens there.

    Args:
        cells: ``(m, 3)`` triangles.
        boundary_vertices: ``(n,)`` bool.
        paper_boundary: Use ``2 pi / m`` on the boundary too.

    Returns:
        ``(m, 3)`` angles summing to ``pi`` per cell.
    """
    valence = np.bincount(cells.ravel(), minlength=boundary_vertices.size)
    full = np.where(boundary_vertices & (not paper_boundary), np.pi, 2 * np.pi)
    wish = (full / np.maximum(valence, 1))[cells]
    total = np.pi
    order = np.sort(wish, axis=1)
    leader = (order[:, 2] > order[:, 1]) & (order[:, 2] < total)
    imax = np.argmax(wish, axis=1)
    rows = np.arange(cells.shape[0])
    others = wish.sum(axis=1) - wish[rows, imax]
    scale_rest = (total - wish[rows, imax]) / others
    angles = wish * (total / wish.sum(axis=1))[:, None]
    led = wish * scale_rest[:, None]
    led[rows, imax] = wish[rows, imax]
    angles[leader] = led[leader]
    return angles


class ValenceStructure(ReferenceStructure):
    """Target angles from vertex valences (paper Algorithm 5).

    Args:
        paper_boundary: Use the paper's ``2 pi / m`` on boundary vertices
            instead of ``pi / m`` (see :func:`valence_angles`).
    """

    name = "valence"

    def __init__(self, paper_boundary: bool = False) -> None:
        self.paper_boundary = paper_boundary
        if paper_boundary:
            self.name = "valence-paper"

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """Algorithm 5 on the whole (consistently oriented) mesh, for the local cells."""

        def compute() -> np.ndarray:
            if surface.cell_type != "triangle":
                raise InputError("the valence structure is implemented for triangles")
            source = surface.source
            return valence_angles(
                source.cells, source.boundary_vertices, paper_boundary=self.paper_boundary
            )

        return surface.local_cell_values(run_on_root(surface.comm, compute))


class BlendedStructure(ReferenceStructure):
    """Per cell ``(1 - w)`` times the source's own angles plus ``w`` times an ideal's.

    A path from the native structure (``w = 0``: the input is its own
    least-squares QC map) to an ideal one (``w = 1``); every blend is a
    structure (positive angles summing to pi).  ``qcfem remesh --structure
    auto`` walks it down from ``w = 1`` until the result does not worsen the
    input's smallest angle.

    Args:
        ideal: The ideal structure (e.g. :class:`ValenceStructure`).
        weight: ``w`` in ``[0, 1]``.
    """

    def __init__(self, ideal: ReferenceStructure, weight: float) -> None:
        if not 0.0 <= weight <= 1.0:
            raise InputError(f"the blend weight must be in [0, 1], got {weight}")
        self.ideal = ideal
        self.weight = float(weight)
        self.name = f"{ideal.name}*{self.weight:g}+native*{1 - self.weight:g}"

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """The blend of the native and ideal angles of the local cells."""
        native = NativeStructure().local_angles(surface)
        if self.weight == 0.0:
            return native
        return (1.0 - self.weight) * native + self.weight * self.ideal.local_angles(surface)
