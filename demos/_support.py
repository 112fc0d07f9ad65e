"""Helpers the demos share: the summary line, ParaView files, frames of mu, history plots.

Not a demo itself (``tests/test_demos.py`` runs ``demo_*.py`` and
``convergence_*.py``).  Everything here works on numpy arrays on rank 0,
except :func:`summary`, which every rank may call (only rank 0 prints).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from mpi4py import MPI


def settings(demo_file: str) -> tuple[MPI.Comm, bool, Path, bool]:
    """``(comm, fast, output folder, pictures)`` from the demo environment variables.

    ``QCFEM_DEMO_FAST`` (quick mode), ``QCFEM_DEMO_OUTPUT`` (default
    ``demos/output``), ``QCFEM_DEMO_NO_PICTURES``.  The folder is created on rank 0.
    """
    comm = MPI.COMM_WORLD
    fast = bool(os.environ.get("QCFEM_DEMO_FAST"))
    out = Path(os.environ.get("QCFEM_DEMO_OUTPUT", Path(demo_file).parent / "output"))
    pictures = not os.environ.get("QCFEM_DEMO_NO_PICTURES")
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    return comm, fast, out, pictures


def summary(name: str, report: dict, comm: MPI.Comm = MPI.COMM_WORLD) -> None:
    """Print ``|mu|`` mean/max/std, folds, iterations and seconds of a report (rank 0)."""
    if comm.rank != 0:
        return
    iterations = report.get("iterations", 0)
    stop = report.get("stop_reason", "")
    print(
        f"{name:34s} |mu| mean {report['mu_abs_mean']:.4f} max {report['mu_abs_max']:.4f} "
        f"std {report['mu_abs_std']:.4f}  folds {report['folds']:4d}  iterations {iterations:4d}"
        f" {stop:10s} {report['seconds']:6.1f} s",
        flush=True,
    )


def write_map(
    path: str | os.PathLike,
    source: np.ndarray,
    image: np.ndarray,
    cells: np.ndarray,
    mu: np.ndarray,
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """The mapped mesh as ParaView ``.vtu`` with qcfem's fields (rank 0).

    Point data ``source`` and ``displacement``; cell data ``mu_re``, ``mu_im``,
    ``mu_abs``, ``K``, ``stretch`` (:func:`qcfem.post.output.map_fields`) and ``extra``.
    """
    from qcfem.mesh.io import write_surface
    from qcfem.post.output import map_fields

    point_data, cell_data = map_fields(source, image, cells, mu)
    cell_data.update(extra or {})
    write_surface(path, image, cells, cell_data=cell_data, point_data=point_data)


def mu_along(
    points: np.ndarray, cells: np.ndarray, mu: np.ndarray, direction: np.ndarray
) -> np.ndarray:
    """``mu`` relative to a smooth tangent field instead of each cell's first edge.

    qcfem gives ``mu`` relative to the edge from a cell's first to its second
    vertex, which jumps from cell to cell.  Relative to the direction ``d``
    (the tangential part of ``direction``, one 3-vector or one per cell) at
    the angle ``theta`` from that edge (Lemma 3.4), it is
    ``exp(-2 i theta) mu``: this makes ``mu^1 = Re mu`` and ``mu^2 = Im mu``
    worth a picture.  Angles are the source cells' own (exact for the native
    structure; an approximation for ideal structures).

    Args:
        points: ``(n, 3)`` source vertices.
        cells: ``(m, 3)`` triangles.
        mu: ``(m,)`` complex, relative to the first edges.
        direction: ``(3,)`` or ``(m, 3)``.
    """
    p = points[cells]
    e1 = p[:, 1] - p[:, 0]
    n = np.cross(e1, p[:, 2] - p[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = np.broadcast_to(np.asarray(direction, dtype=float), e1.shape)
    d = d - np.einsum("ij,ij->i", d, n)[:, None] * n
    theta = np.arctan2(np.einsum("ij,ij->i", np.cross(e1, d), n), np.einsum("ij,ij->i", e1, d))
    return np.exp(-2j * theta) * mu


def cell_laplacian(cells: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Graph Laplacian over the cells' edge neighbours: ``sum_S (u_S - u_T)`` per cell ``T``."""
    m = cells.shape[0]
    edges = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(m), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o = edges[order], owner[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    a, b = o[:-1][same], o[1:][same]
    out = np.zeros(m)
    np.add.at(out, a, values[b] - values[a])
    np.add.at(out, b, values[a] - values[b])
    return out


def history_plot(path: str | os.PathLike, runs: list[tuple[str, list[dict]]], title: str) -> None:
    """Fig. 22's plots: ``|mu|`` max and mean (left) and QC (right) per iteration.

    Args:
        path: Output PNG.
        runs: ``(label, history)`` with the report's per-iteration records.
        title: Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
    for i, (label, history) in enumerate(runs):
        k = np.array([h["iteration"] for h in history])
        colour = f"C{i}"
        left.plot(k, [h["mu_abs_max"] for h in history], "-", color=colour, label=f"{label} max")
        left.plot(k, [h["mu_abs_mean"] for h in history], "--", color=colour, label="mean")
        right.semilogy(k, [h["qc"] for h in history], color=colour, label=label)
    left.set_xlabel("iteration")
    left.set_ylabel("|mu|")
    left.legend(fontsize=7, ncol=2)
    right.set_xlabel("iteration")
    right.set_ylabel("QC_mu(f)")
    right.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=110)
    plt.close(fig)


def remesh_picture(
    path: str | os.PathLike,
    panels: list[tuple[np.ndarray, np.ndarray, np.ndarray, str]],
    mu_clim: tuple[float, float] | None = None,
) -> None:
    """A remesh picture as ``qcfem remesh --picture`` draws it (rank 0).

    Angle quality first (the smallest angle of each cell,
    :func:`qcfem.post.plot.min_angles`: did the cells get better?), the
    ``|mu|`` view second, one camera for both rows.

    Args:
        path: Output PNG.
        panels: ``(points, cells, mu, title)`` per column (input first).
        mu_clim: Colour range of the ``|mu|`` row (default: its data range).
    """
    from qcfem.post import plot

    quality = [(p, c, plot.min_angles(p, c), title) for p, c, _, title in panels]
    mu = [(p, c, np.abs(m), title) for p, c, m, title in panels]
    plot.render_rows(
        path,
        [
            plot.Row(quality, "min angle (deg)", cmap="RdYlGn"),
            plot.Row(mu, "|mu|", clim=mu_clim),
        ],
    )
