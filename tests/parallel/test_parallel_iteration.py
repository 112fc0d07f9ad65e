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
        # folded start, backtracks, best != last: Algorithm 4 and its line search (the
        # default's full steps do not backtrack there)
        ("sector", {"max_iter": 40, "tol": 0.0, "smoothing": "edge"}),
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


def torus_with_boundary() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shipped torus with boundary, its boundary loop stretched and moved (the demo's)."""
    data = qcfem.read_surface(examples.data_mesh("torus-with-boundary.off"))
    points, cells = data.points, data.cells
    b = qcfem.create_surface_mesh(points, cells, MPI.COMM_SELF).boundary_vertices
    c = points[b].mean(axis=0)
    target = points.copy()
    target[b] = c + (points[b] - c) * [1.6, 1.0, 0.6] + [0.0, 1.0, 0.0]
    return points, cells, target


@pytest.mark.parametrize("case", ["sector", "torus"])
def test_default_smoothing_equals_serial(case):
    """Issue 24's default (the diffusion stage from the folded sector start, then the
    harmonic-phase stages; PETSc solves on the distributed dual graph): the same
    iterations, stop reason, stages and figures as in serial."""
    points, cells, target = examples.sector(32) if case == "sector" else torus_with_boundary()
    par = qcfem.teichmuller_map(points, cells, target=target, comm=WORLD)
    ser = qcfem.teichmuller_map(points, cells, target=target, comm=MPI.COMM_SELF)
    assert decisions(par.report) == decisions(ser.report)

    def stages(report):
        return tuple((h["stage"], h["restarted"]) for h in report["history"])

    assert stages(par.report) == stages(ser.report)
    if case == "sector":  # every stage runs: diffusion, harmonic, the fine harmonic one
        assert {h["stage"] for h in ser.report["history"]} == {0, 1, 2}
    for key in ("mu_abs_mean", "mu_abs_max", "teichmuller_gap"):
        assert par.report[key] == pytest.approx(ser.report[key], rel=1e-9)
    err = WORLD.bcast(relative(par.points, ser.points) if WORLD.rank == 0 else None, root=0)
    assert err < 1e-8
