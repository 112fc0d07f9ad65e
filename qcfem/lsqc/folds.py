"""Folded cells of a map: orientation against the source normal, per cell.

A cell of ``f`` is folded when its image is reversed or collapsed against the
source cell's normal, ``N . (F_x x F_y) <= 0`` (:func:`qcfem.forms.qc.orientation`);
for P1 triangles this is the sign of ``n_image . n_source`` that
:func:`qcfem.geometry.metrics.folds` computes from positions.

On a Q1 cell the sign is taken at the four corners: a cell is folded when it
is not positive at every corner.  For a planar cell and a planar image the
Jacobian determinant of a bilinear map is affine in the reference
coordinates (the ``XY`` term cancels), so its minimum over the cell is at a
corner and this is exact; on a surface it is the same test at the points
where the cell's normal is that of its two corner edges.
"""

from __future__ import annotations

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import ufl
from mpi4py import MPI

from qcfem.forms import qc as qcforms
from qcfem.mesh.surface import SurfaceMesh


class FoldCounter:
    """Counts the folded cells of a map (the expression is compiled once).

    Args:
        surface: The source surface.
        f: The map (a P1 or Q1 vector function).
        kinv: ``K^{-1}`` of the reference structure
            (:func:`qcfem.lsqc.structure.kinv_expression`).
    """

    #: Reference-square corners where a Q1 cell's orientation is tested.
    QUAD_POINTS = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])

    def __init__(
        self, surface: SurfaceMesh, f: dolfinx.fem.Function, kinv: ufl.core.expr.Expr
    ) -> None:
        mesh = surface.mesh
        self.comm = surface.comm
        self.num_owned = surface.num_owned_cells
        self.mesh = mesh
        self.owned = np.arange(self.num_owned, dtype=np.int32)
        quad = mesh.topology.cell_type == dolfinx.mesh.CellType.quadrilateral
        if quad:
            points = self.QUAD_POINTS
        else:
            points = surface.dg0_space().element.interpolation_points
        self.expression = dolfinx.fem.Expression(qcforms.orientation(f, kinv), points)

    def folded(self, orientation: np.ndarray | None = None) -> np.ndarray:
        """Local indices of the owned cells folded by the current map.

        Args:
            orientation: The orientation of the map at this counter's points,
                ``(num_local_cells, num_points)``, when it is already evaluated
                (:attr:`qcfem.lsqc.beltrami.BeltramiEvaluator.orientation`); default:
                evaluate it.
        """
        if orientation is None:
            d = self.expression.eval(self.mesh, self.owned).reshape(self.num_owned, -1)
        else:
            d = orientation[: self.num_owned]
        return np.flatnonzero(~np.all(d > 0.0, axis=1))

    def count(self, orientation: np.ndarray | None = None) -> int:
        """Folded cells on all ranks (collective); ``orientation`` as for :meth:`folded`."""
        return int(self.comm.allreduce(int(self.folded(orientation).size), op=MPI.SUM))
