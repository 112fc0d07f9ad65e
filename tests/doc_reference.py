"""An independent NumPy/SciPy implementation of the LSQC solves, for tests.

Written from ``shared/design/discrete-formulation.md`` only (no UFL, no
dolfinx, no qcfem code), for consistently oriented triangles in input order:

* the reference triangle ``0, 1, w2`` of a cell; for the native structure
  ``w2 = (e1.e2 + i |e1 x e2|) / |e1|^2`` (the cell scaled to a unit first
  edge), ``N`` the unit normal of ``e1 x e2``;
* ``F_x = f1 - f0``, ``F_y = (f2 - f0 - Re(w2) F_x) / Im(w2)`` for a P1 map;
* the doc's components ``s = mu2 N.F_x - (1 + mu1) N.F_y`` and
  ``w = (1 - mu1) F_x - mu2 N x F_x + (1 + mu1) N x F_y - mu2 F_y`` (``2 D``),
  ``QC_T = (s^2 + |w|^2) / 2 * Im(w2) / 2``;
* the QC matrix ``K`` with ``QC = f.K f / 2``, built by evaluating ``(s, w)``
  on the nine unit maps of a cell's nodal values;
* ``B[a, 3 b + j] = int psi_a phi_b N_j``, the P1 mass matrix ``M``
  (``area / 12 (1 + delta_ab)`` per cell, exact) and the area variation
  ``c[3 b + j] = int (grad_S phi_b)_j = (N x (p_{b+2} - p_{b+1}))_j / 2``;
* Dirichlet elimination and ``scipy.sparse.linalg.spsolve`` on the blocked
  systems ``[[K, B^T], [B, -eps M]] [f, rho] = [0, B x]`` and
  ``[[K, c], [c^T, 0]] [f, lambda] = [0, c.x]``.

The keywords ``eps_sign``, ``coupling`` and ``constraint_rhs`` inject errors, to
show that a test using this reference sees the paper's printed ``+eps``, a
scaled coupling block or a constraint on ``f`` instead of ``v``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg


def native_w2(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Third vertex of each cell's own reference triangle (first edge ``0 -> 1``)."""
    p = points[cells]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return (np.einsum("ij,ij->i", e1, e2) + 1j * np.linalg.norm(np.cross(e1, e2), axis=1)) / (
        np.einsum("ij,ij->i", e1, e1)
    )


def unit_normals(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Unit normals of ``(p1 - p0) x (p2 - p0)``."""
    p = points[cells]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def doc_components(
    N: np.ndarray, Fx: np.ndarray, Fy: np.ndarray, mu: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The doc's ``(s, w)`` of ``2 D`` per cell, from ``F_x, F_y`` ``(m, 3)``."""
    m1, m2 = mu.real[:, None], mu.imag[:, None]
    s = m2[:, 0] * np.einsum("ij,ij->i", N, Fx) - (1 + m1[:, 0]) * np.einsum("ij,ij->i", N, Fy)
    w = (1 - m1) * Fx - m2 * np.cross(N, Fx) + (1 + m1) * np.cross(N, Fy) - m2 * Fy
    return s, w


def frame_derivatives(f: np.ndarray, w2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(F_x, F_y)`` of a P1 map with cell values ``f`` ``(m, 3, 3)``."""
    Fx = f[:, 1] - f[:, 0]
    Fy = (f[:, 2] - f[:, 0] - w2.real[:, None] * Fx) / w2.imag[:, None]
    return Fx, Fy


def qc_value(
    points: np.ndarray,
    cells: np.ndarray,
    image: np.ndarray,
    mu: np.ndarray,
    w2: np.ndarray | None = None,
) -> float:
    """``QC_mu`` of the P1 map to ``image`` by the doc's component formula."""
    w2 = native_w2(points, cells) if w2 is None else w2
    s, w = doc_components(unit_normals(points, cells), *frame_derivatives(image[cells], w2), mu)
    return float(np.sum((s**2 + np.sum(w**2, axis=1)) / 2 * w2.imag / 2))


def qc_matrix(
    points: np.ndarray, cells: np.ndarray, mu: np.ndarray, w2: np.ndarray | None = None
) -> scipy.sparse.csr_matrix:
    """``K`` (``3 n x 3 n``, dof ``3 vertex + coordinate``) with ``QC_mu(f) = f.K f / 2``."""
    w2 = native_w2(points, cells) if w2 is None else w2
    N = unit_normals(points, cells)
    m = cells.shape[0]
    G = np.empty((m, 4, 9))  # (s, w) of the unit map of local dof 3 a + j
    for k in range(9):
        f = np.zeros((m, 3, 3))
        f[:, k // 3, k % 3] = 1.0
        s, w = doc_components(N, *frame_derivatives(f, w2), mu)
        G[:, 0, k], G[:, 1:, k] = s, w
    Ke = np.einsum("mki,mkj->mij", G, G) * (w2.imag / 2)[:, None, None]
    dofs = (3 * cells[:, :, None] + np.arange(3)).reshape(m, 9)
    rows, cols = np.repeat(dofs, 9, axis=1), np.tile(dofs, (1, 9))
    n = 3 * points.shape[0]
    return scipy.sparse.coo_matrix((Ke.ravel(), (rows.ravel(), cols.ravel())), (n, n)).tocsr()


def cell_areas(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Areas of triangles."""
    p = points[cells]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def mass_and_coupling(
    points: np.ndarray, cells: np.ndarray
) -> tuple[scipy.sparse.csr_matrix, scipy.sparse.csr_matrix]:
    """The P1 mass matrix ``M`` (``n x n``) and ``B`` (``n x 3 n``)."""
    n, m = points.shape[0], cells.shape[0]
    local = (np.ones((3, 3)) + np.eye(3)) / 12
    Me = cell_areas(points, cells)[:, None, None] * local  # (m, a, b)
    rows, cols = np.repeat(cells, 3, axis=1), np.tile(cells, (1, 3))
    M = scipy.sparse.coo_matrix((Me.ravel(), (rows.ravel(), cols.ravel())), (n, n)).tocsr()
    Be = Me[:, :, :, None] * unit_normals(points, cells)[:, None, None, :]  # (m, a, b, j)
    brow = np.broadcast_to(cells[:, :, None, None], Be.shape)
    bcol = 3 * cells[:, None, :, None] + np.arange(3)
    bcol = np.broadcast_to(bcol, (m, 3, 3, 3))
    B = scipy.sparse.coo_matrix((Be.ravel(), (brow.ravel(), bcol.ravel())), (n, 3 * n)).tocsr()
    return M, B


def area_variation(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``c`` (``3 n``) with ``c.v = int <grad x, grad v> dS`` (surface divergence)."""
    p = points[cells]
    N = unit_normals(points, cells)
    c = np.zeros((points.shape[0], 3))
    for b in range(3):
        np.add.at(c, cells[:, b], 0.5 * np.cross(N, p[:, (b + 2) % 3] - p[:, (b + 1) % 3]))
    return c.ravel()


def constrained_lsqc(
    points: np.ndarray,
    cells: np.ndarray,
    mu: np.ndarray,
    constraint: str,
    fixed: np.ndarray,
    target: np.ndarray,
    *,
    eps: float = 0.0,
    eps_sign: float = -1.0,
    coupling: float = 1.0,
    constraint_rhs: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The constrained LSQC map and its multiplier by one sparse direct solve.

    Args:
        points: ``(n, 3)`` source positions ``x``.
        cells: ``(m, 3)`` consistently oriented triangles.
        mu: ``(m,)`` complex, relative to each cell's first edge.
        constraint: ``"normal"`` or ``"area"``.
        fixed: ``(n,)`` bool, vertices whose three coordinates are prescribed.
        target: ``(n, 3)`` prescribed positions (used where ``fixed``).
        eps: Absolute normal-constraint regularisation.
        eps_sign: ``-1`` for the doc's ``-eps M`` block, ``+1`` for the paper's print.
        coupling: Factor on the coupling block of the first block row only.
        constraint_rhs: ``False`` drops ``B x`` (``c.x``): constrains ``f``, not ``v``.

    Returns:
        ``(n, 3)`` map and the multiplier (``(n,)`` rho or ``(1,)`` lambda).
    """
    n = points.shape[0]
    K = qc_matrix(points, cells, mu)
    x = points.ravel()
    if constraint == "normal":
        M, C = mass_and_coupling(points, cells)
        D = eps_sign * eps * M
    else:
        C = scipy.sparse.csr_matrix(area_variation(points, cells)[None, :])
        D = scipy.sparse.csr_matrix((1, 1))
    fixed_dofs = np.repeat(fixed, 3)
    free, prescribed = np.flatnonzero(~fixed_dofs), np.flatnonzero(fixed_dofs)
    f_fixed = target.ravel()[prescribed]
    A = scipy.sparse.bmat(
        [
            [K[free][:, free], coupling * C[:, free].T],
            [C[:, free], D],
        ],
        format="csc",
    )
    constrained = C @ x if constraint_rhs else np.zeros(C.shape[0])
    rhs = np.concatenate(
        [-(K[free][:, prescribed] @ f_fixed), constrained - C[:, prescribed] @ f_fixed]
    )
    sol = scipy.sparse.linalg.spsolve(A, rhs)
    f = np.empty(3 * n)
    f[free], f[prescribed] = sol[: free.size], f_fixed
    return f.reshape(n, 3), sol[free.size :]
