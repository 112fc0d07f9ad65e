"""Pictures of maps: surfaces coloured by |mu| (pyvista, off-screen) and histograms.

Needs the ``plot`` extra (pyvista, matplotlib).  Everything here works on
numpy arrays in input order on one process; call it on rank 0.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np


def _pyvista() -> Any:
    try:
        import pyvista
    except ImportError as exc:  # pragma: no cover
        from qcfem.errors import QcfemError

        raise QcfemError("pictures need pyvista: pip install 'qcfem[plot]'") from exc
    pyvista.OFF_SCREEN = True
    return pyvista


def polydata(points: np.ndarray, cells: np.ndarray, cell_data: dict | None = None) -> Any:
    """A pyvista PolyData of a surface mesh, with optional cell data."""
    pv = _pyvista()
    faces = np.hstack([np.full((cells.shape[0], 1), cells.shape[1]), cells]).ravel()
    mesh = pv.PolyData(np.asarray(points, dtype=np.float64), faces)
    for name, values in (cell_data or {}).items():
        mesh.cell_data[name] = np.asarray(values)
    return mesh


def render_surfaces(
    path: str | os.PathLike,
    surfaces: list[tuple[np.ndarray, np.ndarray, np.ndarray, str]],
    *,
    scalar_name: str = "|mu|",
    clim: tuple[float, float] | None = None,
    window_size: tuple[int, int] | None = None,
    view: str = "iso",
    cmap: str = "viridis",
) -> None:
    """Render surfaces side by side, coloured by a cell field, to a PNG.

    Args:
        path: Output PNG file.
        surfaces: ``(points, cells, values, title)`` per panel.
        scalar_name: Colour bar title.
        clim: Colour range shared by all panels (default: the data range).
        window_size: Pixels; default 400 x 400 per panel.
        view: ``"iso"`` or ``"xy"``.
        cmap: Matplotlib colour map.
    """
    pv = _pyvista()
    n = len(surfaces)
    if clim is None:
        lo = min(float(np.min(v)) for _, _, v, _ in surfaces)
        hi = max(float(np.max(v)) for _, _, v, _ in surfaces)
        clim = (lo, hi if hi > lo else lo + 1e-12)
    plotter = pv.Plotter(off_screen=True, shape=(1, n), window_size=window_size or (400 * n, 420))
    for i, (points, cells, values, title) in enumerate(surfaces):
        plotter.subplot(0, i)
        mesh = polydata(points, cells, {scalar_name: values})
        plotter.add_mesh(
            mesh,
            scalars=scalar_name,
            clim=clim,
            cmap=cmap,
            show_edges=True,
            edge_color="#404040",
            line_width=0.3,
            show_scalar_bar=i == n - 1,
            scalar_bar_args={"title": scalar_name, "vertical": True, "position_x": 0.85},
        )
        plotter.add_text(title, font_size=10)
    # One camera for all panels, framing the union of all surfaces.
    allpoints = np.concatenate([np.asarray(p, dtype=np.float64) for p, _, _, _ in surfaces])
    corner_lo, corner_hi = allpoints.min(axis=0), allpoints.max(axis=0)
    bounds = tuple(float(c) for pair in zip(corner_lo, corner_hi, strict=True) for c in pair)
    for i in range(n):
        plotter.subplot(0, i)
        plotter.view_xy(bounds=bounds) if view == "xy" else plotter.view_isometric(bounds=bounds)
    plotter.screenshot(os.fspath(path))
    plotter.close()


def _mu_panel(ax: Any, series: list[tuple[np.ndarray, str]], bins: int, title: str) -> None:
    """|mu| histograms of ``series`` on one axis (percentage of cells per bin)."""
    hi = max(float(np.max(np.abs(v))) for v, _ in series)
    edges = np.linspace(0.0, max(hi, 1e-3) * 1.02, bins + 1)
    for values, label in series:
        a = np.abs(values)
        ax.hist(a, bins=edges, weights=np.full(a.size, 100.0 / a.size), alpha=0.6, label=label)
    ax.set_xlabel("|mu|")
    ax.set_ylabel("% of cells")
    ax.set_title(title)
    ax.legend()


def mu_histogram(
    path: str | os.PathLike,
    series: list[tuple[np.ndarray, str]],
    *,
    bins: int = 50,
    title: str = "|mu| per cell",
) -> None:
    """Histogram of |mu| (percentage of cells per bin), as in the paper's figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    _mu_panel(ax, series, bins, title)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=120)
    plt.close(fig)


def remesh_histograms(
    path: str | os.PathLike,
    mu: list[tuple[np.ndarray, str]],
    angles: list[tuple[np.ndarray, str]],
    *,
    bins: int = 50,
) -> None:
    """|mu| per cell and interior angles, input against output (paper Fig. 1, bottom).

    Args:
        path: PNG to write.
        mu: ``(coefficients, label)`` per series: the input's own and the
            result's ``mu`` against the same reference structure.
        angles: ``(angles in degrees, label)`` per series; 30 degrees is marked.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.5))
    _mu_panel(left, mu, bins, "|mu| per cell")
    top = max(float(np.max(v)) for v, _ in angles)
    edges = np.linspace(0.0, max(top, 90.0) * 1.01, bins + 1)
    for values, label in angles:
        a = np.asarray(values).ravel()
        right.hist(a, bins=edges, weights=np.full(a.size, 100.0 / a.size), alpha=0.6, label=label)
    right.axvline(30.0, color="k", lw=0.8, ls="--")
    right.set_xlabel("interior angle (degrees)")
    right.set_ylabel("% of angles")
    right.set_title("angles (30 degrees dashed)")
    right.legend()
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=120)
    plt.close(fig)
