"""Reference conformal structures: the target shape of every cell.

A structure gives each triangle target interior angles ``(a0, a1, a2)``; the
cell is compared with the reference triangle ``w0 = 0, w1 = 1,
w2 = (sin a1 / sin a2) exp(i a0)`` (``docs/conventions.md``, "The
conformal structure of a cell").  Only the conformal class matters, so angles
are all a user gives.

Quadrilaterals (paper Section 4.3, Q1) get a *reference quadrilateral*
``z0 = 0, z1 = 1, z2, z3`` in C, listed cyclically.  Four angles do not fix a
quadrilateral up to similarity (one real parameter is left); qcfem takes the
*tangential* one, circumscribed about a circle (:func:`tangential_quadrilateral`),
which exists and is unique for every set of angles in ``(0, pi)`` summing to
``2 pi``, is the square for ``pi/2`` and the rhombus for parallelogram angles.
The native structure of a quadrilateral is not angle-based: it is the cell
itself, projected onto the plane normal to its diagonals' cross product
(:func:`projected_quadrilaterals`).  The map from dolfinx's reference square
to a reference quadrilateral is bilinear, so its Jacobian ``K`` varies inside
the cell (:func:`kinv_expression`).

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

import dolfinx.fem
import numpy as np
import ufl

from qcfem.errors import InputError, format_indices
from qcfem.lsqc.beltrami import set_cell_values
from qcfem.parallel import run_on_root

if TYPE_CHECKING:
    from qcfem.mesh.surface import SurfaceMesh

#: Column permutation applied to per-vertex data of a reoriented cell:
#: (a, b, c) -> (b, a, c) and (a, b, c, d) -> (b, a, d, c), see qcfem.mesh.validate.
FLIP_PERMUTATION = {3: np.array([1, 0, 2]), 4: np.array([1, 0, 3, 2])}

#: Cyclic corners ``(a, b, c, d)`` of a quadrilateral in dolfinx's tensor-product
#: vertex order ``(a, b, d, c)`` (the permutation is its own inverse).
TENSOR_ORDER = np.array([0, 1, 3, 2])

#: Local edges of dolfinx's cells as vertex pairs (basix numbering): a triangle's
#: edge ``i`` is opposite vertex ``i``; a quadrilateral's are in tensor order.
LOCAL_EDGES = {
    3: np.array([[1, 2], [0, 2], [0, 1]]),
    4: np.array([[0, 1], [0, 2], [1, 3], [2, 3]]),
}

#: Quadrature degree of the QC forms: P1 triangles have constant integrands
#: (degree 1 is exact); on a Q1 cell ``F_x, F_y`` vary and the bilinear
#: reference map makes the integrand rational: degree 3 is basix's 2 x 2 Gauss
#: rule, exact on parallelogram cells (a biquadratic integrand).
QUADRATURE_DEGREE = {"triangle": 1, "quadrilateral": 3}

#: The largest target angle of a reference quadrilateral built from valence
#: wishes (:func:`valence_angles`): larger angles are blended towards pi/2.
QUAD_ANGLE_CAP = 0.9 * np.pi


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
        angles: ``(c, 3)`` target interior angles (quadrilaterals: ``(c, 4)``,
            the angles of the reference quadrilateral at its cyclic corners).
        w2: ``(c,)`` complex third vertex of the reference triangle
            (quadrilaterals: the corner of dolfinx's vertex 2).
        kinv: ``(c, 2, 2)`` inverse of ``K = [[1, Re w2], [0, Im w2]]``
            (quadrilaterals: of the bilinear map's Jacobian at the cell centre;
            the forms use :func:`kinv_expression`, which varies in the cell).
        edge_theta: ``(c, k)`` direction of each local edge in the reference
            shape, for dolfinx's local edge numbering (:data:`LOCAL_EDGES`):
            ``(arg(w2 - 1), arg w2, 0)`` for a triangle.
        corners: ``(c, k)`` complex corners of the reference shape in dolfinx's
            vertex order (triangles ``(0, 1, w2)``; quadrilaterals the tensor
            order ``(z0, z1, z3, z2)`` of the cyclic ``z``).
    """

    angles: np.ndarray
    w2: np.ndarray
    kinv: np.ndarray
    edge_theta: np.ndarray
    corners: np.ndarray | None = None

    @property
    def cell_type(self) -> str:
        """``"triangle"`` or ``"quadrilateral"``."""
        return "triangle" if self.angles.shape[1] == 3 else "quadrilateral"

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
        corners = np.stack([np.zeros_like(w2), np.ones_like(w2), w2], axis=1)
        return cls(angles=angles, w2=w2, kinv=kinv, edge_theta=theta, corners=corners)

    @classmethod
    def from_quadrilaterals(cls, cyclic: np.ndarray, name: str = "mesh") -> CellFrames:
        """Build the frames of reference quadrilaterals given by their corners.

        Args:
            cyclic: ``(c, 4)`` complex corners ``(0, 1, z2, z3)`` listed
                cyclically, counterclockwise (normalised here so that the first
                two are 0 and 1).
            name: Name used in messages.

        Raises:
            InputError: When a reference quadrilateral is not strictly convex
                (its bilinear map would not be invertible), naming the local
                cells (:meth:`ReferenceStructure.frames` names the input cells).
        """
        z = (cyclic - cyclic[:, :1]) / (cyclic[:, 1:2] - cyclic[:, :1])
        angles = polygon_angles(z)
        bad = nonconvex(angles)
        if bad.size:
            raise InputError(
                f"{name}: the reference quadrilaterals of local cells {format_indices(bad)} "
                "are not convex (every angle must lie in (0, pi))"
            )
        corners = z[:, TENSOR_ORDER]
        edges = LOCAL_EDGES[4]
        theta = np.angle(corners[:, edges[:, 1]] - corners[:, edges[:, 0]])
        # Jacobian of the bilinear map at the centre (0.5, 0.5): columns dW/dX, dW/dY
        dx = 0.5 * (corners[:, 1] - corners[:, 0] + corners[:, 3] - corners[:, 2])
        dy = 0.5 * (corners[:, 2] - corners[:, 0] + corners[:, 3] - corners[:, 1])
        K = np.stack([np.stack([dx.real, dy.real], 1), np.stack([dx.imag, dy.imag], 1)], 1)
        return cls(
            angles=angles,
            w2=corners[:, 2],
            kinv=np.linalg.inv(K),
            edge_theta=theta,
            corners=corners,
        )


def nonconvex(angles: np.ndarray) -> np.ndarray:
    """Rows of :func:`polygon_angles` that are not a strictly convex quadrilateral
    (an angle outside ``(0, pi)``, or a sum other than ``2 pi``: reflex or crossed)."""
    with np.errstate(invalid="ignore"):
        ok = np.all((angles > 0) & (angles < np.pi), axis=1)
        ok &= np.abs(angles.sum(axis=1) - 2 * np.pi) <= 1e-8
    return np.flatnonzero(~ok)


def polygon_angles(z: np.ndarray) -> np.ndarray:
    """Interior angles of counterclockwise polygons in C, ``(c, k)`` from ``(c, k)`` corners.

    Signed: a reflex corner has an angle above pi, a clockwise polygon negative ones.
    """
    forward = np.roll(z, -1, axis=1) - z
    backward = np.roll(z, 1, axis=1) - z
    return np.mod(np.angle(backward / forward), 2 * np.pi)


def tangential_quadrilateral(angles: np.ndarray) -> np.ndarray:
    """The reference quadrilateral with given angles: the one with an incircle.

    A quadrilateral with prescribed angles is fixed up to similarity only
    after one more real condition; qcfem asks for an inscribed circle.  With
    the unit circle, the tangent length at corner ``k`` is ``cot(a_k / 2)``, side
    ``k`` (from corner ``k`` to ``k + 1``) has length
    ``cot(a_k / 2) + cot(a_{k+1} / 2)`` and direction
    ``sum_{j=1..k} (pi - a_j)``; the polygon closes because the exterior angles
    sum to ``2 pi``.  Well defined (positive sides, strictly convex) exactly when
    every angle lies in ``(0, pi)``.  Angles ``pi/2`` give the square, angles
    ``(a, pi - a, a, pi - a)`` a rhombus.

    Args:
        angles: ``(c, 4)`` angles at the cyclic corners, in ``(0, pi)``,
            summing to ``2 pi``.

    Returns:
        ``(c, 4)`` complex corners ``(0, 1, z2, z3)``, counterclockwise.
    """
    t = 1.0 / np.tan(0.5 * angles)
    sides = t + np.roll(t, -1, axis=1)
    turn = np.concatenate(
        [np.zeros((angles.shape[0], 1)), np.cumsum(np.pi - angles[:, 1:], axis=1)], axis=1
    )
    steps = sides * np.exp(1j * turn)
    z = np.concatenate([np.zeros((angles.shape[0], 1)), np.cumsum(steps[:, :3], axis=1)], axis=1)
    return z / z[:, 1:2]


def projected_quadrilaterals(points: np.ndarray) -> np.ndarray:
    """Quadrilaterals of R^3 laid into C: the native reference quadrilaterals.

    Each cell is projected orthogonally onto the plane normal to
    ``(p2 - p0) x (p3 - p1)`` (its diagonals; the plane of a planar cell) and
    laid into C with ``p0 -> 0`` and ``p1 -> 1``.  A bilinear cell and its
    projection differ only by the cell's warp, so for planar cells this is the
    cell itself and the identity map has ``mu = 0``.

    Args:
        points: ``(c, 4, 3)`` corners listed cyclically.

    Returns:
        ``(c, 4)`` complex corners, counterclockwise about the diagonal normal.
    """
    n = np.cross(points[:, 2] - points[:, 0], points[:, 3] - points[:, 1])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = points - points[:, :1]
    e1 = d[:, 1] - np.einsum("ij,ij->i", d[:, 1], n)[:, None] * n
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    z = np.einsum("ckj,cj->ck", d, e1) + 1j * np.einsum("ckj,cj->ck", d, e2)
    return z / z[:, 1:2]


def kinv_expression(
    surface: SurfaceMesh, frames: CellFrames
) -> tuple[ufl.core.expr.Expr, dolfinx.fem.Function]:
    """The structure's ``K^{-1}`` as a UFL expression for the forms of :mod:`qcfem.forms.qc`.

    Triangles: a DG0 tensor Function (``K`` is constant on a cell).
    Quadrilaterals: the bilinear map ``W`` from dolfinx's reference square onto
    the reference quadrilateral is a discontinuous Q1 2-vector Function with
    the corners as its vertex values; ``K = grad(W) J`` (``= dW/dX``, exact on a
    manifold since ``J^+ J = I``) varies inside the cell, and the expression is
    ``inv(grad(W) J)``.

    Returns:
        The expression and the Function it is built from (keep it alive).
    """
    mesh = surface.mesh
    if frames.cell_type == "triangle":
        kinv = dolfinx.fem.Function(surface.dg0_space((2, 2)), name="kinv")
        set_kinv_values(kinv, frames)
        return kinv, kinv
    space = dolfinx.fem.functionspace(mesh, ("DG", 1, (2,)))
    W = dolfinx.fem.Function(space, name="reference_map")
    set_kinv_values(W, frames)
    K = ufl.grad(W) * ufl.Jacobian(mesh)
    return ufl.inv(K), W


def set_kinv_values(function: dolfinx.fem.Function, frames: CellFrames) -> None:
    """Give the Function of :func:`kinv_expression` the values of ``frames``: ``K^{-1}``
    per triangle, or the corners of each reference quadrilateral."""
    if frames.cell_type == "triangle":
        set_cell_values(function, frames.kinv.reshape(-1, 4))
        return
    dofs = function.function_space.dofmap.list  # (cells, 4) in the cell's vertex order
    assert frames.corners is not None  # the frames of quadrilaterals have their corners
    values = np.stack([frames.corners.real, frames.corners.imag], axis=2)
    function.x.array.reshape(-1, 2)[dofs] = values
    function.x.scatter_forward()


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

    def local_quadrilaterals(self, surface: SurfaceMesh) -> np.ndarray:
        """Reference quadrilaterals of the local cells of a quadrilateral mesh.

        Default: the tangential quadrilateral (:func:`tangential_quadrilateral`)
        of :meth:`local_angles`, which for quadrilaterals are given at the cell's
        cyclic corners in dolfinx's (reoriented) order ``(v0, v1, v3, v2)``.

        Returns:
            ``(num_local_cells, 4)`` complex cyclic corners.
        """
        return tangential_quadrilateral(self.local_angles(surface))

    def frames(self, surface: SurfaceMesh) -> CellFrames:
        """Per-cell frames of this structure on the local cells of ``surface``."""
        if surface.cell_type == "quadrilateral":
            z = self.local_quadrilaterals(surface)
            n = surface.num_owned_cells
            with np.errstate(invalid="ignore", divide="ignore"):
                local_bad = nonconvex(polygon_angles(z[:n] - z[:n, :1]))
            bad = surface.cell_input_index[:n][local_bad]
            bad = np.sort(np.concatenate(surface.comm.allgather(bad)))
            if bad.size:
                raise InputError(
                    f"{surface.name}: the {self.name} reference quadrilaterals of cells "
                    f"{format_indices(bad)} are not convex (every angle must lie in (0, pi); "
                    "a non-convex input cell has no native reference quadrilateral)"
                )
            return CellFrames.from_quadrilaterals(z, name=surface.name)
        return CellFrames.from_angles(self.local_angles(surface))


class NativeStructure(ReferenceStructure):
    """The conformal structure of the source surface: each cell's own angles."""

    name = "native"

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """The interior angles of the local cells (quadrilaterals: of their projections)."""
        if surface.cell_type == "quadrilateral":
            return polygon_angles(self.local_quadrilaterals(surface))
        return triangle_angles(surface.local_cell_points())

    def local_quadrilaterals(self, surface: SurfaceMesh) -> np.ndarray:
        """The local cells themselves, projected (:func:`projected_quadrilaterals`)."""
        return projected_quadrilaterals(surface.local_cell_points()[:, TENSOR_ORDER])


class AngleStructure(ReferenceStructure):
    """Target interior angles given per cell.

    Args:
        angles: ``(num_cells, 3)`` angles in radians, one row per input cell
            and one column per vertex in the cell's listed order; each row sums
            to pi.  Quadrilaterals: ``(num_cells, 4)``, each in ``(0, pi)``,
            summing to ``2 pi``, at the corners as listed (cyclically); the
            reference quadrilateral is the tangential one
            (:func:`tangential_quadrilateral`).  Needed on rank 0 only.
        name: Name used in reports.
    """

    def __init__(self, angles: np.ndarray | None, name: str = "angles") -> None:
        self._angles = None if angles is None else np.asarray(angles, dtype=np.float64)
        self.name = name

    def _checked(self, surface: SurfaceMesh) -> np.ndarray:
        a = self._angles
        k = 3 if surface.cell_type == "triangle" else 4
        if a is None or a.shape != (surface.num_input_cells, k):
            shape = None if a is None else a.shape
            raise InputError(
                f"target angles must have shape ({surface.num_input_cells}, {k}) for "
                f"{surface.name} ({surface.cell_type} cells), got {shape}"
            )
        total = (k - 2) * np.pi
        largest = np.pi if k == 3 else np.pi * (1.0 - 1e-12)
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero(
                ~np.all(np.isfinite(a), axis=1)
                | np.any(a <= 0.0, axis=1)
                | np.any(a >= largest, axis=1)
                | (np.abs(a.sum(axis=1) - total) > 1e-8)
            )
        if bad.size:
            what = "pi" if k == 3 else "2 pi, each below pi"
            raise InputError(
                f"target angles of cells {format_indices(bad)} are not positive angles "
                f"summing to {what}"
            )
        return a

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """The given angles of the local cells, permuted for reoriented cells."""
        angles = run_on_root(surface.comm, self._checked, surface)
        local = surface.local_cell_values(angles)
        flip = surface.local_flipped
        local[flip] = local[flip][:, FLIP_PERMUTATION[local.shape[1]]]
        return local


class EquiangularStructure(ReferenceStructure):
    """Every triangle equilateral (target angles pi/3): the remeshing default."""

    name = "equiangular"

    def local_angles(self, surface: SurfaceMesh) -> np.ndarray:
        """``pi/3`` for every corner of every local cell (``pi/2``: squares for quads)."""
        if surface.cell_type == "quadrilateral":
            return np.full((surface.cell_input_index.size, 4), np.pi / 2)
        return np.full((surface.cell_input_index.size, 3), np.pi / 3)


def valence_angles(
    cells: np.ndarray,
    boundary_vertices: np.ndarray,
    *,
    paper_boundary: bool = False,
    valence: np.ndarray | None = None,
) -> np.ndarray:
    """Target angles of paper Algorithm 5 from vertex valences.

    A vertex with ``m`` cells wants ``2 pi / m`` (interior) or ``pi / m``
    (boundary; the paper's ``2 pi / m`` there asks for twice the available
    angle, kept with ``paper_boundary=True``, CLI ``--structure
    valence-paper``).  In each cell, a strictly largest wish is granted and the
    rest of the angle sum ``Theta`` (``pi`` for triangles, ``2 pi`` for
    quadrilaterals) is shared in proportion to the other wishes; without a
    strict maximum all of ``Theta`` is shared in proportion (the paper's lines
    11-21).

    One departure from the paper's pseudo-code: when the largest wish is ``pi``
    or more (a boundary corner in one cell, or with the paper's boundary rule a
    boundary vertex in one or two cells), granting it would leave ``pi - wish <=
    0`` for the other two angles of a triangle, a degenerate or negative
    reference triangle; such a cell shares ``pi`` in proportion instead.  The
    paper's Algorithm 5 assumes a closed surface, where no vertex has fewer than
    three cells in a valid mesh, so this never happens there.

    Quadrilaterals need every angle in ``(0, pi)`` for their reference
    quadrilateral (:func:`tangential_quadrilateral`) to exist: a largest wish
    of ``pi`` or more is not granted (shared in proportion as above), and a
    cell whose angles still exceed :data:`QUAD_ANGLE_CAP` (a wish of the
    same order as the other three together; e.g. the paper's boundary rule at a
    corner of a square in one cell wishes ``2 pi``) is blended towards the
    square, ``a <- (1 - s) a + s pi/2`` with the smallest ``s`` that brings its
    largest angle down to the cap.  Every angle then lies in ``(0, cap]``, so
    the reference quadrilateral exists for every mesh.

    Args:
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals (cyclic).
        boundary_vertices: ``(n,)`` bool.
        paper_boundary: Use ``2 pi / m`` on the boundary too.

    Returns:
        ``(m, k)`` angles summing to ``Theta`` per cell.
    """
    k = cells.shape[1]
    if valence is None:  # the cells are the whole mesh
        valence = np.bincount(cells.ravel(), minlength=boundary_vertices.size)
    full = np.where(boundary_vertices & (not paper_boundary), np.pi, 2 * np.pi)
    wish = (full / np.maximum(valence, 1))[cells]
    total = (k - 2) * np.pi
    order = np.sort(wish, axis=1)
    leader = (order[:, -1] > order[:, -2]) & (order[:, -1] < np.pi)
    imax = np.argmax(wish, axis=1)
    rows = np.arange(cells.shape[0])
    others = wish.sum(axis=1) - wish[rows, imax]
    scale_rest = (total - wish[rows, imax]) / others
    angles = wish * (total / wish.sum(axis=1))[:, None]
    led = wish * scale_rest[:, None]
    led[rows, imax] = wish[rows, imax]
    angles[leader] = led[leader]
    if k == 4:
        top = angles.max(axis=1)
        over = top > QUAD_ANGLE_CAP
        s = np.zeros_like(top)
        s[over] = (top[over] - QUAD_ANGLE_CAP) / (top[over] - np.pi / 2)
        angles = (1.0 - s[:, None]) * angles + s[:, None] * (np.pi / 2)
    return angles


def distributed_valence(surface: SurfaceMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The local cells (in P1 dof numbering, listed cyclically), and the valence (cells
    at the vertex in the whole mesh) and boundary flag of each local P1 dof
    (collective): each rank counts its owned cells, and the counts are summed at the
    owners and sent to the ghosts."""
    import dolfinx.la

    from qcfem.fenicsx import boundary_edges

    V = surface.p1_space()
    dofs = V.dofmap.list
    count = dolfinx.fem.Function(V)
    np.add.at(count.x.array, dofs[: surface.num_owned_cells].ravel(), 1.0)
    count.x.scatter_reverse(dolfinx.la.InsertMode.add)
    count.x.scatter_forward()
    boundary = np.zeros(count.x.array.size, dtype=bool)
    boundary[dolfinx.fem.locate_dofs_topological(V, 1, boundary_edges(surface.mesh))] = True
    cells = dofs[:, [0, 1, 3, 2]] if dofs.shape[1] == 4 else dofs
    return cells, np.rint(count.x.array).astype(np.int64), boundary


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
        """Algorithm 5 on the whole (consistently oriented) mesh, for the local cells.

        A surface without input on rank 0 counts its valences on the ranks
        (:func:`distributed_valence`): the same angles, nothing gathered.
        """
        if not surface.has_input:
            cells, valence, boundary = distributed_valence(surface)
            return valence_angles(
                cells, boundary, paper_boundary=self.paper_boundary, valence=valence
            )

        def compute() -> np.ndarray:
            source = surface.source
            assert source is not None  # rank 0 holds the input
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

    def local_quadrilaterals(self, surface: SurfaceMesh) -> np.ndarray:
        """Quadrilaterals: the blend of the corners, both normalised to ``(0, 1, ., .)``.

        At ``w = 0`` this is the native structure (the cell itself), at ``w = 1``
        the ideal quadrilateral.  Blending corners keeps the corners at ``z0`` and
        ``z1`` convex (their conditions are linear in ``w``) but not always those
        at ``z2`` and ``z3``; a cell whose blend is not convex takes the tangential
        quadrilateral of the blended angles instead, which exists when the cell
        itself is convex (a blend of angles in ``(0, pi)`` summing to ``2 pi`` is
        such a set).  A cell that is not convex itself (a warped quadrilateral
        whose projection folds) has no native quadrilateral, and takes the ideal
        one at every weight.
        """
        native = NativeStructure().local_quadrilaterals(surface)
        with np.errstate(invalid="ignore", divide="ignore"):
            folded = nonconvex(polygon_angles(native))
        if self.weight == 0.0 and folded.size == 0:
            return native
        ideal = self.ideal.local_quadrilaterals(surface)
        blend = (1.0 - self.weight) * native + self.weight * ideal
        with np.errstate(invalid="ignore", divide="ignore"):
            bad = nonconvex(polygon_angles(blend))
            if bad.size:
                angles = (1.0 - self.weight) * polygon_angles(native[bad])
                angles += self.weight * polygon_angles(ideal[bad])
                blend[bad] = tangential_quadrilateral(angles)
        blend[folded] = ideal[folded]
        return blend
