"""Quaternion algebra on UFL expressions.

A quaternion is a pair ``(s, v)`` of a scalar UFL expression ``s`` and a
3-vector UFL expression ``v``; a vector of R^3 is ``(0, v)``.  The product is
``(a, u)(b, w) = (ab - u.w, a w + b u + u x w)``
(``docs/conventions.md``, "Quaternions and the formulas in UFL").  No
quaternion type is needed: everything is ordinary UFL algebra.
"""

import ufl

Quaternion = tuple[ufl.core.expr.Expr, ufl.core.expr.Expr]


def vector(v: ufl.core.expr.Expr) -> Quaternion:
    """The pure-imaginary quaternion ``(0, v)`` of a vector ``v`` of R^3."""
    return (ufl.as_ufl(0.0), v)


def scalar(s: ufl.core.expr.Expr | float) -> Quaternion:
    """The real quaternion ``(s, 0)``."""
    return (ufl.as_ufl(s), ufl.as_vector((0.0, 0.0, 0.0)))


def mul(p: Quaternion, q: Quaternion) -> Quaternion:
    """Quaternion product ``p q``."""
    a, u = p
    b, w = q
    return (a * b - ufl.dot(u, w), a * w + b * u + ufl.cross(u, w))


def add(p: Quaternion, q: Quaternion) -> Quaternion:
    """Sum ``p + q``."""
    return (p[0] + q[0], p[1] + q[1])


def sub(p: Quaternion, q: Quaternion) -> Quaternion:
    """Difference ``p - q``."""
    return (p[0] - q[0], p[1] - q[1])


def scale(c: ufl.core.expr.Expr | float, q: Quaternion) -> Quaternion:
    """Real multiple ``c q``."""
    return (c * q[0], c * q[1])


def conj(q: Quaternion) -> Quaternion:
    """Conjugate ``(s, -v)``."""
    return (q[0], -q[1])


def inner(p: Quaternion, q: Quaternion) -> ufl.core.expr.Expr:
    """Euclidean inner product of R^4, ``Re(p conj(q))``."""
    return p[0] * q[0] + ufl.dot(p[1], q[1])


def norm2(q: Quaternion) -> ufl.core.expr.Expr:
    """Squared norm ``|q|^2``."""
    return inner(q, q)


def normal_valued(mu: ufl.core.expr.Expr, N: ufl.core.expr.Expr) -> Quaternion:
    """The normal-valued quaternion ``mu1 + mu2 N`` of a 2-vector ``mu``.

    This is the quaternionic form of a Beltrami coefficient (paper, Section
    3.1): the complex number ``mu1 + i mu2`` with the cell normal ``N`` as
    imaginary unit.
    """
    return (mu[0], mu[1] * N)
