"""``history_file`` under MPI: every rank writes its part, the series equals the serial one.

Run under ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel``.
"""

from pathlib import Path

import h5py
import numpy as np
import pytest
from mpi4py import MPI

from qcfem import examples, teichmuller_map

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


def _cell_series(path: Path) -> list[np.ndarray]:
    """``mu_abs`` of every time step, sorted (cell numbering depends on the partition)."""
    with h5py.File(path.with_suffix(".h5"), "r") as f:
        group = f["Function/mu_abs"]
        return [np.sort(group[k][:, 0]) for k in sorted(group, key=float)]


def test_series_equals_serial(tmp_path_factory):
    """The C-shaped sector, 12 iterations: the distributed series is the serial one."""
    folder = Path(WORLD.bcast(str(tmp_path_factory.mktemp("history")) if WORLD.rank == 0 else None))
    points, cells, target = examples.sector(8)
    kwargs = dict(target=target, max_iter=12, tol=0)
    teichmuller_map(points, cells, history_file=folder / "parallel.xdmf", **kwargs)
    if WORLD.rank == 0:
        teichmuller_map(
            points, cells, history_file=folder / "serial.xdmf", comm=MPI.COMM_SELF, **kwargs
        )
    WORLD.barrier()
    parallel, serial = _cell_series(folder / "parallel.xdmf"), _cell_series(folder / "serial.xdmf")
    assert len(parallel) == len(serial) == 12
    for a, b in zip(parallel, serial, strict=True):
        assert a.shape == b.shape == (cells.shape[0],)
        assert np.abs(a - b).max() < 1e-8
    # nothing but the series (no temporary files of either run)
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["parallel.h5", "parallel.xdmf", "serial.h5", "serial.xdmf"]
