"""A problem mapped again relative to another reference structure (the blends of a remesh).

:meth:`qcfem.lsqc.problem.LSQCProblem.set_structure` keeps the forms, matrices and
solver of a problem and gives it another structure's frames: the QC Iteration then
gives the map of a problem built for that structure, bit for bit.
"""

import numpy as np
import pytest

from qcfem.api import as_surface
from qcfem.examples import shapes
from qcfem.iteration.qc import run_iteration
from qcfem.lsqc.problem import LSQCProblem
from qcfem.lsqc.structure import BlendedStructure, ValenceStructure
from qcfem.options import REMESH_ITERATION, REMESH_SOLVER


def _surface(kind: str, data_meshes):
    if kind == "triangles":
        points, cells = shapes.icosphere(2)
        rng = np.random.default_rng(3)
        points = points + 0.04 * rng.normal(size=points.shape)
        return as_surface(points / np.linalg.norm(points, axis=1, keepdims=True), cells)
    return as_surface(data_meshes / "torus-with-boundary-quads.off")


def _run(problem: LSQCProblem) -> tuple[np.ndarray, dict]:
    options = REMESH_ITERATION.replace(max_iter=4)
    run_iteration(problem, None, options)
    return problem.f.x.array.copy(), problem.timings.solver.as_dict()


@pytest.mark.parametrize("kind", ["triangles", "quadrilaterals"])
def test_set_structure_gives_the_new_problems_map(kind, data_meshes):
    surface = _surface(kind, data_meshes)
    ideal = ValenceStructure()
    first, second = BlendedStructure(ideal, 1.0), BlendedStructure(ideal, 0.5)

    def problem(structure):
        return LSQCProblem(surface, structure, constraint="normal", solver=REMESH_SOLVER)

    with problem(first) as shared:
        before, _ = _run(shared)
        shared.set_structure(second)
        again, stats = _run(shared)
    with problem(second) as fresh:
        expected, expected_stats = _run(fresh)
    size = np.abs(expected).max()
    assert np.abs(before - expected).max() > 1e-3 * size  # the structures give other maps
    assert np.abs(again - expected).max() <= 1e-12 * size
    for key in ("solves", "factorisations", "retries"):  # counted from the new start
        assert stats[key] == expected_stats[key]
