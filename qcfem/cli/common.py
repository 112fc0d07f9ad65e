"""What ``qcfem map`` and ``qcfem remesh`` share once they run: the progress of
the QC Iteration, the distributed surface, and the checked, atomic outputs
(mesh, ``.npz`` sidecar, JSON report, pictures).

Functions that read or write files run on rank 0
(:func:`qcfem.parallel.run_on_root`); their errors are
:class:`~qcfem.errors.InputError` with one line that names the option.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from qcfem.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

    from qcfem.iteration.qc import IterationRecord
    from qcfem.mesh.io import SurfaceData
    from qcfem.mesh.surface import SurfaceMesh

__all__ = [
    "Progress",
    "check_outputs",
    "load_npy",
    "sidecar_path",
    "surface",
    "write_json",
    "write_outputs",
]

log = logging.getLogger("qcfem")


class Progress:
    """Progress of the QC Iteration on rank 0: iteration, QC, |mu| max/mean, folds.

    A tqdm bar on a terminal, started by the first iteration (so input errors
    are not preceded by an empty bar); one log line every ``every`` iterations
    when stderr is not a terminal (no carriage-return updates in log files).
    """

    def __init__(self, total: int, enabled: bool, every: int = 10) -> None:
        self.total, self.enabled, self.every = total, enabled, every
        self.bar: Any = None

    def __call__(self, record: IterationRecord) -> None:
        if not self.enabled:
            return
        figures = {
            "QC": f"{record.qc:.3e}",
            "mu_max": f"{record.mu_abs_max:.4f}",
            "mu_mean": f"{record.mu_abs_mean:.4f}",
            "folds": record.folds,
        }
        if not sys.stderr.isatty():
            if record.iteration % self.every == 0:
                text = " ".join(f"{k} {v}" for k, v in figures.items())
                log.info("QC iteration %d: %s", record.iteration, text)
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc="QC iteration", unit="it", file=sys.stderr)
        self.bar.set_postfix(**figures)
        self.bar.update(1)

    def close(self) -> None:
        """Close the bar, if one was started."""
        if self.bar is not None:
            self.bar.close()


def surface(args: argparse.Namespace, data: SurfaceData | None, comm: MPI.Comm) -> SurfaceMesh:
    """The distributed surface of the mesh read on rank 0 (``data``, ``None`` elsewhere)."""
    from qcfem.mesh.surface import create_surface_mesh

    return create_surface_mesh(
        data.points if data else None,
        data.cells if data else None,
        comm,
        name=os.path.basename(args.source),
    )


def load_npy(path: str, option: str) -> np.ndarray:
    """The array of the ``.npy`` file given to ``option``.

    Raises:
        InputError: The file cannot be read as a ``.npy`` array.
    """
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{option} {path}: cannot read a .npy array ({exc})") from exc


def sidecar_path(output: str | os.PathLike[str]) -> Path:
    """The ``.npz`` written next to an output mesh whose format holds no cell data.

    ``x.off`` -> ``x.npz``: arrays ``mu`` (complex), the cell data ``mu_re``,
    ``mu_im``, ``mu_abs``, ``K``, ``stretch`` and the point data ``source``,
    ``displacement`` of :func:`qcfem.post.output.map_fields`.
    """
    return Path(output).with_suffix(".npz")


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write an ``.npz`` of ``arrays`` atomically."""
    from qcfem.mesh.io import atomic_write

    def dump(tmp: Path) -> None:
        with open(tmp, "wb") as stream:
            np.savez(stream, **arrays)  # type: ignore[arg-type]

    try:
        atomic_write(path, dump)
    except OSError as exc:
        raise InputError(f"could not write {path}: {exc}") from None


def check_outputs(args: argparse.Namespace) -> None:
    """Fail before computing when an output cannot be written (rank 0).

    Raises:
        InputError: The folder of ``-o``, ``--report``, ``--picture``,
            ``--histogram`` or ``--history-file`` does not exist or is not writable.
    """
    from qcfem.mesh.io import holds_data

    if not holds_data(args.output):
        log.warning(
            "-o %s: %s files hold no cell data; mu, |mu|, K and the other arrays go to %s "
            "(use .vtu, .vtk, .xdmf or .msh to have them in the mesh file)",
            args.output,
            Path(args.output).suffix[1:].upper(),
            sidecar_path(args.output),
        )
    outputs = [("-o", args.output), ("--report", args.report)]
    outputs += [("--picture", args.picture), ("--histogram", args.histogram)]
    outputs += [("--history-file", getattr(args, "history_file", None))]
    for option, path in outputs:
        if path is None:
            continue
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise InputError(f"{option} {path}: the folder {folder} does not exist")
        if not os.access(folder, os.W_OK):
            raise InputError(f"{option} {path}: the folder {folder} is not writable")


def write_json(path: str, data: dict[str, Any]) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    from qcfem.mesh.io import atomic_write

    def dump(tmp: Path) -> None:
        tmp.write_text(json.dumps(data, indent=2) + "\n")

    try:
        atomic_write(Path(path), dump)
    except OSError as exc:
        raise InputError(f"could not write the report {path}: {exc}") from None


def write_outputs(
    args: argparse.Namespace,
    data: SurfaceData,
    result: Any,
    report: dict[str, Any],
    source_mu: np.ndarray | None,
) -> None:
    """The mapped mesh (with its sidecar), the report and the pictures (rank 0).

    ``result`` has ``points`` and ``mu`` (a map's or a remesh's result).
    """
    from qcfem.mesh.io import holds_data, write_surface
    from qcfem.post.output import map_fields

    point_data, cell_data = map_fields(data.points, result.points, data.cells, result.mu)
    write_surface(
        args.output, result.points, data.cells, cell_data=cell_data, point_data=point_data
    )
    if not holds_data(args.output):
        _write_npz(sidecar_path(args.output), {"mu": result.mu, **cell_data, **point_data})
    if args.report:
        write_json(args.report, report)
    if args.picture or args.histogram:
        _pictures(args, data, result, source_mu)


def _pictures(
    args: argparse.Namespace, data: SurfaceData, result: Any, source_mu: np.ndarray | None
) -> None:
    """The --picture and --histogram PNGs (rank 0)."""
    from qcfem.post import plot

    name = os.path.basename(args.output)
    if args.picture:
        assert source_mu is not None  # computed whenever a picture is asked for
        plot.render_surfaces(
            args.picture,
            [
                (data.points, data.cells, np.abs(source_mu), os.path.basename(args.source)),
                (result.points, data.cells, np.abs(result.mu), name),
            ],
        )
    if args.histogram:
        series = [(result.mu, name)]
        if source_mu is not None:
            series.insert(0, (source_mu, os.path.basename(args.source)))
        if args.command == "remesh":  # and the angles, input against output
            from qcfem.geometry.metrics import interior_angles

            angles = [
                (np.degrees(interior_angles(data.points, data.cells)), series[0][1]),
                (np.degrees(interior_angles(result.points, data.cells)), name),
            ]
            plot.remesh_histograms(args.histogram, series, angles)
        else:
            plot.mu_histogram(args.histogram, series)
