"""Folded cells of a map: orientation against the source normal, per cell.

A cell of ``f`` is folded when its image is reversed or collapsed against the
source cell's normal, ``N . (F_x x F_y) <= 0`` (:func:`qcfem.forms.qc.orientation`);
for P1 triangles this is the sign of ``n_image . n_source`` that
:func:`qcfem.metrics.folds` computes from positions.
"""

from __future__ import annotations

import dolfinx.fem
import numpy as np
from mpi4py import MPI

from qcfem.forms import qc as qcforms
from qcfem.mesh import SurfaceMesh


class FoldCounter:
    """Counts the folded cells of a map (the expression is compiled once).

    Args:
        surface: The source surface.
        f: The map (a P1 vector function).
        kinv: DG0 ``K^{-1}`` of the reference structure.
    """

    def __init__(
        self, surface: SurfaceMesh, f: dolfinx.fem.Function, kinv: dolfinx.fem.Function
    ) -> None:
        space = surface.dg0_space()
        self.expression = dolfinx.fem.Expression(
            qcforms.orientation(f, kinv), space.element.interpolation_points
        )
        self.values = dolfinx.fem.Function(space, name="orientation")
        self.comm = surface.comm
        self.num_owned = surface.num_owned_cells
        self.cells = space.dofmap.list[: self.num_owned, 0]

    def folded(self) -> np.ndarray:
        """Local indices of the owned cells folded by the current map."""
        self.values.interpolate(self.expression)
        d = self.values.x.array[self.cells]
        return np.flatnonzero(~(d > 0.0))

    def count(self) -> int:
        """Folded cells on all ranks (collective)."""
        return int(self.comm.allreduce(int(self.folded().size), op=MPI.SUM))
