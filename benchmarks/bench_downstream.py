"""Does ``qcfem remesh`` make P1 finite elements more accurate? (issue 25).

Six bad input meshes, built here with fixed seeds, each solved with dolfinx
on four vertex positions of the same connectivity, side by side in one run:
the input, the output of :func:`qcfem.remeshing.driver.remesh` with its
defaults (``qcfem``: ``projection="auto"``, the moved vertices on the Phong
surface through the input's vertices, :mod:`qcfem.geometry.smooth`) and with
``projection="flat"`` (``qcfem_flat``: on the input's triangles, the default
before 24 Dec 2026), on the squares also with ``slide_boundary=True``
(``qcfem_slide``: the boundary vertices slide along the sides; shown beside
the others, not part of the goal, since the smoother's boundary stays fixed),
and the tangential Laplacian smoother users
would otherwise run (:func:`qcfem.remeshing.polish.tangential_smoothing`, with
the rule of ``bench_remesh.smoothed``: sweeps ``1, 2, 4, ..., 256``, the
best fold-free count, largest min angle then smallest share below 30 degrees,
whose input lies within 0.5% of the size from the output).

Cases:

* unit spheres: ``mc_sphere`` (marching cubes of ``|x| - 1``, the polyhedral
  surface itself, vertices not projected), ``uv_sphere`` (latitude-longitude
  with pole fans), ``jitter_icosphere`` (icosphere, vertices moved tangentially
  by 30% of the mean edge length, reprojected).  Problems: the first 16
  Laplace-Beltrami eigenvalues (SLEPc, ``K x = lambda M x``, shift-and-invert
  near 0), max relative error of the 15 nonzero ones against ``l (l + 1)``,
  ``l = 1, 2, 3``; and ``-lap u + u = f`` for ``u = x y z / |x|^3`` (a degree-3
  spherical harmonic, extended radially, ``f = 13 u``).
* unit square in ``z = 0`` (boundary fixed by both methods):
  ``graded_square`` (structured grid under ``(x, y) -> (x^3, y^3)``),
  ``delaunay_square`` (Delaunay of uniform random points, evenly spaced
  boundary points), ``warped_square`` (structured grid under a smooth
  fold-free warp).  Problem: ``-lap u = f``, ``u = sin(pi x) sin(pi y) + x^2``,
  Dirichlet ``u`` on the boundary.

Reported per case and mesh: min angle and share of angles below 30 degrees,
folds, seconds of the remesh / smoother, the eigenvalue error, the L2 and H1
seminorm errors of the load problem (against the P3 interpolant of ``u``,
quadrature degree 6), the condition number of its stiffness matrix (square:
Dirichlet-reduced ``K``; sphere: ``K + M``; ARPACK on the CSR matrix), also
with Jacobi scaling, and the PETSc CG + Jacobi iterations to ``rtol 1e-10``.

The issue's goal: qcfem at least as accurate as the smoother on every case
(the eigenvalue error on spheres, the L2 error on squares), and ahead by at
least 5% on that error or on the condition number on at least half of them.
The comparisons are strict (no tolerance); the ratios qcfem / smoother are
printed and stored, to show near ties.  ``machine.qcfem_tree_sha1`` hashes
every qcfem source file, since the tree may change between runs.

Results in ``benchmarks/results/downstream.json``, a bar plot of the ratios to
the input in ``downstream.png``, a markdown table on stdout.  Serial only::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_downstream.py [--cases ...]
"""

from __future__ import annotations

import argparse
import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import qcfem  # noqa: F401  (first: it imports dolfinx_solver before dolfinx)

# isort: split
import basix.ufl
import common
import dolfinx
import dolfinx.fem.petsc
import numpy as np
import scipy.sparse
import scipy.sparse.linalg
import scipy.spatial
import ufl
from bench_remesh import figures, smoothed
from mpi4py import MPI
from petsc4py import PETSc
from slepc4py import SLEPc

from qcfem.mesh.validate import validate_surface
from qcfem.options import STRAIGHT_ANGLE
from qcfem.remeshing.crease_sliding import crease_neighbours
from qcfem.remeshing.driver import remesh
from qcfem.remeshing.polish import Slides
from qcfem.remeshing.sliding import BoundaryCurves, single_cell_vertices

#: Exact nonzero Laplace-Beltrami eigenvalues of the unit sphere, l = 1, 2, 3.
SPHERE_EIGENVALUES = np.repeat([2.0, 6.0, 12.0], [3, 5, 7])
METHODS = (
    "input",
    "qcfem",
    "qcfem_flat",
    "qcfem_fixed",
    "qcfem_slide",
    "smoother",
    "smoother_slide",
)

#: The qcfem runs: ``qcfem remesh`` with its defaults (the boundary vertices of
#: straight sides slide along them), with ``--projection flat``, and on the squares
#: with ``--slide-boundary none`` (every boundary vertex fixed, as the smoother's:
#: the default before 25 Dec 2026) and ``--slide-boundary all`` (the same as the
#: default on a square, whose sides are straight).
QCFEM = {
    "qcfem": ("auto", "straight"),
    "qcfem_flat": ("flat", "straight"),
    "qcfem_fixed": ("auto", "none"),
    "qcfem_slide": ("auto", "all"),
}
QUADRATURE = {"quadrature_degree": 6}

#: The goals reported: each qcfem run against the smoother, and on the squares qcfem's
#: defaults against the smoother that slides the sides too (``smoother_slide``).
GOALS = (*QCFEM, "qcfem_vs_smoother_slide")


@dataclass
class Case:
    """A bad input mesh: ``kind`` is ``"sphere"`` or ``"square"``."""

    name: str
    kind: str
    points: np.ndarray
    cells: np.ndarray
    description: str


# -- the input meshes ------------------------------------------------------------------------
def _polydata_arrays(surface: object) -> tuple[np.ndarray, np.ndarray]:
    poly = surface.triangulate().clean()  # type: ignore[attr-defined]
    return np.asarray(poly.points, dtype=np.float64), np.asarray(poly.regular_faces, np.int64)


def mc_sphere(n: int = 30) -> Case:
    """Marching cubes of ``|x| - 1`` on an ``n^3`` grid over ``[-1.3, 1.3]^3`` (shifted)."""
    import pyvista

    h = 2.6 / (n - 1)
    origin = -1.3 + h * np.array([0.13, 0.29, 0.41])  # no grid point exactly on the sphere
    grid = pyvista.ImageData(dimensions=(n, n, n), spacing=(h, h, h), origin=tuple(origin))
    grid.point_data["f"] = np.linalg.norm(grid.points, axis=1) - 1.0
    points, cells = _polydata_arrays(grid.contour([0.0], scalars="f"))
    return Case("mc_sphere", "sphere", points, cells, f"marching cubes, {n}^3 grid")


def uv_sphere(n_theta: int = 64, n_phi: int = 40) -> Case:
    """``pyvista.Sphere``: latitude-longitude triangles, fans at the poles."""
    import pyvista

    sphere = pyvista.Sphere(radius=1.0, theta_resolution=n_theta, phi_resolution=n_phi)
    points, cells = _polydata_arrays(sphere)
    return Case("uv_sphere", "sphere", points, cells, f"UV sphere {n_theta} x {n_phi}")


def jitter_icosphere(nsub: int = 4, jitter: float = 0.3, seed: int = 3) -> Case:
    """Icosphere; each vertex moved by ``jitter`` edge lengths in a random tangent direction."""
    import pyvista

    points, cells = _polydata_arrays(pyvista.Icosphere(radius=1.0, nsub=nsub))
    edges = points[cells] - points[np.roll(cells, 1, axis=1)]
    h = float(np.linalg.norm(edges, axis=2).mean())
    rng = np.random.default_rng(seed)
    d = rng.normal(size=points.shape)
    d -= np.einsum("ij,ij->i", d, points)[:, None] * points  # unit sphere: normal = point
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d *= jitter * h
    points = points + d
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    return Case("jitter_icosphere", "sphere", points, cells, f"icosphere nsub={nsub}, jitter")


def _grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n x n`` structured triangle grid of the unit square in ``z = 0``."""
    t = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(t, t, indexing="xy")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    v0 = (j * (n + 1) + i).ravel()
    v1, v2, v3 = v0 + 1, v0 + n + 2, v0 + n + 1
    cells = np.concatenate([np.stack([v0, v1, v2], 1), np.stack([v0, v2, v3], 1)])
    return points, cells


def graded_square(n: int = 50, power: float = 3.0) -> Case:
    """Structured grid under ``(x, y) -> (x^p, y^p)``: graded towards the corner (0, 0)."""
    points, cells = _grid(n)
    points[:, :2] **= power
    return Case("graded_square", "square", points, cells, f"{n}x{n} grid, (x^{power:g}, y^...)")


def delaunay_square(n_inner: int = 2400, n_edge: int = 50, seed: int = 5) -> Case:
    """Delaunay triangulation of uniform random points, ``n_edge`` even segments per side."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_edge + 1)[:-1]
    side = [np.stack([t, 0 * t], 1), np.stack([1 + 0 * t, t], 1)]
    side += [np.stack([1 - t, 1 + 0 * t], 1), np.stack([0 * t, 1 - t], 1)]
    xy = np.concatenate([*side, rng.uniform(0.0, 1.0, (n_inner, 2))])
    cells = scipy.spatial.Delaunay(xy).simplices.astype(np.int64)
    points = np.column_stack([xy, np.zeros(xy.shape[0])])
    return Case("delaunay_square", "square", points, cells, f"Delaunay of {n_inner} random")


def warped_square(n: int = 50, a: float = 0.15, b: float = 0.1) -> Case:
    """Structured grid, ``x += a sin(2 pi x) sin(pi y)``, ``y += b sin(pi x) sin(2 pi y)``."""
    points, cells = _grid(n)
    x, y = points[:, 0].copy(), points[:, 1].copy()
    points[:, 0] += a * np.sin(2 * np.pi * x) * np.sin(np.pi * y)
    points[:, 1] += b * np.sin(np.pi * x) * np.sin(2 * np.pi * y)
    return Case("warped_square", "square", points, cells, f"{n}x{n} grid, warp a={a} b={b}")


CASES: dict[str, Callable[[], Case]] = {
    f.__name__: f
    for f in (mc_sphere, uv_sphere, jitter_icosphere, graded_square, delaunay_square, warped_square)
}


def run_qcfem(
    points: np.ndarray, cells: np.ndarray, projection: str, slide: str = "straight"
) -> tuple[np.ndarray, dict]:
    """``remesh(points, cells, projection=projection, slide_boundary=slide)``, the other
    options their defaults."""
    t0 = time.perf_counter()
    result = remesh(points, cells, projection=projection, slide_boundary=slide)
    seconds = time.perf_counter() - t0
    assert result.points is not None
    q = result.report
    info = {
        **figures(points, result.points, cells),
        "seconds": seconds,
        "summary": q.summary("qcfem", "-"),
        **{k: q.get(k) for k in ("structure", "iterations", "stop_reason", "mu_abs_max")},
    }
    return np.asarray(result.points, dtype=np.float64), info


# -- finite elements -------------------------------------------------------------------------
def fe_mesh(case: Case, points: np.ndarray) -> dolfinx.mesh.Mesh:
    """The dolfinx P1 mesh: a manifold in R^3 (sphere) or planar in R^2 (square)."""
    gdim = 3 if case.kind == "sphere" else 2
    element = ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(gdim,)))
    x = np.ascontiguousarray(points[:, :gdim])
    return dolfinx.mesh.create_mesh(MPI.COMM_WORLD, case.cells, element, x)


def exact(kind: str, x: ufl.SpatialCoordinate) -> tuple[ufl.core.expr.Expr, ufl.core.expr.Expr]:
    """``(u, f)`` of the load problem of a ``kind`` of case."""
    if kind == "sphere":  # y_3 = x y z on the sphere, extended as a function of x / |x|
        u = x[0] * x[1] * x[2] / ufl.sqrt(ufl.dot(x, x)) ** 3
        return u, 13.0 * u  # -lap_S u = 3 * 4 u, plus u
    s = ufl.sin(ufl.pi * x[0]) * ufl.sin(ufl.pi * x[1])
    return s + x[0] ** 2, 2.0 * ufl.pi**2 * s - 2.0


def to_scipy(A: PETSc.Mat) -> scipy.sparse.csr_matrix:
    """A serial PETSc AIJ matrix as SciPy CSR."""
    indptr, indices, values = A.getValuesCSR()
    return scipy.sparse.csr_matrix((values, indices, indptr), shape=A.getSize())


def condition(A: scipy.sparse.csr_matrix) -> float:
    """``lambda_max / lambda_min`` of a symmetric positive definite matrix (ARPACK)."""
    eigsh = scipy.sparse.linalg.eigsh
    top = eigsh(A, k=1, which="LA", tol=1e-8, return_eigenvectors=False)[0]
    low = eigsh(A, k=1, sigma=0.0, which="LM", tol=1e-8, return_eigenvectors=False)[0]
    return float(top / low)


def conditioning(A: scipy.sparse.csr_matrix) -> dict[str, float]:
    """Condition numbers of ``A`` and of its Jacobi scaling ``D^-1/2 A D^-1/2``."""
    s = scipy.sparse.diags(1.0 / np.sqrt(A.diagonal()))
    return {"cond": condition(A), "cond_jacobi": condition((s @ A @ s).tocsr())}


_PREFIX = iter(range(10**9))


def load_problem(case: Case, mesh: dolfinx.mesh.Mesh) -> dict[str, float]:
    """Solve the load problem with CG + Jacobi: errors, iterations, conditioning."""
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(mesh)
    u_exact, f = exact(case.kind, x)
    k = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx
    a = k + u * v * ufl.dx if case.kind == "sphere" else k
    L = f * v * ufl.dx(metadata=QUADRATURE)
    bcs, free = [], np.arange(V.dofmap.index_map.size_local)
    if case.kind == "square":
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        dofs = dolfinx.fem.locate_dofs_topological(V, tdim - 1, facets)
        u_d = dolfinx.fem.Function(V)
        u_d.interpolate(dolfinx.fem.Expression(u_exact, V.element.interpolation_points))
        bcs, free = [dolfinx.fem.dirichletbc(u_d, dofs)], np.setdiff1d(free, dofs)
    options = {"ksp_type": "cg", "pc_type": "jacobi", "ksp_rtol": 1e-10, "ksp_atol": 0.0}
    problem = dolfinx.fem.petsc.LinearProblem(
        a,
        L,
        bcs=bcs,
        petsc_options=options | {"ksp_max_it": 100000},
        petsc_options_prefix=f"downstream{next(_PREFIX)}_",
    )
    uh = problem.solve()
    assert isinstance(uh, dolfinx.fem.Function)
    out = {
        "cg_iterations": int(problem.solver.getIterationNumber()),
        "cg_reason": int(problem.solver.getConvergedReason()),
    }
    out |= errors(uh, u_exact)
    A = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(a))
    A.assemble()
    out |= conditioning(to_scipy(A)[free][:, free].tocsr())
    A.destroy()
    return out


def errors(uh: dolfinx.fem.Function, u_exact: ufl.core.expr.Expr) -> dict[str, float]:
    """L2 and H1-seminorm errors against the P3 interpolant of ``u_exact``."""
    V3 = dolfinx.fem.functionspace(uh.function_space.mesh, ("Lagrange", 3))
    u3 = dolfinx.fem.Function(V3)
    u3.interpolate(dolfinx.fem.Expression(u_exact, V3.element.interpolation_points))
    e = uh - u3
    dx = ufl.dx(metadata=QUADRATURE)
    l2 = dolfinx.fem.assemble_scalar(dolfinx.fem.form(e * e * dx))
    h1 = dolfinx.fem.assemble_scalar(dolfinx.fem.form(ufl.inner(ufl.grad(e), ufl.grad(e)) * dx))
    return {"l2": math.sqrt(l2), "h1": math.sqrt(h1)}


def eigenvalues(mesh: dolfinx.mesh.Mesh, count: int = 16) -> np.ndarray:
    """The ``count`` smallest Laplace-Beltrami eigenvalues (SLEPc, shift-and-invert)."""
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    K = dolfinx.fem.petsc.assemble_matrix(
        dolfinx.fem.form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx)
    )
    M = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(u * v * ufl.dx))
    K.assemble()
    M.assemble()
    eps = SLEPc.EPS().create(mesh.comm)
    eps.setOperators(K, M)
    eps.setProblemType(SLEPc.EPS.ProblemType.GHEP)
    eps.setDimensions(nev=count)
    eps.setTarget(-0.1)  # K is singular: shift slightly below 0
    eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_MAGNITUDE)
    st = eps.getST()
    st.setType(SLEPc.ST.Type.SINVERT)
    st.getKSP().setType("preonly")
    st.getKSP().getPC().setType("lu")
    eps.setTolerances(1e-10, 1000)
    eps.solve()
    found = np.sort([eps.getEigenvalue(i).real for i in range(eps.getConverged())])
    for obj in (eps, K, M):
        obj.destroy()
    if found.size < count:
        raise RuntimeError(f"SLEPc converged {found.size} of {count} eigenvalues")
    return found[:count]


def fe_figures(case: Case, points: np.ndarray) -> dict:
    """Every finite-element figure of one vertex placement."""
    mesh = fe_mesh(case, points)
    out = load_problem(case, mesh)
    if case.kind == "sphere":
        lam = eigenvalues(mesh)
        rel = np.abs(lam[1:] - SPHERE_EIGENVALUES) / SPHERE_EIGENVALUES
        out |= {"eig_max_rel_error": float(rel.max()), "eigenvalues": lam.tolist()}
    return out


# -- one case --------------------------------------------------------------------------------
def run_case(case: Case) -> dict:
    """Input, qcfem (both projections) and smoother figures of a case (qcfem's error
    text if it fails)."""
    surface = validate_surface(case.points, case.cells, name=case.name)
    cells = surface.cells
    case.cells = cells
    movable = surface.used & ~surface.boundary_vertices
    row: dict = {"case": case.name, "kind": case.kind, "description": case.description}
    row |= {"cells": int(cells.shape[0]), "vertices": int(case.points.shape[0])}
    positions = {"input": case.points}
    row["input"] = {**figures(case.points, case.points, cells), "seconds": 0.0}
    for method, (projection, slide) in QCFEM.items():
        if slide != "straight" and case.kind != "square":
            continue  # closed: nothing slides
        try:
            positions[method], row[method] = run_qcfem(case.points, cells, projection, slide)
        except Exception as exc:  # noqa: BLE001  (reported, the other methods still run)
            row[method] = {"error": "".join(traceback.format_exception_only(exc)).strip()}
            print(f"{case.name}: qcfem remesh failed:\n{traceback.format_exc()}", flush=True)
    positions["smoother"], row["smoother"] = smoothed(case.points, cells, movable)
    if case.kind == "square":  # the smoother given qcfem's sliding of the straight sides
        n = case.points.shape[0]
        curves = BoundaryCurves(
            case.points,
            surface.boundary_edges,
            corner_angle=STRAIGHT_ANGLE,
            pinned=single_cell_vertices(cells, n),
            pieces=True,
        )
        slides = Slides(curves, crease_neighbours(surface.boundary_edges, n))
        positions["smoother_slide"], row["smoother_slide"] = smoothed(
            case.points, cells, movable, slides
        )
    for method, x in positions.items():
        t0 = time.perf_counter()
        row[method] |= fe_figures(case, x)
        row[method]["seconds_fe"] = time.perf_counter() - t0
    row["goal"] = {method: goal(row, method) for method in QCFEM if method in row}
    if "smoother_slide" in row:  # qcfem's default against the smoother that slides too
        row["goal"]["qcfem_vs_smoother_slide"] = goal(row, "qcfem", "smoother_slide")
    return row


def primary(row: dict) -> str:
    """The accuracy figure of a case: the eigenvalue error on spheres, else the L2 error."""
    return "eig_max_rel_error" if row["kind"] == "sphere" else "l2"


def goal(row: dict, method: str = "qcfem", against: str = "smoother") -> dict:
    """qcfem (``method``) at least as accurate as the smoother (``against``), and ahead by
    5% on error or condition.

    Strict comparisons; the ratios qcfem / smoother are kept to show near ties.
    """
    q, s, key = row[method], row[against], primary(row)
    if "error" in q:
        return {"as_accurate": False, "ahead_5pct": False, "l2_as_accurate": False}
    return {
        "as_accurate": bool(q[key] <= s[key]),
        "ahead_5pct": bool(q[key] <= 0.95 * s[key] or q["cond"] <= 0.95 * s["cond"]),
        "l2_as_accurate": bool(q["l2"] <= s["l2"]),
        "error_ratio": q[key] / s[key],
        "cond_ratio": q["cond"] / s["cond"],
        "l2_ratio": q["l2"] / s["l2"],
    }


# -- output ----------------------------------------------------------------------------------
def _fmt(value: object, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def markdown(rows: list[dict]) -> str:
    """One line per case and method."""
    heads = ["case", "mesh", "cells", "min angle", "<30 deg", "seconds", "sweeps", "eig err"]
    heads += ["L2", "H1", "cond", "cond Jacobi", "CG its"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for row in rows:
        for method in (m for m in METHODS if m in row):
            r = row[method]
            if "error" in r:
                lines.append(f"| {row['case']} | {method} | failed: {r['error']} |")
                continue
            cols = [row["case"], method, str(row["cells"])]
            cols += [_fmt(r["min_angle_deg"], ".2f"), _fmt(r["share_below_30_deg"], ".3f")]
            cols += [_fmt(r["seconds"], ".1f"), str(r.get("sweeps", "-"))]
            cols += [_fmt(r.get("eig_max_rel_error"), ".3e"), _fmt(r["l2"], ".3e")]
            cols += [_fmt(r["h1"], ".3e"), _fmt(r["cond"], ".3e"), _fmt(r["cond_jacobi"], ".3e")]
            cols.append(str(r["cg_iterations"]))
            lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines)


def ratio_to_input(row: dict, method: str, key: str) -> float:
    """``row[method][key]`` over the input's (NaN when the method failed)."""
    r = row.get(method, {"error": "not run"})
    return float("nan") if "error" in r else r[key] / row["input"][key]


def plot(rows: list[dict], path: Path) -> None:
    """Grouped bars: error and condition number over the input's, qcfem and smoother."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    x = np.arange(len(rows))
    titles = ("error / input's (eigenvalue error on spheres, L2 on squares)", "cond / input's")
    for panel, (ax, title) in enumerate(zip(axes, titles, strict=True)):
        methods = (*QCFEM, "smoother", "smoother_slide")
        width = 0.8 / len(methods)
        for j, method in enumerate(methods):
            ratio = [ratio_to_input(r, method, primary(r) if panel == 0 else "cond") for r in rows]
            offset = (j - (len(methods) - 1) / 2) * width
            label = {
                "smoother_slide": "smoother, sides sliding",
                "qcfem_flat": "qcfem --projection flat",
                "qcfem_fixed": "qcfem --slide-boundary none",
                "qcfem_slide": "qcfem --slide-boundary all",
            }.get(method, method)
            bars = ax.bar(x + offset, ratio, width, label=label)
            ax.bar_label(bars, fmt="%.3g", fontsize=7)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_yscale("log")
        ax.set_xticks(x, [r["case"] for r in rows], rotation=30, ha="right")
        ax.set_title(title, fontsize=10)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}", flush=True)


def summary(rows: list[dict], method: str = "qcfem") -> dict:
    """The issue's goal over the cases run, for the qcfem run ``method``."""
    rows = [r for r in rows if method in r["goal"]]
    accurate = sum(r["goal"][method]["as_accurate"] for r in rows)
    ahead = sum(r["goal"][method]["as_accurate"] and r["goal"][method]["ahead_5pct"] for r in rows)
    met = accurate == len(rows) and 2 * ahead >= len(rows)
    return {"cases": len(rows), "as_accurate": accurate, "ahead_5pct": ahead, "goal_met": met}


def goal_line(row: dict, method: str = "qcfem") -> str:
    """The goal's verdict on one case, with the ratios qcfem / smoother."""
    g = row["goal"][method]
    if "error_ratio" not in g:
        return f"{row['case']}: {method} failed"
    name = "qcfem/smoother_slide" if method == "qcfem_vs_smoother_slide" else f"{method}/smoother"
    return (
        f"{row['case']}: {name} {primary(row)} {g['error_ratio']:.4f}, cond "
        f"{g['cond_ratio']:.4f}, L2 {g['l2_ratio']:.4f}; as accurate {g['as_accurate']}, "
        f"ahead by 5% {g['ahead_5pct']}"
    )


# -- main ------------------------------------------------------------------------------------
def warm_up() -> float:
    """JIT-compile qcfem's forms and the remesh passes on small sphere and square meshes."""
    t0 = time.perf_counter()
    common.warm_up()
    for case in (jitter_icosphere(nsub=2), warped_square(n=8)):
        remesh(case.points, case.cells)
    return time.perf_counter() - t0


def source_tree_sha1() -> str:
    """SHA-1 of every ``qcfem/**/*.py`` and ``forms/**/*.py`` (the tree changes under the bench)."""
    import hashlib

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha1()
    for path in sorted([*root.glob("qcfem/**/*.py"), *root.glob("forms/**/*.py")]):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    p.add_argument("--out", type=Path, default=common.RESULTS / "downstream.json")
    p.add_argument("--plot", type=Path, default=None, help="the bar plot (default: --out .png)")
    args = p.parse_args()
    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("bench_downstream.py runs serially")
    t0 = time.perf_counter()
    data: dict = {"warm_up_seconds": warm_up(), "rows": []}
    for name in args.cases:
        row = run_case(CASES[name]())
        data["rows"].append(row)
        print("\n".join(markdown([row]).splitlines()[2:]), flush=True)
        goals = {method: summary(data["rows"], method) for method in GOALS}
        data |= {"goal": goals, "seconds": time.perf_counter() - t0}
        data["machine"] = common.machine_info() | {"qcfem_tree_sha1": source_tree_sha1()}
        common.write_json(args.out, data)
    print(markdown(data["rows"]))
    for method in GOALS:
        for row in data["rows"]:
            if method in row["goal"]:
                print(goal_line(row, method))
    plot(data["rows"], args.plot or args.out.with_suffix(".png"))
    for method, g in data["goal"].items():
        print(
            f"{method}: at least as accurate as the smoother on {g['as_accurate']}/{g['cases']} "
            f"cases, ahead by >= 5% (error or condition) on {g['ahead_5pct']}; goal "
            f"{'met' if g['goal_met'] else 'NOT met'}",
            flush=True,
        )
    print(f"{data['seconds']:.0f} s in all", flush=True)


if __name__ == "__main__":
    main()
