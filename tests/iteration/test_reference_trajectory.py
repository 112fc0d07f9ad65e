"""The QC Iteration step by step against the SciPy reference of ``benchmarks/``.

``benchmarks/scipy_reference.py`` implements Algorithms 1-4 and the line search
in NumPy/SciPy from the design note, sharing no code with qcfem.  On the
README's lifted cylinder with jittered interior vertices (irregular cells)
both run 12 iterations from ``mu = 0``: positions, Beltrami coefficients, QC
and steps must agree along the whole trajectory, with the line search clipped
to ``[0, 1]`` and not (the unclipped steps reach 1.2 here, so the two runs
differ; qcfem's ``|mu|`` cap does not bind on this fold-free problem).
"""

import sys
from pathlib import Path

import numpy as np
import pytest

import qcfem
from qcfem import examples

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture(scope="module")
def reference():
    sys.path.insert(0, str(BENCHMARKS))  # scipy_reference imports benchmarks/common.py
    try:
        import scipy_reference

        yield scipy_reference
    finally:
        sys.path.remove(str(BENCHMARKS))


@pytest.fixture(scope="module")
def jittered_cylinder():
    points, cells, target = examples.cylinder(24, 8)
    fixed = np.isclose(points[:, 2], 0.0) | np.isclose(points[:, 2], 2.0)
    rng = np.random.default_rng(3)
    theta = np.arctan2(points[:, 1], points[:, 0]) + 0.05 * rng.uniform(-1, 1, len(points))
    z = points[:, 2] + 0.05 * rng.uniform(-1, 1, len(points))
    moved = np.column_stack([np.cos(theta), np.sin(theta), z])
    points = np.where(fixed[:, None], points, moved)
    target = np.where(fixed[:, None], target, points)
    return points, cells, fixed, target


@pytest.mark.parametrize("clip", [True, False], ids=["clipped", "unclipped"])
def test_trajectory_matches_scipy_reference(reference, jittered_cylinder, clip):
    points, cells, fixed, target = jittered_cylinder
    ours = qcfem.teichmuller_map(
        points,
        cells,
        target=target,
        fixed=fixed,
        max_iter=12,
        tol=0.0,
        clip=clip,
        smoothing="edge",  # the reference is Algorithm 4 with the line search
    )
    f, mu_b, history = reference.ScipyQC(points, cells, fixed, target).run(12, clip=clip)
    assert len(history) == len(ours.history) == 12
    assert np.abs(ours.points - f).max() < 1e-9 * np.abs(f).max()
    assert np.abs(ours.mu - mu_b).max() < 1e-9
    qc = np.array([[r.qc, h.qc] for r, h in zip(ours.history, history, strict=True)])
    assert np.abs(qc[:, 0] / qc[:, 1] - 1).max() < 1e-9
    steps = np.array(
        [[r.step, h.step] for r, h in zip(ours.history[:-1], history[:-1], strict=True)]
    )
    assert np.abs(steps[:, 0] - steps[:, 1]).max() < 1e-9
    assert (steps.max() > 1.05) != clip  # the unclipped run really took steps beyond 1
