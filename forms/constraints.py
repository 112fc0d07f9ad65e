"""Weak forms of the normal and area constraints (paper, Sections 4.1, 4.2).

Both constrain the displacement ``v`` of the map ``f = x + v`` from the source
positions ``x`` (``v = 0`` where the boundary is prescribed).

Units: the QC block is scale-free (a conformally invariant energy of P1 hat
functions), while ``int psi <v, N> dS`` and ``int rho psi dS`` scale like
length^2 and ``int <grad x, grad phi> dS`` like length.  :mod:`qcfem.lsqc.problem`
passes ``scale`` factors (powers of the mean cell area) that make every block
of the saddle point matrix dimensionless, so the matrix of a uniformly scaled
mesh is the same matrix and its solution is the scaled solution.
"""

import ufl

Scale = ufl.core.expr.Expr | float


def normal_coupling(
    v: ufl.core.expr.Expr, psi: ufl.core.expr.Expr, dx: ufl.Measure, scale: Scale = 1.0
) -> ufl.Form:
    """``scale * B(v, psi)``, ``B(v, psi) = int psi <v, N> dS``: ``<v, N> = 0`` weakly.

    ``N`` is the cell normal of the source surface (the linearised constraint
    with ``N = N_old`` of Section 4.1).
    """
    domain = ufl.domain.extract_unique_domain(v)
    return scale * psi * ufl.dot(v, ufl.CellNormal(domain)) * dx


def normal_regularisation(
    rho: ufl.core.expr.Expr, psi: ufl.core.expr.Expr, eps: Scale, dx: ufl.Measure
) -> ufl.Form:
    """``-eps int rho psi dS``: the stabilised regularisation of the multiplier.

    The sign makes the saddle point system ``[[K, B^T], [B, -eps M]]`` (see
    ``docs/conventions.md``, "Constraints and eps"; the paper's printed ``+eps``
    gives an indefinite penalty).
    """
    return -eps * rho * psi * dx


def area_variation(
    v: ufl.core.expr.Expr, ell: ufl.core.expr.Expr, dx: ufl.Measure, scale: Scale = 1.0
) -> ufl.Form:
    """``scale * ell int <grad x, grad v> dS``: first variation of area at the source.

    ``grad x`` is the tangential projector of the source surface, so the
    integrand is the surface divergence of ``v`` (paper, Section 4.2).
    """
    domain = ufl.domain.extract_unique_domain(v)
    x = ufl.SpatialCoordinate(domain)
    return scale * ell * ufl.inner(ufl.grad(x), ufl.grad(v)) * dx


def boundary_slip(
    u: ufl.core.expr.Expr,
    phi: ufl.core.expr.Expr,
    nu: ufl.core.expr.Expr,
    ds: ufl.Measure,
    scale: Scale = 1.0,
) -> ufl.Form:
    """``scale * int <u, nu> <phi, nu> ds``: a penalty on motion across the boundary.

    ``nu`` is the surface's outward conormal at the boundary vertices (a P1
    field); with the vertex quadrature rule on ``ds`` the integral is
    ``sum_i w_i <u_i, nu_i> <phi_i, nu_i>`` (``w_i`` half the length of the
    boundary edges at vertex ``i``), so each free boundary vertex is held on the
    tangent line of the boundary through it and nothing else is coupled.
    """
    return scale * ufl.dot(u, nu) * ufl.dot(phi, nu) * ds


def normal_residual(v: ufl.core.expr.Expr, dx: ufl.Measure) -> tuple[ufl.Form, ufl.Form]:
    """``(int <v, N>^2 dS, int |v|^2 dS)``: how far ``v`` leaves the tangent planes."""
    domain = ufl.domain.extract_unique_domain(v)
    return ufl.dot(v, ufl.CellNormal(domain)) ** 2 * dx, ufl.dot(v, v) * dx
