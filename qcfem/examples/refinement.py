"""Convergence under mesh refinement: run a problem with a known answer on finer meshes.

A :class:`Problem` is a surface made at a mesh size (gmsh, :mod:`qcfem.examples.gmsh_shapes`),
an exact map ``x -> f(x)`` and how qcfem should compute it:

* ``method="lsqc"``: one least-squares quasiconformal solve (Algorithm 1) with
  the exact map's own Beltrami coefficient as DG0 data (:func:`exact_mu`: the
  coefficient of the exact derivative at each cell's centroid, in the cell's
  frame) and the exact map as boundary data.  The computed map converges to
  the exact one; :func:`map_errors` measures by how much.
* ``method="teichmuller"``: the QC Iteration (Algorithm 2) from ``mu = 0`` with
  the exact map as boundary data, for a problem whose exact map is the
  Teichmüller map (``|mu|`` constant, ``exact_mu_abs``).

:func:`study` runs a problem over a list of mesh sizes and returns (and writes,
as JSON or CSV) one row per level: cells, ``h`` (the mean edge length), the
relative ``L2`` and ``H1`` errors of the map, ``|mu|`` mean, max and std,
folds, iterations and seconds, and the observed rates (the slope of
``log error`` against ``log h``, pairwise and fitted over all levels).  The
built-in problems are in :data:`PROBLEMS`:

* ``planar-lsqc``: ``f(z) = z + k conj(z) + c z^2`` on the unit square;
* ``cylinder-lsqc``: a smooth quasiconformal map of the cylinder onto itself
  (:func:`cylinder_map`);
* ``half-annulus``: the Teichmüller map of the unit square onto a half
  annulus, ``|mu| = 0.4818``;
* ``cylinder-stretch``: the cylinder's top circle lifted by half its height,
  under the normal constraint: the stretch, ``|mu| = 0.2``.

::

    from qcfem.examples import refinement as convergence
    table = convergence.study("planar-lsqc", [0.2, 0.1, 0.05, 0.025, 0.0125])
    table.rates["h1"], table.rates["l2"]      # 1.01 and 2.04
    table.write("planar.csv")
    print(table.table())

or ``qcfem convergence planar-lsqc --sizes 0.2 0.1 0.05 -o planar.json``.  A
problem of your own is a :class:`Problem`: a mesh maker, the exact map
(vectorised over points) and the method::

    from qcfem.examples import gmsh_shapes

    def stretch(x):  # the unit square onto the 2 x 1 rectangle
        return x * [2.0, 1.0, 1.0]

    mine = convergence.Problem(
        "stretch", lambda h: gmsh_shapes.surface("square", h), stretch,
        method="teichmuller", exact_mu_abs=1 / 3,
    )
    convergence.study(mine, [0.2, 0.1, 0.05], output="stretch.json")

Errors are relative and so do not depend on the units or the position:
``L2`` is ``||f_h - f||_L2 / ||f - mean(f)||_L2``, ``H1`` is
``|f_h - f|_H1 / |f|_H1`` (seminorms), both by a degree-4 quadrature on
every triangle, with the tangential derivative of the exact map on the
(flat) triangle.  On a curved surface the exact map is
evaluated at the quadrature points of the triangles, so ``exact`` should
accept points near the surface (e.g. project them onto it first).
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict

import numpy as np

if TYPE_CHECKING:  # importing this module (e.g. for ``qcfem --help``) needs numpy only
    from mpi4py import MPI

__all__ = [
    "PROBLEMS",
    "Problem",
    "Study",
    "exact_mu",
    "map_errors",
    "mean_edge",
    "observed_rates",
    "plot",
    "run_level",
    "study",
]

#: Symmetric degree-4 rule on the triangle (Dunavant): barycentric points, weights (sum 1).
_QUAD_A, _QUAD_B = 0.445948490915965, 0.091576213509771
_QUAD_POINTS = np.array(
    [
        [_QUAD_A, _QUAD_A, 1 - 2 * _QUAD_A],
        [_QUAD_A, 1 - 2 * _QUAD_A, _QUAD_A],
        [1 - 2 * _QUAD_A, _QUAD_A, _QUAD_A],
        [_QUAD_B, _QUAD_B, 1 - 2 * _QUAD_B],
        [_QUAD_B, 1 - 2 * _QUAD_B, _QUAD_B],
        [1 - 2 * _QUAD_B, _QUAD_B, _QUAD_B],
    ]
)
_QUAD_WEIGHTS = np.array([0.223381589678011] * 3 + [0.109951743655322] * 3)

Mapping3 = Callable[[np.ndarray], np.ndarray]


@dataclass
class Problem:
    """A surface at a mesh size with an exact map, and how to compute that map.

    Attributes:
        name: Short name (a key of :data:`PROBLEMS` for the built-in ones).
        mesh: ``size -> (points, cells)``: the surface meshed with edges of
            about ``size`` (e.g. :func:`qcfem.examples.gmsh_shapes.surface`).
        exact: ``(k, 3)`` points -> ``(k, 3)`` exact images (vectorised).
        method: ``"lsqc"`` (one solve with the exact ``mu``) or
            ``"teichmuller"`` (the QC Iteration from ``mu = 0``).
        exact_mu_abs: ``|mu|`` of the exact Teichmüller map, when constant.
        jacobian: ``(k, 3)`` points -> ``(k, 3, 3)`` derivative of ``exact``;
            default: central differences of ``exact``.
        options: Keyword arguments for :func:`qcfem.lsqc_map` or
            :func:`qcfem.teichmuller_map` (e.g. ``{"anderson": 5}``).
        description: One line on what the problem is.
        mu_at: Where :func:`exact_mu` samples the exact coefficient of a
            cell: ``"centroid"`` (its error has zero mean over the cell to
            second order), ``"vertex"`` (the cell's first vertex: an error of
            first order with a sign that changes from cell to cell) or
            ``"shifted"`` (the centroid moved by ``sqrt(area)`` along
            ``(1, 1, 1) / sqrt(3)``: a first-order error of one sign), to show
            what a cruder DG0 coefficient costs.
    """

    name: str
    mesh: Callable[[float], tuple[np.ndarray, np.ndarray]]
    exact: Mapping3
    method: str = "lsqc"
    exact_mu_abs: float | None = None
    jacobian: Callable[[np.ndarray], np.ndarray] | None = None
    options: dict = field(default_factory=dict)
    description: str = ""
    mu_at: str = "centroid"

    def derivative(self, x: np.ndarray) -> np.ndarray:
        """``(k, 3, 3)`` derivative of the exact map at ``x`` (``[i, a, b] = d f_a / d x_b``)."""
        if self.jacobian is not None:
            return self.jacobian(x)
        x = np.asarray(x, dtype=np.float64)
        scale = float(np.ptp(x, axis=0).max()) if len(x) > 1 else 1.0
        step = 1e-6 * (scale if scale > 0 else 1.0)
        out = np.empty((len(x), 3, 3))
        for b in range(3):
            dx = np.zeros(3)
            dx[b] = step
            out[:, :, b] = (self.exact(x + dx) - self.exact(x - dx)) / (2 * step)
        return out


def _cell_frames(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per cell: unit first edge ``e1``, unit normal ``n`` (vertex order), ``e2 = n x e1``, area."""
    p = points[cells]
    a, b = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    normal = np.cross(a, b)
    twice_area = np.linalg.norm(normal, axis=1)
    n = normal / twice_area[:, None]
    e1 = a / np.linalg.norm(a, axis=1)[:, None]
    return e1, n, np.cross(n, e1), 0.5 * twice_area


def _qmul(s1: np.ndarray, v1: np.ndarray, s2: np.ndarray, v2: np.ndarray) -> tuple[np.ndarray, ...]:
    """Quaternion product ``(s1, v1)(s2, v2)`` of arrays of quaternions."""
    s = s1 * s2 - np.einsum("ij,ij->i", v1, v2)
    v = s1[:, None] * v2 + s2[:, None] * v1 + np.cross(v1, v2)
    return s, v


def exact_mu(problem: Problem, points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The exact map's Beltrami coefficient at each cell's centroid, in the cell's frame.

    (Elsewhere with ``problem.mu_at``: see :class:`Problem`.)

    Algorithm 3 applied to the exact derivative ``D`` at the centroid: with the
    cell's unit first edge ``e1``, its normal ``N`` (from the vertex order) and
    ``e2 = N x e1``, ``F_x = D e1``, ``F_y = D e2``, ``v+- = (F_x -+ N F_y) / 2``
    (quaternion products) and ``mu = v- conj(v+) / |v+|^2`` projected onto
    ``1, N``: the complex ``mu`` relative to the edge from the cell's first to
    its second vertex, as :func:`qcfem.lsqc_map` takes it (native structure).

    Args:
        problem: The problem (its ``exact`` map and derivative).
        points: ``(n, 3)`` vertices.
        cells: ``(m, 3)`` triangles.

    Returns:
        ``(m,)`` complex.
    """
    e1, n, e2, area = _cell_frames(points, cells)
    at = points[cells].mean(axis=1)
    if problem.mu_at == "vertex":
        at = points[cells[:, 0]]
    elif problem.mu_at == "shifted":
        at = at + np.sqrt(area)[:, None] * np.full(3, 1 / np.sqrt(3.0))
    elif problem.mu_at != "centroid":
        raise ValueError(f"mu_at must be centroid, vertex or shifted, got {problem.mu_at!r}")
    d = problem.derivative(at)
    fx, fy = np.einsum("iab,ib->ia", d, e1), np.einsum("iab,ib->ia", d, e2)
    ns, nv = -np.einsum("ij,ij->i", n, fy), np.cross(n, fy)  # N F_y
    plus_s, plus_v = -0.5 * ns, 0.5 * (fx - nv)
    minus_s, minus_v = 0.5 * ns, 0.5 * (fx + nv)
    qs, qv = _qmul(minus_s, minus_v, plus_s, -plus_v)
    norm = plus_s**2 + np.einsum("ij,ij->i", plus_v, plus_v)
    return (qs + 1j * np.einsum("ij,ij->i", n, qv)) / norm


def map_errors(
    problem: Problem, points: np.ndarray, cells: np.ndarray, image: np.ndarray
) -> dict[str, float]:
    """Relative L2 and H1 errors of a P1 map against the exact one (see the module docstring).

    Args:
        problem: The problem (its exact map).
        points: ``(n, 3)`` source vertices.
        cells: ``(m, 3)`` triangles.
        image: ``(n, 3)`` computed images of the vertices.

    Returns:
        ``l2``, ``h1`` (relative errors) and ``max`` (largest vertex error over
        the extent of the exact image).
    """
    e1, n, e2, area = _cell_frames(points, cells)
    p, f = points[cells], image[cells]
    xq = np.einsum("qk,ikd->iqd", _QUAD_POINTS, p)  # (m, 6, 3)
    fq = np.einsum("qk,ikd->iqd", _QUAD_POINTS, f)
    flat = xq.reshape(-1, 3)
    exact_q = problem.exact(flat).reshape(fq.shape)
    weights = area[:, None] * _QUAD_WEIGHTS[None, :]
    l2 = np.sqrt(np.sum(weights * np.sum((fq - exact_q) ** 2, axis=2)))
    # derivative of the P1 map on each triangle, in the triangle's frame (e1, e2)
    edges = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)  # (m, 3, 2)
    frame = np.stack([e1, e2], axis=2)  # (m, 3, 2)
    local = np.einsum("ida,idb->iab", frame, edges)  # edges in (e1, e2): (m, 2, 2)
    df = np.stack([f[:, 1] - f[:, 0], f[:, 2] - f[:, 0]], axis=2)  # (m, 3, 2)
    grad_h = df @ np.linalg.inv(local)  # (m, 3, 2): d f_h along e1, e2
    d = problem.derivative(flat).reshape(len(cells), len(_QUAD_WEIGHTS), 3, 3)
    grad = np.einsum("iqab,ibc->iqac", d, frame)  # exact derivative along e1, e2
    h1 = np.sqrt(np.sum(weights * np.sum((grad - grad_h[:, None]) ** 2, axis=(2, 3))))
    mean = np.sum(weights[:, :, None] * exact_q, axis=(0, 1)) / weights.sum()
    l2_exact = np.sqrt(np.sum(weights * np.sum((exact_q - mean) ** 2, axis=2)))
    h1_exact = np.sqrt(np.sum(weights * np.sum(grad**2, axis=(2, 3))))
    used = np.unique(cells)
    exact_v = problem.exact(points[used])
    return {
        "l2": float(l2 / l2_exact),
        "h1": float(h1 / h1_exact),
        "max": float(np.linalg.norm(image[used] - exact_v, axis=1).max() / _extent(exact_v)),
    }


def _extent(points: np.ndarray) -> float:
    """Largest distance of a point from the centroid, doubled.

    As :func:`qcfem.geometry.metrics.extent`.
    """
    return 2.0 * float(np.linalg.norm(points - points.mean(axis=0), axis=1).max())


def mean_edge(points: np.ndarray, cells: np.ndarray) -> float:
    """Mean edge length of a triangle mesh (each edge once)."""
    edges = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), axis=1)
    edges = np.unique(edges, axis=0)
    return float(np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1).mean())


def _world(comm: MPI.Comm | None) -> MPI.Comm:
    from mpi4py import MPI

    return MPI.COMM_WORLD if comm is None else comm


def run_level(problem: Problem, size: float, comm: MPI.Comm | None = None) -> dict:
    """Mesh the problem at ``size``, compute its map and measure it (collective).

    Returns:
        The row of the table (every rank): ``size``, ``cells``, ``vertices``,
        ``h``, ``l2``, ``h1``, ``max`` (:func:`map_errors`), ``mu_abs_mean``,
        ``mu_abs_max``, ``mu_abs_std`` (of the computed map), ``mu_error``
        (largest ``|mu - mu_exact|`` over the cells, LSQC) or
        ``mu_abs_mean_error`` and ``mu_abs_max_error`` (against
        ``exact_mu_abs``, relative, Teichmüller), ``folds``, ``iterations``,
        ``stop_reason`` and ``seconds``.
    """
    import qcfem

    comm = _world(comm)
    points = cells = target = mu = None
    if comm.rank == 0:
        points, cells = problem.mesh(size)
        target = problem.exact(points)
        if problem.method == "lsqc":
            mu = exact_mu(problem, points, cells)
    t0 = time.perf_counter()
    surface = qcfem.create_surface_mesh(points, cells, comm, name=f"{problem.name}-{size:g}")
    if problem.method == "lsqc":
        result = qcfem.lsqc_map(surface, mu=mu, target=target, **problem.options)
    elif problem.method == "teichmuller":
        result = qcfem.teichmuller_map(surface, target=target, **problem.options)
    else:
        raise ValueError(f"method must be 'lsqc' or 'teichmuller', got {problem.method!r}")
    seconds = time.perf_counter() - t0
    row = None
    if comm.rank == 0:
        # rank 0 made the mesh and holds the map
        assert points is not None and cells is not None and result.points is not None
        r = result.report
        row = {
            "size": float(size),
            "cells": int(len(cells)),
            "vertices": int(len(points)),
            "h": mean_edge(points, cells),
            **map_errors(problem, points, cells, result.points),
            "mu_abs_mean": r["mu_abs_mean"],
            "mu_abs_max": r["mu_abs_max"],
            "mu_abs_std": r["mu_abs_std"],
            "folds": r["folds"],
            "iterations": r.get("iterations", 0),
            "stop_reason": r.get("stop_reason", "lsqc"),
            "seconds": seconds,
        }
        if mu is not None:
            row["mu_error"] = float(np.abs(result.mu - mu).max())
        if problem.exact_mu_abs is not None:
            row["mu_abs_mean_error"] = abs(r["mu_abs_mean"] / problem.exact_mu_abs - 1)
            row["mu_abs_max_error"] = abs(r["mu_abs_max"] / problem.exact_mu_abs - 1)
    return comm.bcast(row, root=0)


class Rates(TypedDict):
    """The rates of :func:`observed_rates`."""

    pairwise: list[float]
    fit: float


def observed_rates(h: Sequence[float], error: Sequence[float]) -> Rates:
    """Observed convergence rates of ``error ~ h^p``.

    Args:
        h: Mesh sizes, one per level.
        error: Errors, one per level (positive).

    Returns:
        ``pairwise`` (``log(e_i / e_{i+1}) / log(h_i / h_{i+1})`` per pair of
        consecutive levels) and ``fit`` (the least-squares slope of ``log e``
        against ``log h`` over all levels).
    """
    lh, le = np.log(np.asarray(h, dtype=float)), np.log(np.asarray(error, dtype=float))
    pairwise = (np.diff(le) / np.diff(lh)).tolist()
    fit = float(np.polyfit(lh, le, 1)[0]) if len(lh) > 1 else float("nan")
    return {"pairwise": pairwise, "fit": fit}


#: Columns whose rates :func:`study` reports.
RATE_COLUMNS = ("l2", "h1", "max", "mu_abs_max_error", "mu_abs_mean_error")


@dataclass
class Study:
    """The table of a refinement study.

    Attributes:
        problem: The problem's name.
        method: ``"lsqc"`` or ``"teichmuller"``.
        rows: One dictionary per level (:func:`run_level`).
        rates: Per error column, the fitted rate (slope of ``log error``
            against ``log h``); ``pairwise`` has the rates between
            consecutive levels.
        pairwise: Per error column, the pairwise rates.
        description: The problem's description.
    """

    problem: str
    method: str
    rows: list[dict]
    rates: dict[str, float]
    pairwise: dict[str, list[float]]
    description: str = ""

    def as_dict(self) -> dict:
        """A JSON-ready dictionary."""
        return {
            "problem": self.problem,
            "method": self.method,
            "description": self.description,
            "rows": self.rows,
            "rates": self.rates,
            "pairwise_rates": self.pairwise,
        }

    def write(self, path: str | os.PathLike) -> None:
        """Write the table: ``.json`` (rows and rates) or ``.csv`` (rows only)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".csv":
            keys = list(dict.fromkeys(k for row in self.rows for k in row))
            with path.open("w", newline="") as handle:
                writer = csv.DictWriter(handle, fieldnames=keys)
                writer.writeheader()
                writer.writerows(self.rows)
        else:
            path.write_text(json.dumps(self.as_dict(), indent=2) + "\n")

    def table(self) -> str:
        """The rows as a text table, with the pairwise rates of L2 and H1."""
        head = f"{'cells':>7} {'h':>8} {'L2':>9} {'rate':>5} {'H1':>9} {'rate':>5} "
        head += f"{'|mu|mean':>8} {'|mu|max':>8} {'folds':>5} {'iter':>5} {'s':>6}"
        lines = [head]

        def rate(key: str, i: int) -> str:
            rates = self.pairwise.get(key)
            return f"{rates[i - 1]:5.2f}" if i and rates else "     "

        for i, r in enumerate(self.rows):
            l2r, h1r = rate("l2", i), rate("h1", i)
            lines.append(
                f"{r['cells']:7d} {r['h']:8.4f} {r['l2']:9.3e} {l2r} {r['h1']:9.3e} {h1r} "
                f"{r['mu_abs_mean']:8.4f} {r['mu_abs_max']:8.4f} {r['folds']:5d} "
                f"{r['iterations']:5d} {r['seconds']:6.1f}"
            )
        lines.append("fitted rates: " + ", ".join(f"{k} {v:.2f}" for k, v in self.rates.items()))
        return "\n".join(lines)


def study(
    problem: Problem | str,
    sizes: Sequence[float],
    *,
    output: str | os.PathLike | None = None,
    comm: MPI.Comm | None = None,
    verbose: bool = False,
) -> Study:
    """Run a problem on every mesh size and measure the convergence (collective).

    Args:
        problem: A :class:`Problem` or the name of a built-in one (:data:`PROBLEMS`).
        sizes: Mesh sizes (gmsh edge lengths), coarse to fine.
        output: Write the table there (``.json`` or ``.csv``; rank 0).
        comm: Communicator (default ``MPI.COMM_WORLD``): every level is
            computed distributed over it.
        verbose: Print each row as it is done (rank 0).

    Returns:
        The table with the rates of the errors (``l2``, ``h1``, ``max``, and
        for Teichmüller problems with a known ``|mu|`` the relative errors of
        ``|mu|`` max and mean) against ``h``.
    """
    comm = _world(comm)
    if isinstance(problem, str):
        if problem not in PROBLEMS:
            raise KeyError(f"no problem {problem!r}; available: {', '.join(PROBLEMS)}")
        problem = PROBLEMS[problem]
    rows = []
    for size in sizes:
        rows.append(run_level(problem, size, comm))
        if verbose and comm.rank == 0:
            r = rows[-1]
            print(
                f"{problem.name}: size {size:g}, {r['cells']} cells, L2 {r['l2']:.3e}, "
                f"H1 {r['h1']:.3e}, |mu| mean {r['mu_abs_mean']:.4f} max {r['mu_abs_max']:.4f}, "
                f"{r['iterations']} iterations, {r['seconds']:.1f} s",
                flush=True,
            )
    h = [r["h"] for r in rows]
    rates: dict[str, float] = {}
    pairwise: dict[str, list[float]] = {}
    for key in RATE_COLUMNS:
        values = [r.get(key) for r in rows]
        positive = [v for v in values if v is not None and v > 0]
        if len(positive) == len(values):
            got = observed_rates(h, positive)
            rates[key], pairwise[key] = got["fit"], got["pairwise"]
    result = Study(problem.name, problem.method, rows, rates, pairwise, problem.description)
    if output is not None and comm.rank == 0:
        result.write(output)
    return result


def plot(
    studies: Sequence[Study],
    path: str | os.PathLike,
    columns: Sequence[str] = ("l2", "h1"),
    *,
    slopes: Sequence[float] = (1.0, 2.0),
    title: str = "",
) -> None:
    """Log-log plot of error columns against ``h`` for some studies, with reference slopes.

    Needs matplotlib (the ``plot`` extra).  Call it on rank 0.

    Args:
        studies: The studies to plot (one line per study and column).
        path: Output PNG.
        columns: Row keys to plot (e.g. ``l2``, ``h1``, ``mu_abs_max_error``).
        slopes: Reference lines ``h^p`` drawn through the first point of the
            first study.
        title: Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(6, 4.2))
    markers = "osd^v<>"
    for i, s in enumerate(studies):
        h = np.array([r["h"] for r in s.rows])
        for column in columns:
            e = np.array([r.get(column, np.nan) for r in s.rows], dtype=float)
            rate = s.rates.get(column)
            label = f"{s.problem}: {column}" + (f" (rate {rate:.2f})" if rate is not None else "")
            ax.loglog(h, e, marker=markers[i % len(markers)], label=label)
    if studies and studies[0].rows:
        h = np.array([r["h"] for r in studies[0].rows])
        first = studies[0].rows[0]
        e0 = min(first.get(c, np.inf) for c in columns)
        for p in slopes:
            ax.loglog(h, 0.5 * e0 * (h / h[0]) ** p, "k--", lw=0.8, alpha=0.6)
            ax.annotate(f"h^{p:g}", (h[-1], 0.5 * e0 * (h[-1] / h[0]) ** p), fontsize=8)
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("h (mean edge length)")
    ax.set_ylabel("relative error")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=110)
    plt.close(fig)


# -- built-in problems ---------------------------------------------------------------------


def _gmsh(shape: str) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    def mesh(size: float) -> tuple[np.ndarray, np.ndarray]:
        from qcfem.examples import gmsh_shapes

        return gmsh_shapes.surface(shape, size)

    return mesh


def _planar(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.column_stack([w.real, w.imag, np.zeros(len(x))])


#: ``f(z) = z + K conj(z) + C z^2`` of ``planar-lsqc``.
PLANAR_K, PLANAR_C = 0.3 + 0.1j, 0.15 - 0.1j


def planar_map(x: np.ndarray) -> np.ndarray:
    """``f(z) = z + k conj(z) + c z^2`` on the unit square (``mu = k / (1 + 2 c z)``)."""
    z = x[:, 0] + 1j * x[:, 1]
    return _planar(z + PLANAR_K * z.conj() + PLANAR_C * z * z, x)


#: ``h(theta, z) = z (1 + A cos theta) + B z^2`` of ``cylinder-lsqc``.
CYLINDER_A, CYLINDER_B = 0.3, 0.15


def cylinder_map(x: np.ndarray) -> np.ndarray:
    """``(theta, z) -> (theta, z (1 + a cos theta) + b z^2)`` on the cylinder of radius 1.

    In the conformal coordinate ``w = theta + i z`` of the cylinder it is
    ``g(w) = theta + i h(theta, z)`` with ``mu = (1 - h_z + i h_theta) /
    (1 + h_z + i h_theta)`` (non-constant, both components).  Points off the
    cylinder (the triangles' quadrature points) are first projected radially
    onto it.  The image lies on the same cylinder, with the same normal at
    ``f(x)`` as at ``x``: the case where the quaternionic Beltrami equation
    (Definition 3.3, with the source's normal) holds exactly for the map's own
    coefficient.
    """
    r = np.hypot(x[:, 0], x[:, 1])
    theta, z = np.arctan2(x[:, 1], x[:, 0]), x[:, 2]
    h = z * (1 + CYLINDER_A * np.cos(theta)) + CYLINDER_B * z * z
    return np.column_stack([x[:, 0] / r, x[:, 1] / r, h])


#: Height ratio of ``cylinder-stretch``: the top circle lifted from z = 2 to z = 2 A.
STRETCH = 1.5


def half_annulus_map(x: np.ndarray) -> np.ndarray:
    """The unit square onto the half annulus ``exp(log(3) y + i pi (1/2 - x))``.

    ``exp`` after an affine map: the Teichmüller map of its boundary values,
    ``|mu| = (pi - log 3) / (pi + log 3) = 0.4818`` (:func:`qcfem.examples.annular_sector_map`).
    """
    w = np.exp(np.log(3.0) * x[:, 1] + 1j * np.pi * (0.5 - x[:, 0]))
    return _planar(w, x)


def _stretch(x: np.ndarray) -> np.ndarray:
    return x * np.array([1.0, 1.0, STRETCH])


#: Built-in problems, by name.
PROBLEMS: dict[str, Problem] = {
    "planar-lsqc": Problem(
        "planar-lsqc",
        _gmsh("square"),
        planar_map,
        description="LSQC of f(z) = z + k conj(z) + c z^2 on the unit square "
        f"(k = {PLANAR_K}, c = {PLANAR_C}), mu = k / (1 + 2 c z)",
    ),
    "cylinder-lsqc": Problem(
        "cylinder-lsqc",
        _gmsh("cylinder"),
        cylinder_map,
        description="LSQC on the cylinder of radius 1 and height 2 of (theta, z) -> "
        f"(theta, z (1 + {CYLINDER_A} cos theta) + {CYLINDER_B} z^2)",
    ),
    "half-annulus": Problem(
        "half-annulus",
        _gmsh("square"),
        half_annulus_map,
        method="teichmuller",
        exact_mu_abs=(np.pi - np.log(3.0)) / (np.pi + np.log(3.0)),
        options={"anderson": 5, "max_iter": 400, "tol": 1e-3},
        description="Teichmüller map of the unit square onto the half annulus "
        "exp(log 3 y + i pi (1/2 - x)), exact |mu| 0.4818",
    ),
    "cylinder-stretch": Problem(
        "cylinder-stretch",
        _gmsh("cylinder"),
        _stretch,
        method="teichmuller",
        exact_mu_abs=(STRETCH - 1) / (STRETCH + 1),
        options={"max_iter": 400, "tol": 1e-3, "constraint": "normal"},
        description=f"Teichmüller map of the cylinder (height 2) with its top circle lifted "
        f"to height {2 * STRETCH:g}, under the normal constraint (the image stays on the "
        f"cylinder): the stretch z -> {STRETCH:g} z, exact |mu| "
        f"{(STRETCH - 1) / (STRETCH + 1):.4f}",
    ),
}
