"""Point and cell data of a computed map, for ParaView and for sidecar files.

:func:`map_fields` gives, for a source mesh and its image (same vertices and
cells), the arrays ``qcfem map`` writes with the mapped mesh:

* point data ``source`` (the source positions) and ``displacement`` (image
  minus source): in ParaView, *Warp By Vector* with ``displacement`` and scale
  factor ``-1`` takes the result back onto the source, or start from the source
  with ``source`` as coordinates;
* cell data ``mu_re``, ``mu_im`` (the Beltrami coefficient relative to the
  edge from the cell's first to its second vertex, as listed in the input),
  ``mu_abs`` = ``|mu|``, ``K`` = ``(1 + |mu|) / |1 - |mu||`` (the dilatation:
  the ratio of the largest to the smallest stretch of the map on the cell),
  and ``stretch``, a frame-free 3-vector per cell along the direction of
  maximal stretch (:func:`stretch_vectors`);
* cell data of the image's cell shapes (:func:`shape_fields`): ``min_angle``
  and ``max_angle``, the smallest and largest corner angle of each cell in
  degrees, and ``quality``, 1 for an ideal cell and 0 for a degenerate one
  (the radius ratio ``2 r / R`` of a triangle, the shape metric of a
  quadrilateral: :func:`qcfem.geometry.metrics.shape_quality`).  In ParaView,
  *Threshold* on ``min_angle`` (e.g. below 10) finds the slivers.

:func:`write_map` writes a map's mesh with these fields (and, for a format
that holds no data, a sidecar ``.npz``): what ``qcfem map`` and ``qcfem
remesh`` write, and :meth:`qcfem.MapResult.save` and
:meth:`qcfem.RemeshResult.save`.  Nothing here needs dolfinx or MPI.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = [
    "dilatation",
    "input_cells",
    "map_fields",
    "shape_fields",
    "sidecar_path",
    "stretch_vectors",
    "write_map",
]


def sidecar_path(output: str | os.PathLike[str]) -> Path:
    """The ``.npz`` written next to an output mesh whose format holds no cell data.

    ``x.off`` -> ``x.npz``: arrays ``mu`` (complex), the cell data ``mu_re``,
    ``mu_im``, ``mu_abs``, ``K``, ``stretch``, ``min_angle``, ``max_angle``,
    ``quality`` and the point data ``source``, ``displacement`` of
    :func:`map_fields`.
    """
    return Path(output).with_suffix(".npz")


def input_cells(cells: np.ndarray, flipped: np.ndarray | None) -> np.ndarray:
    """The cells as the input listed them, from validated cells and their ``flipped`` mask.

    A flipped triangle ``(a, b, c)`` is ``(b, a, c)`` and a quadrilateral
    ``(a, b, c, d)`` is ``(b, a, d, c)`` (:class:`qcfem.mesh.validate.ValidSurface`):
    the same swap undoes it.
    """
    if flipped is None or not np.any(flipped):
        return cells
    order = [1, 0, 2] if cells.shape[1] == 3 else [1, 0, 3, 2]
    out = cells.copy()
    out[flipped] = cells[flipped][:, order]
    return out


def write_map(
    path: str | os.PathLike[str],
    source: np.ndarray,
    image: np.ndarray,
    cells: np.ndarray,
    mu: np.ndarray,
) -> list[Path]:
    """Write the mapped mesh ``image`` with the fields of :func:`map_fields`, atomically.

    For a format that holds no data (OFF, OBJ, PLY, STL) the fields and ``mu``
    go to :func:`sidecar_path`.  Each file is complete or not there.

    Returns:
        The files written.

    Raises:
        MeshError: The mesh could not be written (nothing is left behind).
        InputError: The sidecar could not be written (the mesh is removed again).
    """
    from qcfem.errors import InputError
    from qcfem.mesh.io import atomic_write, holds_data, write_surface

    point_data, cell_data = map_fields(source, image, cells, mu)
    write_surface(path, image, cells, cell_data=cell_data, point_data=point_data)
    written = [Path(path)]
    if holds_data(path):
        return written
    arrays = {"mu": np.asarray(mu, dtype=np.complex128), **cell_data, **point_data}

    def dump(tmp: Path) -> None:
        with open(tmp, "wb") as stream:
            np.savez(stream, **arrays)  # type: ignore[arg-type]

    try:
        atomic_write(sidecar_path(path), dump)
    except BaseException as exc:
        Path(path).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise InputError(f"could not write {sidecar_path(path)}: {exc}") from None
        raise
    return [*written, sidecar_path(path)]


def dilatation(mu: np.ndarray) -> np.ndarray:
    """The dilatation ``K = (1 + |mu|) / |1 - |mu||`` of a Beltrami coefficient.

    ``K >= 1``; ``K = 1`` for a conformal cell.  A cell whose image is folded
    (orientation reversed, ``|mu| > 1``) gets the dilatation of its
    anticonformal part; ``|mu| = 1`` (a degenerate image) gives ``inf``.

    Args:
        mu: Complex Beltrami coefficients (any shape).
    """
    a = np.abs(np.asarray(mu))
    with np.errstate(divide="ignore"):
        return (1.0 + a) / np.abs(1.0 - a)


def _cell_tangents(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two tangent vectors of every cell: the derivatives along its local coordinates.

    Triangles ``(a, b, c)``: ``b - a`` and ``c - a`` (exact for a P1 map).
    Quadrilaterals listed cyclically ``(a, b, c, d)``: the derivatives of the
    bilinear map at the cell centre, ``(b - a + c - d) / 2`` and
    ``(d - a + c - b) / 2``.
    """
    p = points[cells]
    if cells.shape[1] == 3:
        return p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    a, b, c, d = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    return 0.5 * (b - a + c - d), 0.5 * (d - a + c - b)


def stretch_vectors(source: np.ndarray, image: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The direction of maximal stretch of the map on each cell, scaled by the stretch.

    On a cell with source tangents ``e1, e2`` and image tangents ``f1, f2``
    (:func:`_cell_tangents`; the edge vectors from the first vertex of a
    triangle), the map's derivative is the linear map ``D`` from the source
    tangent plane to R^3 with ``D e1 = f1``, ``D e2 = f2``.  Its largest
    singular value ``s1`` is the largest factor by which the map stretches a
    tangent vector, and its right singular vector ``v`` the source direction
    stretched by ``s1``.  The result is ``s1 v`` as a 3-vector in the source's
    tangent plane: frame-free (it does not depend on which vertex a cell lists
    first).  ``v`` and ``-v`` are the same direction; the sign is chosen so
    that ``v . e1 >= 0``.  ``s1 / s2`` is the dilatation of the map relative to
    the source's own angles (``K`` when ``mu`` is relative to the native
    structure).

    Args:
        source: ``(n, 3)`` source positions.
        image: ``(n, 3)`` mapped positions.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals.

    Returns:
        ``(m, 3)``; zero rows for degenerate source cells.
    """
    e1, e2 = _cell_tangents(np.asarray(source, dtype=np.float64), cells)
    f1, f2 = _cell_tangents(np.asarray(image, dtype=np.float64), cells)
    normal = np.cross(e1, e2)
    len1, area2 = np.linalg.norm(e1, axis=1), np.linalg.norm(normal, axis=1)
    ok = (len1 > 0) & (area2 > 0)
    t1 = e1 / np.where(ok, len1, 1.0)[:, None]
    t2 = np.cross(normal / np.where(ok, area2, 1.0)[:, None], t1)
    # E: the source tangents in the orthonormal frame (t1, t2); D = F E^-1 there
    E = np.zeros((len(cells), 2, 2))
    E[:, 0, 0] = len1
    E[:, 0, 1] = np.einsum("ij,ij->i", e2, t1)
    E[:, 1, 1] = np.einsum("ij,ij->i", e2, t2)
    E[~ok] = np.eye(2)
    F = np.stack([f1, f2], axis=2)  # (m, 3, 2)
    D = F @ np.linalg.inv(E)
    _, s, vt = np.linalg.svd(D)
    v = vt[:, 0, :]  # right singular vector of s[:, 0], in the (t1, t2) frame
    v = np.where(v[:, :1] < 0, -v, v)  # v . e1 >= 0 (v's t1 component)
    out = s[:, :1] * (v[:, :1] * t1 + v[:, 1:] * t2)
    out[~ok] = 0.0
    return out


def shape_fields(points: np.ndarray, cells: np.ndarray) -> dict[str, np.ndarray]:
    """The cell shapes of a mesh, named as ``qcfem map`` and ``qcfem remesh`` write them.

    Args:
        points: ``(n, 3)`` positions.
        cells: ``(m, 3)`` triangles or ``(m, 4)`` quadrilaterals listed cyclically.

    Returns:
        ``min_angle``, ``max_angle`` (degrees,
        :func:`qcfem.geometry.metrics.cell_angle_range`) and ``quality``
        (:func:`qcfem.geometry.metrics.shape_quality`), each ``(m,)``.
    """
    from qcfem.geometry.metrics import cell_angle_range, shape_quality

    points = np.asarray(points, dtype=np.float64)
    smallest, largest = cell_angle_range(points, cells)
    return {"min_angle": smallest, "max_angle": largest, "quality": shape_quality(points, cells)}


def map_fields(
    source: np.ndarray, image: np.ndarray, cells: np.ndarray, mu: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Point and cell data of a map, named as ``qcfem map`` writes them.

    Args:
        source: ``(n, 3)`` source positions.
        image: ``(n, 3)`` mapped positions (same vertices).
        cells: ``(m, 3)`` or ``(m, 4)`` cells.
        mu: ``(m,)`` complex Beltrami coefficient per cell.

    Returns:
        ``(point_data, cell_data)``: ``source``, ``displacement``; ``mu_re``,
        ``mu_im``, ``mu_abs``, ``K``, ``stretch`` and the image's
        ``min_angle``, ``max_angle``, ``quality`` (:func:`shape_fields`; see
        the module docstring).
    """
    source = np.asarray(source, dtype=np.float64)
    image = np.asarray(image, dtype=np.float64)
    mu = np.asarray(mu, dtype=np.complex128)
    point_data = {"source": source, "displacement": image - source}
    cell_data = {
        "mu_re": mu.real,
        "mu_im": mu.imag,
        "mu_abs": np.abs(mu),
        "K": dilatation(mu),
        "stretch": stretch_vectors(source, image, cells),
        **shape_fields(image, cells),
    }
    return point_data, cell_data
