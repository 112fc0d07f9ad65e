"""Pictures of maps: surfaces coloured by |mu| or by angle quality (pyvista,
off-screen, no VTK warnings) and histograms.

Needs the ``plot`` extra (pyvista, matplotlib).  Everything here works on
numpy arrays in input order on one process; call it on rank 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Pixels of the colour-bar column at the right of a picture (one bar per row).
BAR_WIDTH = 120

#: One row of a picture: ``(points, cells, values, title)`` per panel.
Panel = tuple[np.ndarray, np.ndarray, np.ndarray, str]


@dataclass(frozen=True)
class Row:
    """A row of panels coloured by one cell field, with its own colour bar.

    Attributes:
        panels: ``(points, cells, values, title)`` per panel.
        field: The field's name: the colour bar's title (``"|mu|"``).
        clim: Colour range of the row (default: the data range of its panels).
        cmap: Matplotlib colour map.
    """

    panels: list[Panel]
    field: str = "|mu|"
    clim: tuple[float, float] | None = None
    cmap: str = "viridis"


def _pyvista() -> Any:
    try:
        import pyvista
    except ImportError as exc:  # pragma: no cover
        from qcfem.errors import QcfemError

        raise QcfemError("pictures need pyvista: pip install 'qcfem[plot]'") from exc
    pyvista.OFF_SCREEN = True
    _silence_vtk()
    return pyvista


def _silence_vtk() -> None:
    """No VTK warnings on stderr: the pictures are drawn off-screen, so VTK's note that
    there is no X server (``bad X server connection``) and the like say nothing."""
    from vtkmodules.vtkCommonCore import vtkLogger, vtkObject

    vtkObject.GlobalWarningDisplayOff()  # vtkOutputWindow warnings
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)  # vtkLogger's WARN lines


def polydata(points: np.ndarray, cells: np.ndarray, cell_data: dict | None = None) -> Any:
    """A pyvista PolyData of a surface mesh, with optional cell data."""
    pv = _pyvista()
    faces = np.hstack([np.full((cells.shape[0], 1), cells.shape[1]), cells]).ravel()
    mesh = pv.PolyData(np.asarray(points, dtype=np.float64), faces)
    for name, values in (cell_data or {}).items():
        mesh.cell_data[name] = np.asarray(values)
    return mesh


def min_angles(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The smallest interior angle of each cell, in degrees (the remesh pictures' colour)."""
    from qcfem.geometry.metrics import interior_angles

    return np.degrees(interior_angles(points, cells)).min(axis=1)


def render_surfaces(
    path: str | os.PathLike,
    surfaces: list[Panel],
    *,
    scalar_name: str = "|mu|",
    clim: tuple[float, float] | None = None,
    window_size: tuple[int, int] | None = None,
    view: str = "iso",
    cmap: str = "viridis",
) -> None:
    """Render surfaces side by side, coloured by a cell field, to a PNG.

    One row of :func:`render_rows`: one camera for every panel, the colour
    bar (titled ``scalar_name``) in a column of its own at the right.

    Args:
        path: Output PNG file.
        surfaces: ``(points, cells, values, title)`` per panel.
        scalar_name: The field's name, the colour bar's title.
        clim: Colour range shared by all panels (default: the data range).
        window_size: Pixels; default 400 x 420 per panel and :data:`BAR_WIDTH`.
        view: ``"iso"`` or ``"xy"``.
        cmap: Matplotlib colour map.
    """
    row = Row(list(surfaces), scalar_name, clim, cmap)
    render_rows(path, [row], window_size=window_size, view=view)


def _clim(row: Row) -> tuple[float, float]:
    if row.clim is not None:
        return row.clim
    lo = min(float(np.min(v)) for _, _, v, _ in row.panels)
    hi = max(float(np.max(v)) for _, _, v, _ in row.panels)
    return lo, hi if hi > lo else lo + 1e-12


def vtk_text(text: str) -> str:
    """``text`` as VTK draws it: with matplotlib present VTK splits text into table cells
    at ``|`` (so ``|mu|`` would show as ``mu``); each ``|`` becomes mathtext's ``\\vert``."""
    return text.replace("|", r"$\vert$")


def _scalar_bar(plotter: Any, mapper: Any, field: str) -> None:
    """A vertical colour bar titled ``field`` filling the current (colour-bar) viewport
    (a title of several words one word a line, so that the column holds it)."""
    plotter.add_scalar_bar(
        title=vtk_text(field.replace(" ", "\n") if len(field) > 8 else field),
        mapper=mapper,
        vertical=True,
        position_x=0.1,
        position_y=0.12,
        width=0.3,
        height=0.72,
        n_labels=5,
        fmt="%.3g",
        title_font_size=16,
        label_font_size=13,
        color="black",
    )


def render_rows(
    path: str | os.PathLike,
    rows: list[Row],
    *,
    window_size: tuple[int, int] | None = None,
    view: str = "iso",
) -> None:
    """Render rows of panels, each row coloured by its own field, to a PNG.

    Every panel of the picture is seen by one camera, framing all surfaces
    (so that sizes and shapes compare); each row's colour bar, titled with its
    field's name, has a column of its own at the right, where it overlaps no mesh.

    Args:
        path: Output PNG file.
        rows: The rows, top to bottom; all with the same number of panels.
        window_size: Pixels; default 400 x 420 per panel and :data:`BAR_WIDTH`.
        view: ``"iso"`` or ``"xy"``.
    """
    pv = _pyvista()
    n = max(len(row.panels) for row in rows)
    size = window_size or (400 * n + BAR_WIDTH, 420 * len(rows))
    bar = min(BAR_WIDTH / size[0], 0.3)
    plotter = pv.Plotter(
        off_screen=True,
        shape=(len(rows), n + 1),
        col_weights=[(1.0 - bar) / n] * n + [bar],
        window_size=size,
        border=False,
    )
    for r, row in enumerate(rows):
        clim = _clim(row)
        actor = None
        for i, (points, cells, values, title) in enumerate(row.panels):
            plotter.subplot(r, i)
            actor = plotter.add_mesh(
                polydata(points, cells, {row.field: values}),
                scalars=row.field,
                clim=clim,
                cmap=row.cmap,
                show_edges=True,
                edge_color="#404040",
                line_width=0.3,
                show_scalar_bar=False,
            )
            plotter.add_text(vtk_text(title), font_size=10, color="black")
        assert actor is not None  # a row has panels
        plotter.subplot(r, n)
        _scalar_bar(plotter, actor.mapper, row.field)
    _one_camera(plotter, rows, n, view)
    plotter.screenshot(os.fspath(path))
    plotter.close()


def _one_camera(plotter: Any, rows: list[Row], n: int, view: str) -> None:
    """Frame the union of all surfaces in the first panel; every panel uses its camera."""
    allpoints = np.concatenate(
        [np.asarray(p, dtype=np.float64) for row in rows for p, _, _, _ in row.panels]
    )
    lo, hi = allpoints.min(axis=0), allpoints.max(axis=0)
    bounds = tuple(float(c) for pair in zip(lo, hi, strict=True) for c in pair)
    plotter.subplot(0, 0)
    plotter.view_xy(bounds=bounds) if view == "xy" else plotter.view_isometric(bounds=bounds)
    camera = plotter.renderer.camera
    for r in range(len(rows)):
        for i in range(n):
            plotter.subplot(r, i)
            plotter.renderer.camera = camera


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
