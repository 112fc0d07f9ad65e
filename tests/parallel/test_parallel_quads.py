"""Quadrilateral meshes under MPI: the distributed results are the serial ones.

Run as ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel
tests/parallel/test_parallel_quads.py``.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

import qcfem
from qcfem.errors import InputError, MeshError
from qcfem.options import IterationOptions
from qcfem.remeshing.driver import remesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lsqc"))
from test_quads import plane, quad_grid, quad_torus, smooth_map  # noqa: E402

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


def _on_root(array):
    return array if WORLD.rank == 0 else None


@pytest.mark.parametrize("structure", ["native", "valence"])
def test_teichmuller_map_equals_serial(structure: str) -> None:
    """A perturbed quad grid with some cells listed reversed: the Teichmuller map (frames,
    least-squares mu, folds, smoothing over shared edges, line search) is the serial one."""
    points, cells = quad_grid(10, 8, perturb=0.25, seed=6)
    cells[[3, 17, 40]] = cells[[3, 17, 40]][:, [1, 0, 3, 2]]
    target = plane(smooth_map(points[:, 0] + 1j * points[:, 1]))
    make = {"native": qcfem.NativeStructure, "valence": qcfem.ValenceStructure}[structure]
    kwargs = dict(target=target, structure=make(), max_iter=25)
    par = qcfem.teichmuller_map(_on_root(points), _on_root(cells), comm=WORLD, **kwargs)
    ser = qcfem.teichmuller_map(points, cells, comm=MPI.COMM_SELF, **kwargs)
    assert par.report["iterations"] == ser.report["iterations"]
    assert par.report["folds"] == ser.report["folds"] == 0
    assert par.report["processes"] == WORLD.size
    if WORLD.rank == 0:
        assert np.abs(par.points - ser.points).max() < 1e-10
        assert np.abs(par.mu - ser.mu).max() < 1e-9


@pytest.mark.parametrize("constraint", ["normal", "area"])
def test_constraints_equal_serial(constraint: str) -> None:
    """A closed quad torus under each constraint, squares structure: serial == parallel."""
    points, cells = quad_torus()
    kwargs = dict(constraint=constraint, structure=qcfem.EquiangularStructure(), max_iter=10)
    par = qcfem.teichmuller_map(_on_root(points), _on_root(cells), comm=WORLD, **kwargs)
    ser = qcfem.teichmuller_map(points, cells, comm=MPI.COMM_SELF, **kwargs)
    assert par.report["iterations"] == ser.report["iterations"]
    if WORLD.rank == 0:
        assert np.abs(par.points - ser.points).max() < 1e-8
        assert np.abs(np.abs(par.mu) - np.abs(ser.mu)).max() < 1e-8


def test_remesh_equals_serial() -> None:
    """qcfem.remeshing.driver of a jittered quad torus takes the serial decisions and mesh."""
    points, cells = quad_torus(20, 10)
    rng = np.random.default_rng(2)
    points = points + 0.03 * rng.uniform(-1, 1, points.shape)
    iteration = IterationOptions(max_iter=30)
    par = remesh(_on_root(points), _on_root(cells), comm=WORLD, iteration=iteration)
    ser = remesh(points, cells, comm=MPI.COMM_SELF, iteration=iteration)
    for key in ("structure", "weight", "iterations", "folds"):
        assert par.report[key] == ser.report[key], key
    if WORLD.rank == 0:
        assert np.abs(par.points - ser.points).max() < 1e-8 * np.abs(ser.points).max()


def test_errors_on_every_rank() -> None:
    """Bad quad input raises the same error on every rank (no rank left waiting)."""
    points, cells = quad_grid(3, 3)
    bad = cells.copy()
    bad[2, 2] = bad[2, 1]
    with pytest.raises(MeshError, match="cell 2"):
        qcfem.create_surface_mesh(_on_root(points), _on_root(bad), WORLD)
    surface = qcfem.create_surface_mesh(_on_root(points), _on_root(cells), WORLD)
    with pytest.raises(InputError, match=r"shape \(9, 4\)"):
        angles = qcfem.AngleStructure(_on_root(np.ones((9, 3))))
        qcfem.beltrami_coefficient(surface, image=_on_root(points), structure=angles)
