"""The quasiconformal distortion QC_mu and the Beltrami coefficient in UFL.

Conventions are those of the documentation's conventions page (``docs/conventions.md``):

* each cell carries a reference shape (its conformal structure) through the
  DG0 tensor ``kinv``, the inverse of the affine map ``K`` from the dolfinx
  reference cell to the reference shape, whose first edge lies on the x axis;
* ``[F_x | F_y] = grad(f) J K^{-1}`` are the derivatives of ``f`` along the
  orthonormal axes of the reference shape (``J`` the cell Jacobian);
* ``N`` is the cell normal (``ufl.CellNormal``), oriented by the vertex order;
* ``mu`` is a DG0 2-vector ``(mu1, mu2)`` meaning the normal-valued
  quaternion ``mu1 + mu2 N``, measured along the first edge of the cell.

With ``v+ = (F_x - N F_y)/2`` and ``v- = (F_x + N F_y)/2`` the distortion is
``D = v- - mu v+`` (paper, Section 4.3), and
``QC_mu(f) = sum_T 2 |D|^2 area(reference shape of T)``; on a mesh this is
``int 2 |D|^2 det(K) / |J| dx``, which depends on the reference shapes only
through their conformal class.

Departure from the authors' code (not offered as an option): FEMuS assembles
``-g^ij Re(D_i f e D_j f) sqrt(g)`` with the *physical* metric ``g`` of the
source cell, which weights each cell by an extra ``tr(g^-1) sqrt(g)``, i.e.
by ``K_T + 1/K_T`` of the affine map from the reference shape onto the cell
(``K_T`` its dilatation).  For the native structure that map is a similarity,
``K_T + 1/K_T = 2`` on every cell, and the weight only doubles QC: the same
maps.  For any other structure it makes QC depend on the source cells'
shapes and not only on the reference's conformal class, as the paper states
QC does, and it would have to enter the line search and the stopping rule of
the QC Iteration as well; the weight here follows the paper.
"""

import ufl

from . import quaternion as q


def reference_measure_density(kinv: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """Density ``det(K) / |J|`` turning ``dx`` into the reference-shape area.

    ``|J|`` is the pseudo-determinant of the Jacobian of the manifold cell, so
    ``int_T det(K)/|J| dx = det(K) area(reference cell)``.
    """
    domain = ufl.domain.extract_unique_domain(kinv)
    return 1.0 / (ufl.det(kinv) * ufl.JacobianDeterminant(domain))


def frame_derivatives(
    f: ufl.core.expr.Expr, kinv: ufl.core.expr.Expr
) -> tuple[ufl.core.expr.Expr, ufl.core.expr.Expr]:
    """Derivatives ``(F_x, F_y)`` of ``f`` along the reference-shape axes.

    ``grad(f) J`` is the derivative with respect to the dolfinx reference
    coordinates; composing with ``K^{-1}`` gives the derivative along the
    axes of the reference shape (x along the cell's first edge).
    """
    domain = ufl.domain.extract_unique_domain(kinv)
    G = ufl.grad(f) * ufl.Jacobian(domain) * kinv
    return (
        ufl.as_vector([G[i, 0] for i in range(3)]),
        ufl.as_vector([G[i, 1] for i in range(3)]),
    )


def conformal_parts(
    f: ufl.core.expr.Expr, kinv: ufl.core.expr.Expr
) -> tuple[q.Quaternion, q.Quaternion]:
    """Conformal and anticonformal parts ``(v+, v-)`` of ``df`` along x.

    ``v+ = (F_x - N F_y)/2`` and ``v- = (F_x + N F_y)/2`` (quaternion
    products; paper, Section 3.1 and Algorithm 3, line 1).
    """
    domain = ufl.domain.extract_unique_domain(kinv)
    N = ufl.CellNormal(domain)
    Fx, Fy = frame_derivatives(f, kinv)
    NFy = q.mul(q.vector(N), q.vector(Fy))
    v_plus = q.scale(0.5, q.sub(q.vector(Fx), NFy))
    v_minus = q.scale(0.5, q.add(q.vector(Fx), NFy))
    return v_plus, v_minus


def distortion(
    f: ufl.core.expr.Expr, mu: ufl.core.expr.Expr, kinv: ufl.core.expr.Expr
) -> q.Quaternion:
    """Beltrami residual ``D = v- - mu v+`` of ``f`` for the coefficient ``mu``."""
    domain = ufl.domain.extract_unique_domain(kinv)
    N = ufl.CellNormal(domain)
    v_plus, v_minus = conformal_parts(f, kinv)
    return q.sub(v_minus, q.mul(q.normal_valued(mu, N), v_plus))


def qc_distortion(
    f: ufl.core.expr.Expr,
    mu: ufl.core.expr.Expr,
    kinv: ufl.core.expr.Expr,
    dx: ufl.Measure,
) -> ufl.Form:
    """The functional ``QC_mu(f) = int 2 |D|^2 dS_ref`` (paper, Section 4.3)."""
    D = distortion(f, mu, kinv)
    return 2.0 * q.norm2(D) * reference_measure_density(kinv) * dx


def qc_bilinear(
    u: ufl.core.expr.Expr,
    phi: ufl.core.expr.Expr,
    mu: ufl.core.expr.Expr,
    kinv: ufl.core.expr.Expr,
    dx: ufl.Measure,
) -> ufl.Form:
    """Second variation of ``QC_mu``: ``4 int <D(u), D(phi)> dS_ref``.

    ``QC_mu(f) = a(f, f) / 2`` for this symmetric form ``a``; its matrix is the
    Jacobian of Algorithm 1, line 2.
    """
    Du = distortion(u, mu, kinv)
    Dphi = distortion(phi, mu, kinv)
    return 4.0 * q.inner(Du, Dphi) * reference_measure_density(kinv) * dx


def beltrami_coefficient(f: ufl.core.expr.Expr, kinv: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """Beltrami coefficient ``(mu1, mu2)`` of ``f`` (paper, Algorithm 3).

    ``mu = v- conj(v+) / |v+|^2``; ``mu1`` is its scalar part and ``mu2`` the
    component of its vector part along ``N``.  The result is relative to the
    first edge of each cell.
    """
    domain = ufl.domain.extract_unique_domain(kinv)
    N = ufl.CellNormal(domain)
    v_plus, v_minus = conformal_parts(f, kinv)
    m = q.mul(v_minus, q.conj(v_plus))
    r = q.norm2(v_plus)
    return ufl.as_vector([m[0] / r, ufl.dot(m[1], N) / r])


def beltrami_fit_terms(
    f: ufl.core.expr.Expr,
    kinv: ufl.core.expr.Expr,
    w: ufl.core.expr.Expr,
    dx: ufl.Measure,
) -> ufl.Form:
    """Per-cell sums of the least-squares Beltrami coefficient (Q1 cells).

    On a Q1 cell ``F_x, F_y`` vary, and so does the pointwise coefficient of
    Algorithm 3.  The cell's coefficient is the constant ``mu = mu1 + mu2 N``
    minimising ``int_T |v- - mu v+|^2 dS_ref`` (the cell's share of
    ``QC_mu(f)``, so the QC Iteration's Step 2 takes the coefficient the map is
    closest to solving).  Since ``<v+, N v+> = 0`` and ``|N v+| = |v+|`` the
    normal equations decouple:
    ``mu1 = int <v-, v+> / int |v+|^2``, ``mu2 = int <v-, N v+> / int |v+|^2``,
    i.e. the ``|v+|^2``-weighted mean of the pointwise coefficient
    ``v- conj(v+) / |v+|^2``.  On a P1 triangle it is Algorithm 3's value.

    Tested against a DG0 3-vector ``w``, the cell entries are
    ``(int <v-, v+>, int <v-, N v+>, int |v+|^2)`` with the QC weight.
    """
    domain = ufl.domain.extract_unique_domain(kinv)
    N = ufl.CellNormal(domain)
    v_plus, v_minus = conformal_parts(f, kinv)
    Nv = q.mul(q.vector(N), v_plus)
    terms = ufl.as_vector([q.inner(v_minus, v_plus), q.inner(v_minus, Nv), q.norm2(v_plus)])
    return ufl.inner(terms, w) * reference_measure_density(kinv) * dx


def line_search_terms(
    f: ufl.core.expr.Expr,
    mu_k: ufl.core.expr.Expr,
    mu_new: ufl.core.expr.Expr,
    kinv: ufl.core.expr.Expr,
    w: ufl.core.expr.Expr,
    dx: ufl.Measure,
) -> ufl.Form:
    """``QC_{mu_k}(f)`` and the line-search sums (paper, Section 5.4) in one form.

    With ``mu(t) = mu_k + t (mu_new - mu_k)`` and ``f`` fixed,
    ``QC_mu(t)(f) = 2 int |R - t P|^2`` for ``R = v- - mu_k v+`` and
    ``P = (mu_new - mu_k) v+``: quadratic in ``t`` with minimiser
    ``t0 = <P, R> / |P|^2``.  Tested against a DG0 4-vector ``w``, the cell
    entries are ``(2 |R|^2, <P, R>, |P|^2, 2 |v+|^2)`` integrated with the QC
    weight; summed over the cells they give ``QC_{mu_k}(f)``, the numerator and
    denominator of ``t0``, and the conformal energy ``E = 2 int |v+|^2`` that
    makes ``QC / E`` and ``|P|^2 / E`` scale-free, from a single pass over the
    mesh.
    """
    domain = ufl.domain.extract_unique_domain(kinv)
    N = ufl.CellNormal(domain)
    v_plus, _ = conformal_parts(f, kinv)
    R = distortion(f, mu_k, kinv)
    P = q.mul(q.normal_valued(mu_new - mu_k, N), v_plus)
    terms = ufl.as_vector([2.0 * q.norm2(R), q.inner(P, R), q.norm2(P), 2.0 * q.norm2(v_plus)])
    return ufl.inner(terms, w) * reference_measure_density(kinv) * dx


def orientation(f: ufl.core.expr.Expr, kinv: ufl.core.expr.Expr) -> ufl.core.expr.Expr:
    """``N . (F_x x F_y)``: positive where ``f`` keeps the cell's orientation.

    It equals ``|v+|^2 - |v-|^2`` (quaternion norms), so a cell is folded
    (reversed or collapsed against the source normal ``N``) exactly when
    ``|v-| >= |v+|``.  The Beltrami coefficient of Algorithm 3 is the part of
    ``v- conj(v+) / |v+|^2`` in ``span{1, N}``, whose norm is at most
    ``|v-| / |v+|``: when the image leaves the source's tangent plane (e.g.
    under the normal constraint) a folded cell can have ``|mu| < 1``, so folds
    are detected from this sign, not from ``|mu|``.
    """
    domain = ufl.domain.extract_unique_domain(kinv)
    N = ufl.CellNormal(domain)
    Fx, Fy = frame_derivatives(f, kinv)
    return ufl.dot(N, ufl.cross(Fx, Fy))
