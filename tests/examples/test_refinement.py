"""Refinement studies (qcfem.examples.refinement): exact coefficients, error norms, rates."""

import json

import numpy as np
import pytest

import qcfem
from qcfem.cli import main
from qcfem.examples import refinement as convergence
from qcfem.examples import shapes


def _affine_problem(k: complex) -> convergence.Problem:
    def exact(x):
        z = x[:, 0] + 1j * x[:, 1]
        w = z + k * z.conj()
        return np.column_stack([w.real, w.imag, x[:, 2]])

    return convergence.Problem("affine", lambda h: shapes.rectangle(8, 8, perturb=0.3), exact)


def test_exact_mu_is_algorithm_3():
    """For an affine map the centroid coefficient equals qcfem's Beltrami coefficient."""
    problem = _affine_problem(0.3 - 0.2j)
    points, cells = problem.mesh(0.1)
    mu = convergence.exact_mu(problem, points, cells)
    reference = qcfem.beltrami_coefficient(points, cells, image=problem.exact(points))
    assert np.allclose(mu, reference, rtol=0, atol=1e-8)
    assert np.allclose(np.abs(mu), abs(0.3 - 0.2j))


def test_map_errors_vanish_for_an_exactly_represented_map():
    """An affine map is its own P1 interpolant: no L2 or H1 error; a wrong image has one."""
    problem = _affine_problem(0.25j)
    points, cells = problem.mesh(0.1)
    image = problem.exact(points)
    zero = convergence.map_errors(problem, points, cells, image)
    assert max(zero.values()) < 1e-9
    shifted = image + 1e-2 * np.sin(7 * points[:, [1, 0, 2]])
    assert convergence.map_errors(problem, points, cells, shifted)["h1"] > 1e-3


def test_observed_rates():
    h = np.array([0.4, 0.2, 0.1])
    got = convergence.observed_rates(h, 3 * h**2)
    assert np.allclose(got["pairwise"], [2, 2]) and np.isclose(got["fit"], 2)


@pytest.mark.parametrize("name", ["planar-lsqc", "cylinder-lsqc"])
def test_lsqc_rates(name, tmp_path):
    """Three levels of the LSQC study: L2 about h^2, H1 about h (P1 elements, smooth mu)."""
    sizes = [0.2, 0.1, 0.05] if name == "planar-lsqc" else [0.4, 0.2, 0.1]
    study = convergence.study(name, sizes, output=tmp_path / "t.json")
    assert abs(study.rates["l2"] - 2) < 0.25, study.rates
    assert abs(study.rates["h1"] - 1) < 0.15, study.rates
    saved = json.loads((tmp_path / "t.json").read_text())
    assert saved["rates"]["l2"] == pytest.approx(study.rates["l2"])
    assert [r["cells"] for r in saved["rows"]] == [r["cells"] for r in study.rows]
    assert all(r["folds"] == 0 and r["mu_error"] < 0.1 for r in study.rows)


def test_teichmuller_level_half_annulus():
    """One level of the half annulus: fold-free, |mu| mean within 1% of 0.4818."""
    row = convergence.run_level(convergence.PROBLEMS["half-annulus"], 0.1)
    assert row["folds"] == 0
    assert row["mu_abs_mean_error"] < 0.01
    assert row["mu_abs_max"] > row["mu_abs_mean"]


def test_cli_convergence(tmp_path, capsys):
    out = tmp_path / "table.csv"
    assert main(["convergence", "planar-lsqc", "--sizes", "0.2", "0.1", "-o", str(out)]) == 0
    assert "fitted rates" in capsys.readouterr().out
    lines = out.read_text().splitlines()
    assert lines[0].startswith("size,cells") and len(lines) == 3
    assert main(["convergence", "planar-lsqc", "--sizes", "-1"]) == 2
    assert main(["convergence", "planar-lsqc", "--sizes", "0.2", "-o", "x.txt"]) == 2
