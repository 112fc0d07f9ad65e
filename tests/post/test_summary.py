"""The one-line summary of a map says how the QC Iteration ended (issue 24): the stop
reason (plainly at ``max_iter``), the returned iterate when it is not the last one and
the Teichmüller gap, "far from Teichmüller form" above 0.1."""

import dataclasses

import pytest

import qcfem
from qcfem import examples


@pytest.fixture(scope="module")
def report():
    points, cells, target = examples.sector(8)
    return qcfem.teichmuller_map(points, cells, target=target, max_iter=3).report


def test_summary_at_max_iter(report):
    assert report["stop_reason"] == "max_iter"
    gap = (report["mu_abs_max"] - report["mu_abs_mean"]) / report["mu_abs_mean"]
    assert report["teichmuller_gap"] == pytest.approx(gap)
    line = report.summary("in.off", "out.off", 1.0)
    assert "\n" not in line
    assert line.startswith(f"teichmuller map of in.off: {report['cells']} cells, QC ")
    assert "3 iterations, stopped at max_iter, not converged, " in line
    assert f"Teichmüller gap {gap:.4f}" in line
    assert line.endswith(", 1.0 s -> out.off")
    if report["best_iteration"] == 2:
        assert "returned iterate" not in line


def test_summary_names_the_returned_iterate_and_a_gap_far_from_form(report):
    far = dataclasses.replace(
        report, stop_reason="no_progress", best_iteration=1, teichmuller_gap=0.37
    )
    line = far.summary("in.off", "out.off", 1.0)
    assert (
        "3 iterations, no progress, returned iterate 1, Teichmüller gap 0.3700 "
        "(far from Teichmüller form), 1.0 s" in line
    )
    done = dataclasses.replace(report, stop_reason="converged", best_iteration=2)
    done = dataclasses.replace(done, teichmuller_gap=0.002)
    line = done.summary("in.off", "out.off", 1.0)
    assert "3 iterations, converged, Teichmüller gap 0.0020, 1.0 s" in line
    assert "far" not in line and "returned" not in line


def test_lsqc_summary_has_no_iteration():
    points, cells, target = examples.sector(8)
    report = qcfem.lsqc_map(points, cells, target=target).report
    assert "teichmuller_gap" not in report
    line = report.summary("in.off", "out.off", 1.0)
    assert "folds, 1.0 s -> out.off" in line and "iterations" not in line
