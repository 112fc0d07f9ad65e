"""The iterates of the QC Iteration as a time series, for ParaView and dolfinx.io.

:class:`HistoryWriter` is a callback of :class:`qcfem.iteration.qc.QCIteration`
(``qcfem map --history-file`` and ``qcfem remesh --history-file``): after
each iteration ``k`` (Algorithm 2) it writes, at time ``k``, on the source
mesh:

* ``displacement`` (P1 vector): the map ``f_k`` minus the source, so that
  *Warp By Vector* in ParaView shows the image and the time slider plays the
  iteration;
* ``mu_abs`` (DG0): ``|mu|`` of ``f_k`` (Algorithm 3, relative to the
  reference structure), the figure the QC Iteration evens out;
* ``K`` (DG0): the dilatation ``(1 + |mu|) / |1 - |mu||``;
* ``folded`` (DG0): 1 on the cells whose image is folded, else 0.

Two formats, chosen by the file's suffix:

* ``.xdmf``: XDMF with an HDF5 file beside it (``dolfinx.io.XDMFFile``), read
  by ParaView (*Xdmf3 Reader*) and, for the mesh, by ``dolfinx.io``; the
  arrays with ``h5py`` or meshio's ``TimeSeriesReader``;
* ``.bp``: ADIOS2 (``dolfinx.io.VTXWriter``), read by ParaView's ADIOS2 VTX
  reader; one writer per element, so ``NAME.bp`` holds the displacement and
  ``NAME-cells.bp`` the cell fields.

All ranks write their own part: nothing is gathered.  The file is written
under a temporary name and moved into place by :meth:`HistoryWriter.close`
only after the iteration ended, so an interrupted or failed run leaves no
half-written series.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import dolfinx.fem
import dolfinx.io
import numpy as np

from qcfem.errors import InputError
from qcfem.lsqc.beltrami import as_complex, cell_values, set_cell_values
from qcfem.post.output import dilatation
from qcfem.post.parallel_output import companions, move_into_place, temporary_name

if TYPE_CHECKING:
    from qcfem.iteration.qc import IterationRecord, QCIteration

__all__ = ["HISTORY_SUFFIXES", "HistoryWriter", "check_history_path"]

#: The formats :class:`HistoryWriter` writes, by suffix.
HISTORY_SUFFIXES = (".xdmf", ".bp")


def check_history_path(path: str | os.PathLike) -> Path:
    """The history file's path, or a one-line :class:`InputError` for a wrong suffix.

    Args:
        path: ``NAME.xdmf`` or ``NAME.bp``.
    """
    path = Path(path)
    if path.suffix.lower() not in HISTORY_SUFFIXES:
        raise InputError(
            f"history file {path}: use a name ending in .xdmf (XDMF/HDF5) or .bp (ADIOS2 VTX)"
        )
    return path


class HistoryWriter:
    """Write every iterate of a :class:`QCIteration` as one time step.

    Use it as the iteration's callback (or call it from your own), inside a
    ``with`` block or followed by :meth:`close`::

        with HistoryWriter("run.xdmf") as history:
            iteration = QCIteration(problem, callback=history)
            history.attach(iteration)
            iteration.run()

    Collective: every rank of the problem's communicator must construct,
    call and close it.

    Args:
        path: ``NAME.xdmf`` or ``NAME.bp`` (see the module docstring).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = check_history_path(path)
        self.iteration: QCIteration | None = None
        self.steps = 0
        self._writers: list = []
        self._tmp: Path | None = None

    def attach(self, iteration: QCIteration) -> None:
        """Open the series on ``iteration``'s problem (before :meth:`QCIteration.run`)."""
        if self.iteration is not None:
            raise RuntimeError("HistoryWriter is already attached to an iteration")
        self.iteration = iteration
        p = iteration.problem
        mesh = p.surface.mesh
        comm = mesh.comm
        self.displacement = dolfinx.fem.Function(p.V, name="displacement")
        S = p.surface.dg0_space()
        self.mu_abs = dolfinx.fem.Function(S, name="mu_abs")
        self.K = dolfinx.fem.Function(S, name="K")
        self.folded = dolfinx.fem.Function(S, name="folded")
        # one temporary name, agreed by all ranks, next to the final file
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = temporary_name(comm, self.path)
        cells = (self.mu_abs, self.K, self.folded)
        if self.path.suffix.lower() == ".xdmf":
            xdmf = dolfinx.io.XDMFFile(comm, str(self._tmp), "w")
            xdmf.write_mesh(mesh)
            self._writers = [xdmf]
        else:
            policy = dolfinx.io.VTXMeshPolicy.reuse
            second = companions(self._tmp)[1]
            self._writers = [
                dolfinx.io.VTXWriter(comm, str(self._tmp), [self.displacement], mesh_policy=policy),
                dolfinx.io.VTXWriter(comm, str(second), list(cells), mesh_policy=policy),
            ]

    def __call__(self, record: IterationRecord) -> None:
        """Write iterate ``record.iteration``: the map just solved for and its coefficient."""
        if self.iteration is None:
            raise RuntimeError("HistoryWriter.attach(iteration) must be called first")
        p = self.iteration.problem
        self.displacement.x.array[:] = p.f.x.array - p.x.x.array
        mu = as_complex(cell_values(self.iteration.beltrami.mu))
        folded = np.zeros(mu.shape[0])
        folded[self.iteration.fold_counter.folded()] = 1.0
        for u, values in (
            (self.mu_abs, np.abs(mu)),
            (self.K, dilatation(mu)),
            (self.folded, folded),
        ):
            set_cell_values(u, values)
            u.x.scatter_forward()
        t = float(record.iteration)
        if self.path.suffix.lower() == ".xdmf":
            for u in (self.displacement, self.mu_abs, self.K, self.folded):
                self._writers[0].write_function(u, t)
        else:
            for writer in self._writers:
                writer.write(t)
        self.steps += 1

    def close(self, keep: bool = True) -> None:
        """Close the files; move them into place if ``keep``, else delete them."""
        for writer in self._writers:
            writer.close()
        self._writers = []
        if self._tmp is None:
            return
        assert self.iteration is not None  # attach() made the files
        move_into_place(self.iteration.problem.surface.comm, self._tmp, self.path, keep)
        self._tmp = None

    def __enter__(self) -> HistoryWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(keep=exc_type is None)
