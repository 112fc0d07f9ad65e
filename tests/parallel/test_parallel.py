"""Serial equals parallel: run under ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel``.

Each test computes the serial reference on ``MPI.COMM_SELF`` inside the same
run and compares it with the distributed result on ``MPI.COMM_WORLD``.  Errors
are reduced before asserting, so every rank fails (or passes) together.
"""

import json

import numpy as np
import pytest
from mpi4py import MPI

import qcfem
from qcfem.cli import main
from qcfem.examples import shapes
from qcfem.iteration.phase import PhaseSmoother
from qcfem.lsqc.beltrami import mu_from_input, mu_to_input
from qcfem.lsqc.structure import AngleStructure, triangle_angles
from qcfem.mesh.surface import create_surface_mesh

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


def agreed(value: float) -> float:
    """The value computed on rank 0, on every rank."""
    return WORLD.bcast(value if WORLD.rank == 0 else None, root=0)


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def smooth_mu(points: np.ndarray, cells: np.ndarray, amp: float = 0.3) -> np.ndarray:
    """A non-constant Beltrami coefficient per cell (input order)."""
    c = points[cells].mean(axis=1)
    return (
        amp * np.exp(1j * (2.0 * c[:, 0] + 3.0 * c[:, 1] - c[:, 2])) * (0.6 + 0.4 * np.sin(c[:, 2]))
    )


def perturbed_torus(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    points, cells = shapes.torus(36, 14)
    rng = np.random.default_rng(seed)
    return points + 0.01 * rng.standard_normal(points.shape), cells


@pytest.mark.parametrize("constraint", ["none", "normal", "area"])
def test_lsqc_positions_equal_serial(constraint):
    """LSQC with a non-constant mu: positions (input order) equal serial to 1e-10."""
    if constraint == "none":
        points, cells = shapes.cylinder(40, 12)
        target = points * np.array([1.0, 1.0, 1.5])
    else:
        points, cells = perturbed_torus()
        target = None
    mu = smooth_mu(points, cells)
    par = qcfem.lsqc_map(points, cells, mu=mu, target=target, constraint=constraint, comm=WORLD)
    ser = qcfem.lsqc_map(
        points, cells, mu=mu, target=target, constraint=constraint, comm=MPI.COMM_SELF
    )
    err = agreed(rel(par.points, ser.points) if WORLD.rank == 0 else None)
    assert err < 1e-10
    err_mu = agreed(rel(par.mu, ser.mu) if WORLD.rank == 0 else None)
    assert err_mu < 1e-9


def sliding_square(n: int = 50):
    """Perturbed unit square, sliding boundary: x fixed on left/right, y on top/bottom.

    The top side moves to y = 1 + 0.25 sin(pi x) (vertices slide along x), so the
    QC Iteration has real work to do.
    """
    points, cells = shapes.rectangle(n, n, perturb=0.3, seed=5)
    x, y = points[:, 0], points[:, 1]
    fixed = np.zeros((points.shape[0], 3), dtype=bool)
    fixed[:, 2] = True
    fixed[np.isclose(x, 0) | np.isclose(x, 1), 0] = True
    fixed[np.isclose(y, 0) | np.isclose(y, 1), 1] = True
    target = points.copy()
    top = np.isclose(y, 1)
    target[top, 1] = 1.0 + 0.25 * np.sin(np.pi * x[top])
    return points, cells, fixed, target


def test_teichmuller_40_iterations_sliding_equal_serial():
    """40 QC iterations, 5k cells, sliding data: positions and |mu| equal serial to 1e-8."""
    points, cells, fixed, target = sliding_square(50)
    assert cells.shape[0] == 5000
    kw = dict(target=target, fixed=fixed, max_iter=40, tol=0.0)
    par = qcfem.teichmuller_map(points, cells, comm=WORLD, **kw)
    ser = qcfem.teichmuller_map(points, cells, comm=MPI.COMM_SELF, **kw)
    assert par.report["iterations"] == ser.report["iterations"] == 40
    if WORLD.rank == 0:
        errs = (rel(par.points, ser.points), rel(np.abs(par.mu), np.abs(ser.mu)))
    errs = agreed(errs if WORLD.rank == 0 else None)
    assert errs[0] < 1e-8 and errs[1] < 1e-8, errs
    # not a vacuous comparison: the iteration moved the map from its LSCM start
    history = ser.report["history"]
    assert history[-1]["qc"] < 0.5 * history[0]["qc"]
    assert sum(h["displacement"] for h in history) > 1e-2


REPORT_KEYS = [
    "qc_distortion",
    "mu_abs_mean",
    "mu_abs_max",
    "mu_abs_min",
    "mu_abs_std",
    "folds",
    "min_angle_deg",
    "max_angle_deg",
    "area_ratio",
    "max_deviation",
    "normal_residual",
    "iterations",
]


def test_normal_iteration_with_angle_structure_equal_serial():
    """Normal-constrained iteration, closed genus 1, per-cell angles: equal serial to 1e-8."""
    points, cells = perturbed_torus(seed=1)
    angles = triangle_angles(points[cells])
    rng = np.random.default_rng(2)
    angles = angles + 0.1 * rng.uniform(-1, 1, angles.shape)
    angles *= np.pi / angles.sum(axis=1, keepdims=True)
    kw = dict(constraint="normal", structure=AngleStructure(angles), max_iter=15, tol=0.0)
    par = qcfem.teichmuller_map(points, cells, comm=WORLD, **kw)
    ser = qcfem.teichmuller_map(points, cells, comm=MPI.COMM_SELF, **kw)
    if WORLD.rank == 0:
        errs = [rel(par.points, ser.points), rel(np.abs(par.mu), np.abs(ser.mu))]
        for key in REPORT_KEYS:
            a, b = par.report[key], ser.report[key]
            errs.append(abs(a - b) / max(abs(b), 1e-300))
    errs = agreed(errs if WORLD.rank == 0 else None)
    assert max(errs) < 1e-8, dict(zip(["points", "mu", *REPORT_KEYS], errs, strict=True))
    assert ser.report["folds"] == 0
    assert par.report["processes"] == WORLD.size


def test_smoothing_with_many_process_boundary_edges_is_exact():
    """Edge smoothing with cells dealt out round-robin: exactly the serial field."""
    points, cells = shapes.rectangle(24, 24, perturb=0.3, seed=2)
    rng = np.random.default_rng(0)
    mu = 0.3 * np.exp(1j * rng.uniform(0, 2 * np.pi, cells.shape[0]))
    results = {}
    for label, comm, ranks in [
        ("serial", MPI.COMM_SELF, None),
        ("parallel", WORLD, np.arange(cells.shape[0]) % WORLD.size),
    ]:
        surface = create_surface_mesh(points, cells, comm, cell_ranks=ranks)
        problem = qcfem.LSQCProblem(surface)
        smoother = PhaseSmoother(surface, problem.frames.edge_theta)
        local = mu_from_input(surface, mu)
        phase = smoother.smooth_phase(local)
        results[label] = (mu_to_input(surface, phase), smoother.mean_norm(local))
        if label == "parallel" and WORLD.size > 1:
            # most edges of an owned cell lie on a process boundary
            assert surface.mesh.topology.index_map(2).num_ghosts > 0.5 * surface.num_owned_cells
    if WORLD.rank == 0:
        exact = bool(np.array_equal(results["serial"][0], results["parallel"][0]))
        norm_err = abs(results["serial"][1] - results["parallel"][1])
    exact, norm_err = agreed((exact, norm_err) if WORLD.rank == 0 else None)
    assert exact
    assert norm_err < 1e-15


def test_cli_map_under_mpi_equals_serial(tmp_path_factory):
    """`qcfem map` under mpiexec writes the serial result once, and its report."""
    folder = WORLD.bcast(str(tmp_path_factory.mktemp("cli")) if WORLD.rank == 0 else None)
    points, cells, fixed, target = sliding_square(16)
    if WORLD.rank == 0:
        qcfem.write_surface(f"{folder}/src.vtu", points, cells)
        np.save(f"{folder}/fixed.npy", fixed)
        qcfem.write_surface(f"{folder}/tgt.vtu", target, cells)
    WORLD.barrier()
    args = [
        "map",
        f"{folder}/src.vtu",
        "--target",
        f"{folder}/tgt.vtu",
        "--fixed",
        f"{folder}/fixed.npy",
        "-o",
        f"{folder}/out.vtu",
        "--report",
        f"{folder}/r.json",
        "--max-iter",
        "20",
        "--tol",
        "0",
        "--quiet",
    ]
    assert main(args) == 0
    ser = qcfem.teichmuller_map(
        points, cells, target=target, fixed=fixed, max_iter=20, tol=0.0, comm=MPI.COMM_SELF
    )
    if WORLD.rank == 0:
        out = qcfem.read_surface(f"{folder}/out.vtu")
        report = json.loads(open(f"{folder}/r.json").read())
        result = (
            rel(out.points, ser.points),
            bool(np.array_equal(out.cells, cells)),
            report["processes"],
            abs(report["mu_abs_mean"] - ser.report["mu_abs_mean"]),
        )
    err, same_cells, procs, mu_err = agreed(result if WORLD.rank == 0 else None)
    assert err < 1e-8 and same_cells and procs == WORLD.size and mu_err < 1e-10


def test_cli_error_on_all_ranks(tmp_path_factory):
    """A bad input ends every rank with status 2 and no output file (no hang)."""
    folder = WORLD.bcast(str(tmp_path_factory.mktemp("bad")) if WORLD.rank == 0 else None)
    points, cells = shapes.icosphere(1)
    if WORLD.rank == 0:
        qcfem.write_surface(f"{folder}/sphere.off", points, cells)
    WORLD.barrier()
    status = main(["map", f"{folder}/sphere.off", "-o", f"{folder}/out.vtu", "--quiet"])
    assert status == 2
    import os

    assert not os.path.exists(f"{folder}/out.vtu")
