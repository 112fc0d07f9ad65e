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
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from qcfem.errors import InputError
from qcfem.post.output import sidecar_path

if TYPE_CHECKING:  # pragma: no cover
    from mpi4py import MPI

    from qcfem.iteration.qc import IterationRecord
    from qcfem.mesh.io import SurfaceData
    from qcfem.mesh.surface import SurfaceMesh

__all__ = [
    "Progress",
    "check_outputs",
    "load_npy",
    "output_paths",
    "sidecar_path",
    "surface",
    "input_arrays",
    "write_json",
    "write_outputs",
]

log = logging.getLogger("qcfem")


class Progress:
    """Progress of the QC Iteration on rank 0: iteration, QC, |mu| max/mean, folds.

    A tqdm bar on a terminal, started by the first iteration (so input errors
    are not preceded by an empty bar); one log line every ``every`` iterations
    when stderr is not a terminal (no carriage-return updates in log files).

    A computation of several QC Iterations (``qcfem remesh``: one per blend
    weight and start) calls :meth:`begin` with each one's label: a new bar
    described by it, or log lines prefixed by it.
    """

    def __init__(self, total: int, enabled: bool, every: int = 10) -> None:
        self.total, self.enabled, self.every = total, enabled, every
        self.bar: Any = None
        self.label: str | None = None

    def begin(self, label: str) -> None:
        """Start the progress of the next QC Iteration, described by ``label`` (e.g.
        ``"valence*0.5+native*0.5, from the input"``).

        Closes the current bar; the next iteration starts a bar titled ``label``.
        In log mode, logs ``"label: started"`` and prefixes the iteration lines
        with ``"label: "``.
        """
        self.close()
        self.label = label
        if self.enabled and not sys.stderr.isatty():
            log.info("%s: started", label)

    def __call__(self, record: IterationRecord) -> None:
        if not self.enabled:
            return
        energy = getattr(record, "energy", None)  # QC / E is scale-free
        name, qc = ("QC/E", record.qc / energy) if energy else ("QC", record.qc)
        figures = {
            name: f"{qc:.3e}",
            "mu_max": f"{record.mu_abs_max:.4f}",
            "mu_mean": f"{record.mu_abs_mean:.4f}",
            "folds": record.folds,
        }
        if not sys.stderr.isatty():
            if record.iteration % self.every == 0:
                text = " ".join(f"{k} {v}" for k, v in figures.items())
                prefix = "" if self.label is None else f"{self.label}: "
                log.info("%sQC iteration %d: %s", prefix, record.iteration, text)
            return
        if self.bar is None:
            from tqdm import tqdm

            desc = "QC iteration" if self.label is None else self.label
            self.bar = tqdm(total=self.total, desc=desc, unit="it", file=sys.stderr)
        self.bar.set_postfix(**figures)
        self.bar.update(1)

    def close(self) -> None:
        """Close the bar, if one was started (the next iteration starts a new one)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None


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
    magic = np.lib.format.MAGIC_PREFIX
    try:
        with open(path, "rb") as stream:
            head = stream.read(len(magic))
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot read it ({exc.strerror})") from None
    if head != magic:
        what = "it is empty" if not head else "it does not start as a .npy file does"
        raise InputError(f"{option} {path}: expected a .npy file (written by numpy.save); {what}")
    try:
        return np.load(path, allow_pickle=False)
    except ValueError as exc:
        if "pickle" in str(exc):  # object arrays: numpy's advice would be unsafe
            raise InputError(
                f"{option} {path}: expected a .npy file of numbers or booleans; it holds "
                "Python objects, which qcfem does not load"
            ) from None
        raise InputError(f"{option} {path}: cannot read the .npy array ({exc})") from None
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot read the .npy array ({exc})") from None


#: Suffixes of ``--picture`` (pyvista's screenshots) and ``--histogram`` (matplotlib).
PICTURE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
HISTOGRAM_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".pdf", ".svg", ".eps")


def output_paths(args: argparse.Namespace) -> list[tuple[str, str]]:
    """``(option, path)`` of every file the command will write (``-o`` first, then its
    ``.npz`` sidecar when the format holds no data, the report and the pictures).

    Raises:
        MeshError: ``-o`` has no supported mesh suffix.
    """
    from qcfem.mesh.io import holds_data

    outputs = [("-o", args.output)]
    if not _is_vtx(args.output) and not holds_data(args.output):
        outputs.append(("-o (its sidecar)", str(sidecar_path(args.output))))
    outputs += [("--report", args.report), ("--picture", args.picture)]
    outputs += [("--histogram", args.histogram)]
    outputs += [("--history-file", getattr(args, "history_file", None))]
    return [(option, path) for option, path in outputs if path is not None]


def _is_vtx(path: str) -> bool:
    """Whether ``-o`` names an ADIOS2 VTX output (a folder, written from every rank)."""
    return os.path.splitext(path)[1].lower() == ".bp"


def _check_suffix(option: str, path: str, suffixes: tuple[str, ...]) -> None:
    if os.path.splitext(path)[1].lower() not in suffixes:
        raise InputError(f"{option} {path}: give a file name ending in {', '.join(suffixes)}")


def check_outputs(args: argparse.Namespace) -> None:
    """Fail before reading or computing when an output cannot be written (rank 0).

    Raises:
        InputError: ``-o`` without a mesh suffix, a picture without an image
            suffix, an output that is an existing folder, two outputs of one
            name, an output that is one of the inputs (which it would replace),
            or a folder that does not exist or is not writable.
    """
    from qcfem.mesh.io import SUPPORTED_SUFFIXES, holds_data

    _check_suffix("-o", args.output, (*SUPPORTED_SUFFIXES, ".bp"))
    if args.picture:
        _check_suffix("--picture", args.picture, PICTURE_SUFFIXES)
    if args.histogram:
        _check_suffix("--histogram", args.histogram, HISTOGRAM_SUFFIXES)
    seen: dict[str, str] = {}
    for option, path in output_paths(args):
        vtx = option in ("-o", "--history-file") and _is_vtx(path)  # a folder it replaces
        if os.path.isdir(path) and not vtx:
            raise InputError(f"{option} {path} is a folder; give a file name")
        other = seen.setdefault(os.path.abspath(path), option)
        if other != option:
            raise InputError(f"{other} and {option} both name {path}; give two file names")
        for name, given in _input_paths(args):
            if os.path.exists(given) and os.path.realpath(given) == os.path.realpath(path):
                raise InputError(
                    f"{option} {path} is the {name}, which writing it would replace; give "
                    "another name"
                )
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise InputError(f"{option} {path}: the folder {folder} does not exist")
        if not os.access(folder, os.W_OK):
            raise InputError(f"{option} {path}: the folder {folder} is not writable")
    if not _is_vtx(args.output) and not holds_data(args.output):
        log.warning(
            "-o %s: %s files hold no cell data; mu, |mu|, K and the other arrays go to %s "
            "(use .vtu, .vtk, .xdmf or .msh to have them in the mesh file)",
            args.output,
            Path(args.output).suffix[1:].upper(),
            sidecar_path(args.output),
        )


def _input_paths(args: argparse.Namespace) -> list[tuple[str, str]]:
    """The input files of a subcommand: ``(what, path)``."""
    names = {"source": "input mesh", "target": "--target mesh", "mu": "--mu file"}
    names |= {"fixed": "--fixed file", "angles": "--angles file"}
    return [(what, str(getattr(args, a))) for a, what in names.items() if getattr(args, a, None)]


def write_json(path: str, data: dict[str, Any]) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    from qcfem.mesh.io import atomic_write

    def dump(tmp: Path) -> None:
        tmp.write_text(json.dumps(data, indent=2) + "\n")

    try:
        atomic_write(Path(path), dump)
    except OSError as exc:
        raise InputError(f"could not write the report {path}: {exc}") from None


class Arrays(NamedTuple):
    """A mesh's positions and cells in input order (rank 0)."""

    points: np.ndarray
    cells: np.ndarray


class Mapped(NamedTuple):
    """A result's positions and ``mu`` in input order (rank 0)."""

    points: np.ndarray
    mu: np.ndarray


def input_arrays(mesh: SurfaceMesh, data: SurfaceData | None) -> Arrays | None:
    """The source's positions and cells in input order on rank 0, for the pictures: the
    input read there, or gathered from a surface read on every rank (collective)."""
    if mesh.has_input:
        return Arrays(data.points, data.cells) if data is not None else None
    both = mesh.gather_input()
    return Arrays(*both) if both is not None else None


def write_outputs(
    args: argparse.Namespace,
    mesh: SurfaceMesh,
    source: Arrays | None,
    result: Any,
    report: dict[str, Any],
    source_mu: np.ndarray | None,
) -> None:
    """The mapped mesh (with its sidecar), the report and the pictures (collective).

    The mesh is written by ``result.save`` (from every rank for ``.xdmf`` of a
    distributed input and for ``.bp``; :func:`qcfem.post.parallel_output.write_result`),
    the report and pictures on rank 0.  All or nothing: an error or Ctrl-C removes
    what was already written.

    Args:
        mesh: The distributed source surface.
        source: The source's arrays (:func:`input_arrays`, rank 0), when a picture
            is asked for.
        result: A map's or a remesh's result (``save``, and with pictures
            ``points`` and ``mu`` gathered on rank 0: a picture asks for them).
        source_mu: ``|mu|`` of the source, for the pictures (rank 0).
    """
    from qcfem.parallel import run_on_root

    comm = mesh.comm
    files: list[Path] = []
    before = _outputs_of(args.output) if comm.rank == 0 else set()
    try:
        files = result.save(args.output)
        image = None
        if comm.rank == 0 and (args.picture or args.histogram):
            assert source is not None and result.points is not None and result.mu is not None
            image = Mapped(result.points, np.asarray(result.mu))
        run_on_root(comm, _report_and_pictures, args, source, image, report, source_mu)
    except BaseException:  # also between save's last rename and its return
        if comm.rank == 0:
            for path in set(files) | (_outputs_of(args.output) - before):
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
        raise


def _outputs_of(output: str | os.PathLike[str]) -> set[Path]:
    """The entries of ``output``'s directory that writing it can create: its name, its
    sidecars and its temporary files (names starting with its stem, or a dot and it)."""
    path = Path(output)
    stem = path.name.split(".")[0]
    parent = path.parent if str(path.parent) else Path(".")
    try:
        return {p for p in parent.iterdir() if p.name.startswith((stem, "." + stem))}
    except OSError:
        return set()


def _report_and_pictures(
    args: argparse.Namespace,
    source: Arrays | None,
    image: Mapped | None,
    report: dict[str, Any],
    source_mu: np.ndarray | None,
) -> None:
    """The JSON report and the pictures (rank 0)."""
    pictures = [Path(p) for p in (args.picture, args.histogram) if p]
    written = [p for p in pictures if not p.exists()]  # pyvista does not write atomically
    try:
        if args.report:
            write_json(args.report, report)
            written.append(Path(args.report))
        if pictures:
            assert source is not None and image is not None  # gathered for them
            try:
                _pictures(args, source, image, source_mu)
            except OSError as exc:  # a full disk, a directory that went away
                what = " or ".join(str(p) for p in pictures)
                raise InputError(f"could not write {what}: {exc.strerror or exc}") from exc
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise


def _pictures(
    args: argparse.Namespace, data: Arrays, result: Mapped, source_mu: np.ndarray | None
) -> None:
    """The --picture and --histogram PNGs (rank 0)."""
    from qcfem.post import plot

    name = os.path.basename(args.output)
    if args.picture:
        assert source_mu is not None  # computed whenever a picture is asked for
        mu_row = plot.Row(
            [
                (data.points, data.cells, np.abs(source_mu), os.path.basename(args.source)),
                (result.points, data.cells, np.abs(result.mu), name),
            ]
        )
        rows = [mu_row]
        if args.command == "remesh":  # angle quality first: the cells got better, or not
            smallest = [plot.min_angles(p, data.cells) for p in (data.points, result.points)]
            quality = [(p[0], p[1], a, p[3]) for p, a in zip(mu_row.panels, smallest, strict=True)]
            rows.insert(0, plot.Row(quality, "min angle (deg)", cmap="RdYlGn"))
        plot.render_rows(args.picture, rows)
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
