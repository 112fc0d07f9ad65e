"""Built-in example surfaces as numpy arrays ``(points, cells)``.

Structured triangulations of a rectangle, a cylinder, a torus and an
icosphere, for tests, demos and benchmarks.  Every surface is consistently
oriented (normals: +z for the rectangle, outward otherwise).
"""

from __future__ import annotations

import numpy as np


def _grid_cells(nx: int, ny: int, periodic_x: bool = False, periodic_y: bool = False) -> np.ndarray:
    """Triangles of an ``nx`` by ``ny`` grid of quads, each split along a diagonal.

    Vertex ``(i, j)`` has index ``j * px + i`` with ``px = nx`` if periodic in x,
    ``nx + 1`` otherwise (likewise in y).  Diagonals alternate for symmetry.
    """
    px = nx if periodic_x else nx + 1
    py = ny if periodic_y else ny + 1
    i, j = (g.ravel() for g in np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy"))

    def idx(ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
        return (jj % py) * px + (ii % px)

    v00, v10, v01, v11 = idx(i, j), idx(i + 1, j), idx(i, j + 1), idx(i + 1, j + 1)
    flip = (i + j) % 2 == 1
    t1 = np.where(flip[:, None], np.stack([v00, v10, v01], 1), np.stack([v00, v10, v11], 1))
    t2 = np.where(flip[:, None], np.stack([v10, v11, v01], 1), np.stack([v00, v11, v01], 1))
    return np.concatenate([t1, t2]).astype(np.int64)


def rectangle(
    nx: int = 16,
    ny: int = 16,
    width: float = 1.0,
    height: float = 1.0,
    *,
    perturb: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated rectangle ``[0, width] x [0, height]`` in the plane z = 0.

    Args:
        nx, ny: Number of grid intervals.
        width, height: Size.
        perturb: Interior vertices move by up to ``perturb`` times the grid
            spacing in each direction (uniform random, reproducible).
        seed: Random seed for ``perturb``.
    """
    x, y = np.meshgrid(np.linspace(0, width, nx + 1), np.linspace(0, height, ny + 1))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    if perturb:
        rng = np.random.default_rng(seed)
        interior = (
            (points[:, 0] > 0)
            & (points[:, 0] < width)
            & (points[:, 1] > 0)
            & (points[:, 1] < height)
        )
        h = np.array([width / nx, height / ny])
        points[interior, :2] += perturb * h * rng.uniform(-1, 1, (interior.sum(), 2))
    return points, _grid_cells(nx, ny)


def cylinder(
    n_around: int = 32,
    n_along: int = 8,
    radius: float = 1.0,
    length: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Open round cylinder of axis z from z = 0 to z = length, outward normals."""
    t = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0, length, n_along + 1)
    T, Z = np.meshgrid(t, z)
    points = np.stack([radius * np.cos(T).ravel(), radius * np.sin(T).ravel(), Z.ravel()], axis=1)
    return points, _grid_cells(n_around, n_along, periodic_x=True)


def torus(
    n_major: int = 32,
    n_minor: int = 16,
    major: float = 1.0,
    minor: float = 0.4,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed torus of revolution about z, outward normals."""
    u = np.linspace(0, 2 * np.pi, n_major, endpoint=False)
    v = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)
    U, W = np.meshgrid(u, v)
    r = major + minor * np.cos(W)
    points = np.stack(
        [(r * np.cos(U)).ravel(), (r * np.sin(U)).ravel(), (minor * np.sin(W)).ravel()], 1
    )
    return points, _grid_cells(n_major, n_minor, periodic_x=True, periodic_y=True)


def midpoint_subdivision(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle into four, with new vertices at the edge midpoints (same orientation).

    The new cells keep their parent's angles; the vertices are the old ones
    followed by one per edge.
    """
    edges = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), 1)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    mid = points.shape[0] + inverse.reshape(3, -1).T  # midpoints of edges 01, 12, 20
    points = np.concatenate([points, 0.5 * (points[unique[:, 0]] + points[unique[:, 1]])])
    a, b, c = cells.T
    ab, bc, ca = mid.T
    cells = np.concatenate(
        [np.stack(t, 1) for t in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))]
    )
    return points, cells


def icosphere(subdivisions: int = 3, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Sphere from a subdivided icosahedron, outward normals."""
    p = (1 + 5**0.5) / 2
    points = np.array(
        [
            [-1, p, 0],
            [1, p, 0],
            [-1, -p, 0],
            [1, -p, 0],
            [0, -1, p],
            [0, 1, p],
            [0, -1, -p],
            [0, 1, -p],
            [p, 0, -1],
            [p, 0, 1],
            [-p, 0, -1],
            [-p, 0, 1],
        ],
        dtype=float,
    )
    cells = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ],
        dtype=np.int64,
    )
    for _ in range(subdivisions):
        points, cells = midpoint_subdivision(points, cells)
    points = radius * points / np.linalg.norm(points, axis=1, keepdims=True)
    return points, cells


def box(
    n: int = 8, size: tuple[float, float, float] = (1.0, 1.0, 1.0), *, quads: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The closed surface of the box ``[0, size]``, each face an ``n`` by ``n`` grid of
    split squares (``quads``: of squares), normals outward: a CAD-like mesh with 12
    sharp edges (creases, :mod:`qcfem.geometry.creases`) and 8 corners."""
    lattice = np.stack(np.meshgrid(*(np.arange(n + 1),) * 3, indexing="ij"), axis=-1)
    on = np.any((lattice == 0) | (lattice == n), axis=-1)
    index = np.full(on.shape, -1, dtype=np.int64)
    index[on] = np.arange(int(on.sum()))
    points = lattice[on].astype(np.float64) / n * np.asarray(size, dtype=np.float64)
    faces = []
    grid = _grid_cells(n, n)
    if quads:
        i, j = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(n), indexing="xy"))
        v0 = j * (n + 1) + i
        grid = np.stack([v0, v0 + 1, v0 + n + 2, v0 + n + 1], axis=1)
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3  # u x v = +e_axis
        for side in (0, n):
            ij = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="xy"), -1)
            at = np.zeros((n + 1, n + 1, 3), dtype=np.int64)
            at[..., u], at[..., v], at[..., axis] = ij[..., 0], ij[..., 1], side
            ids = index[at[..., 0], at[..., 1], at[..., 2]].ravel()
            cells = ids[grid]
            faces.append(cells if side == n else cells[:, ::-1])
    return points, np.concatenate(faces)
