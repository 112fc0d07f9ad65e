"""Units and input checks under MPI: ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel``.

The distributed solve of a scaled mesh equals the serial solve of the unit mesh,
scaled; bad images raise the same InputError on every rank with arrays given on
rank 0 only.
"""

import numpy as np
import pytest
from mpi4py import MPI

import qcfem
from qcfem.examples import shapes
from qcfem.options import SolverOptions

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


def agreed(value):
    """The value computed on rank 0, on every rank."""
    return WORLD.bcast(value if WORLD.rank == 0 else None, root=0)


def on_root(array: np.ndarray) -> np.ndarray | None:
    """The array on rank 0, None elsewhere (what the API reads)."""
    return array if WORLD.rank == 0 else None


def torus() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A perturbed closed torus and a non-constant mu."""
    points, cells = shapes.torus(24, 10)
    points = points + 0.02 * np.random.default_rng(3).uniform(-1, 1, points.shape)
    c = points[cells].mean(axis=1)
    mu = 0.25 * np.exp(1j * (2 * c[:, 0] - c[:, 1] + 3 * c[:, 2]))
    return points, cells, mu


@pytest.mark.parametrize("scale", [1e-3, 1e3])
@pytest.mark.parametrize("constraint", ["normal", "area"])
def test_scaled_parallel_equals_unit_serial(constraint, scale):
    """Distributed LSQC of the torus scaled by s = serial LSQC of the unit torus, times s."""
    points, cells, mu = torus()
    par = qcfem.lsqc_map(
        on_root(scale * points), on_root(cells), mu=on_root(mu), constraint=constraint, comm=WORLD
    )
    ser = qcfem.lsqc_map(points, cells, mu=mu, constraint=constraint, comm=MPI.COMM_SELF)
    if WORLD.rank == 0:
        errors = (
            np.abs(par.points - scale * ser.points).max() / (scale * np.abs(ser.points).max()),
            np.abs(par.mu - ser.mu).max(),
        )
    errors = agreed(errors if WORLD.rank == 0 else None)
    assert max(errors) < 1e-9, errors
    assert par.report["normal_residual"] == pytest.approx(ser.report["normal_residual"], rel=1e-8)


def bad_images(points: np.ndarray, cells: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
    """Images with an error, and a fragment of the message each must give."""
    nan = points.copy()
    nan[4] = np.nan
    collapsed = points.copy()
    collapsed[cells[9]] = points[cells[9]].mean(axis=0)
    return {
        "shape": (points[:-1], rf"shape \({len(points)}, 3\)"),
        "nan": (nan, "vertices 4 are not finite"),
        "collapsed": (collapsed, "cells 9 is degenerate"),
    }


@pytest.mark.parametrize("kind", ["shape", "nan", "collapsed"])
def test_bad_image_raises_on_every_rank(kind):
    """beltrami_coefficient: the same InputError on every rank (image on rank 0 only)."""
    points, cells, _ = torus()
    image, message = bad_images(points, cells)[kind]
    with pytest.raises(qcfem.InputError, match=message):
        qcfem.beltrami_coefficient(
            on_root(points), on_root(cells), image=on_root(image), comm=WORLD
        )
    if kind != "collapsed":
        with pytest.raises(qcfem.InputError, match=message):
            qcfem.qc_distortion(on_root(points), on_root(cells), image=on_root(image), comm=WORLD)


def test_eps_error_on_every_rank():
    """eps = 0 with the normal constraint: InputError on every rank."""
    points, cells, _ = torus()
    with pytest.raises(qcfem.InputError, match="eps must be a positive number"):
        qcfem.lsqc_map(
            on_root(points),
            on_root(cells),
            constraint="normal",
            solver=SolverOptions(eps=0.0),
            comm=WORLD,
        )


def test_other_ranks_sleep_while_rank_0_works():
    """``wait_for_root``: while rank 0 works alone for 0.6 s, the other ranks wait in
    it using a small part of that in CPU time (a blocking MPICH call would spin, all of
    it; at most half, not a quarter, since a loaded machine's scheduler adds some)."""
    import time

    from qcfem.parallel import wait_for_root

    WORLD.Barrier()
    wall, cpu = time.perf_counter(), time.process_time()
    if WORLD.rank == 0:
        end = time.perf_counter() + 0.6
        while time.perf_counter() < end:
            pass
    wait_for_root(WORLD)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if WORLD.rank != 0:
        assert wall >= 0.55
        assert cpu < 0.5 * wall
