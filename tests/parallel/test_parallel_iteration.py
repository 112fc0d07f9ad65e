"""The safeguarded QC Iteration under MPI: the same decisions as in serial.

Run under ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel``.  Every
decision of the iteration (stop rule, step cap, backtracking, best iterate)
uses reduced figures, so the distributed run must take the serial path:
same iteration count, stop reason, best iterate, fold counts and backtracks.
"""

import numpy as np
import pytest
from mpi4py import MPI

import qcfem
from qcfem import examples

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


def decisions(report: dict) -> tuple:
    """What the iteration decided, per iteration."""
    return (
        report["iterations"],
        report["stop_reason"],
        report["best_iteration"],
        tuple(h["folds"] for h in report["history"]),
        tuple(h["backtracks"] for h in report["history"]),
    )


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize(
    ("case", "kw"),
    [
        ("cylinder", {}),  # the default stop rule
        ("sector", {"max_iter": 40, "tol": 0.0}),  # folded start, backtracks, best != last
        ("cylinder", {"anderson": 5}),  # Anderson's inner products are reduced over ranks
    ],
)
def test_safeguarded_iteration_equals_serial(case, kw):
    points, cells, target = examples.cylinder() if case == "cylinder" else examples.sector(48)
    par = qcfem.teichmuller_map(points, cells, target=target, comm=WORLD, **kw)
    ser = qcfem.teichmuller_map(points, cells, target=target, comm=MPI.COMM_SELF, **kw)
    assert decisions(par.report) == decisions(ser.report)
    if kw.get("anderson"):
        assert any(h["accelerated"] for h in ser.report["history"])
    if case == "sector":
        assert ser.report["best_iteration"] < ser.report["iterations"] - 1
        assert any(ser.report["history"][i]["backtracks"] for i in range(40))
    else:
        assert ser.report["stop_reason"] == "converged"
    err = WORLD.bcast(relative(par.points, ser.points) if WORLD.rank == 0 else None, root=0)
    assert err < 1e-8
    assert par.report["folds"] == ser.report["folds"] == 0
