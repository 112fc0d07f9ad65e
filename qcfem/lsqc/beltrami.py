"""Beltrami coefficients: Algorithm 3 into DG0, and moving mu between frames.

Inside qcfem a Beltrami coefficient is a DG0 2-vector ``(mu1, mu2)`` per
cell, relative to the cell's first edge in the reference structure, in
dolfinx's (consistently oriented) cell frame.  Users see one complex number
per cell in *their* cell order and orientation: for a cell that validation
reoriented (its first edge kept, its normal reversed) the complex number is
conjugated, which keeps the normal-valued quaternion ``mu1 + mu2 N`` the same.
"""

from __future__ import annotations

import dolfinx.fem
import dolfinx.la
import dolfinx.mesh
import numpy as np
import ufl

from qcfem.forms import qc as qcforms
from qcfem.mesh.surface import SurfaceMesh

#: Quadrature degree of the per-cell least-squares coefficient on Q1 cells (the
#: QC forms' degree, :data:`qcfem.lsqc.structure.QUADRATURE_DEGREE`: 2 x 2 Gauss).
QUAD_FIT_DEGREE = 3


class BeltramiEvaluator:
    """The Beltrami coefficient of a map, ``mu = v- conj(v+) / |v+|^2`` (Algorithm 3).

    Triangles: the UFL expression is compiled once; :meth:`compute`
    interpolates it into a DG0 function at the cell midpoints (exact for P1
    maps).  Quadrilaterals: the coefficient varies inside a Q1 cell, and the
    cell's value is the least-squares fit of :func:`qcfem.forms.qc.beltrami_fit_terms`
    (the constant ``mu`` minimising the cell's ``int |v- - mu v+|^2 dS_ref``,
    the ``|v+|^2``-weighted mean of the pointwise coefficient), assembled
    with the QC forms' 2 x 2 Gauss rule.

    Args:
        f: The map (a P1 or Q1 vector function).
        kinv: ``K^{-1}`` of the reference structure
            (:func:`qcfem.lsqc.structure.kinv_expression`).
        W: DG0 space of shape ``(2,)`` for the result.
        orientation: Triangles: evaluate the orientation ``N . (F_x x F_y)``
            (:func:`qcfem.forms.qc.orientation`) with the coefficient, in the
            same pass over the cells, into :attr:`orientation` (for
            :meth:`qcfem.lsqc.folds.FoldCounter.count`; the two evaluations share the
            packing of ``f`` and the geometry, measured 11 + 8.5 ms apart and
            11 ms together at 100k cells).  Ignored on quadrilaterals.

    Attributes:
        mu: The coefficient (DG0), set by :meth:`compute`.
        orientation: ``(num_local_cells, 1)`` orientation of the map computed
            last, or ``None`` (quadrilaterals, or ``orientation=False``).
    """

    def __init__(
        self,
        f: dolfinx.fem.Function,
        kinv: ufl.core.expr.Expr,
        W: dolfinx.fem.FunctionSpace,
        *,
        orientation: bool = False,
    ) -> None:
        mesh = W.mesh
        self.mu = dolfinx.fem.Function(W, name="mu")
        self.orientation: np.ndarray | None = None
        self.quadrilateral = mesh.topology.cell_type == dolfinx.mesh.CellType.quadrilateral
        self._with_orientation = orientation and not self.quadrilateral
        if not self.quadrilateral:
            mu = qcforms.beltrami_coefficient(f, kinv)
            if self._with_orientation:
                mu = ufl.as_vector([mu[0], mu[1], qcforms.orientation(f, kinv)])
                index_map = mesh.topology.index_map(mesh.topology.dim)
                self._cells = np.arange(index_map.size_local + index_map.num_ghosts, dtype=np.int32)
            self.expression = dolfinx.fem.Expression(mu, W.element.interpolation_points)
            return
        S = dolfinx.fem.functionspace(mesh, ("DG", 0, (3,)))
        dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": QUAD_FIT_DEGREE})
        self.fit_form = dolfinx.fem.form(
            qcforms.beltrami_fit_terms(f, kinv, ufl.TestFunction(S), dx)
        )
        self._cells = S.dofmap.list[:, 0]

    def compute(self) -> dolfinx.fem.Function:
        """Evaluate the coefficient of the current ``f`` (ghost cells included)."""
        if self._with_orientation:
            values = self.expression.eval(self.mu.function_space.mesh, self._cells)
            values = values.reshape(self._cells.size, 3)
            set_cell_values(self.mu, values[:, :2])
            self.mu.x.scatter_forward()
            self.orientation = values[:, 2:]
            return self.mu
        if not self.quadrilateral:
            self.mu.interpolate(self.expression)
            self.mu.x.scatter_forward()
            return self.mu
        b = dolfinx.fem.assemble_vector(self.fit_form)
        b.scatter_reverse(dolfinx.la.InsertMode.add)
        b.scatter_forward()
        sums = b.array.reshape(-1, 3)[self._cells]
        with np.errstate(divide="ignore", invalid="ignore"):
            values = sums[:, :2] / sums[:, 2:3]
        set_cell_values(self.mu, values)
        self.mu.x.scatter_forward()
        return self.mu


def cell_values(u: dolfinx.fem.Function) -> np.ndarray:
    """Per-local-cell values ``(num_local_cells, bs)`` of a DG0 function."""
    bs = u.function_space.dofmap.index_map_bs
    return u.x.array.reshape(-1, bs)[u.function_space.dofmap.list[:, 0]]


def set_cell_values(u: dolfinx.fem.Function, values: np.ndarray) -> None:
    """Set a DG0 function from per-local-cell values ``(num_local_cells, bs)``."""
    bs = u.function_space.dofmap.index_map_bs
    dofs = u.function_space.dofmap.list[:, 0]
    u.x.array.reshape(-1, bs)[dofs] = np.asarray(values).reshape(dofs.size, bs)


def as_complex(values: np.ndarray) -> np.ndarray:
    """``(c, 2)`` real pairs to ``(c,)`` complex numbers."""
    return values[:, 0] + 1j * values[:, 1]


def as_pairs(values: np.ndarray) -> np.ndarray:
    """``(c,)`` complex numbers to ``(c, 2)`` real pairs."""
    values = np.asarray(values)
    return np.stack([values.real, values.imag], axis=1).astype(np.float64)


def mu_from_input(surface: SurfaceMesh, mu: np.ndarray | None) -> np.ndarray:
    """Local-cell Beltrami coefficients from a user's input-ordered array.

    Args:
        mu: ``(num_input_cells,)`` complex on rank 0, relative to the edge from
            each cell's first to its second vertex as listed in the input.

    Returns:
        ``(num_local_cells,)`` complex in dolfinx's cell frames.
    """
    local = surface.local_cell_values(mu).astype(np.complex128)
    flip = surface.local_flipped
    local[flip] = np.conj(local[flip])
    return local


def mu_to_input(surface: SurfaceMesh, local: np.ndarray) -> np.ndarray | None:
    """The inverse of :func:`mu_from_input`: gather to rank 0 in input order."""
    local = np.where(surface.local_flipped, np.conj(local), local)
    return surface.gather_cell_values(local)
