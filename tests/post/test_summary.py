"""The one-line summary of a map says how the QC Iteration ended (issue 24): the stop
reason (plainly at ``max_iter``), the returned iterate when it is not the last one and
the Teichmüller gap, spelled out above 0.1 ("|mu| max 37% above its mean")."""

import dataclasses

import numpy as np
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


def test_summary_names_the_returned_iterate_and_spells_out_a_large_gap(report):
    far = dataclasses.replace(
        report, stop_reason="no_progress", best_iteration=1, teichmuller_gap=0.37
    )
    line = far.summary("in.off", "out.off", 1.0)
    assert (
        "3 iterations, no progress, returned iterate 1, Teichmüller gap 0.3700 "
        "(|mu| max 37% above its mean), 1.0 s" in line
    )
    done = dataclasses.replace(report, stop_reason="converged", best_iteration=2)
    done = dataclasses.replace(done, teichmuller_gap=0.002)
    line = done.summary("in.off", "out.off", 1.0)
    assert "3 iterations, converged, Teichmüller gap 0.0020, 1.0 s" in line
    assert "above its mean" not in line and "returned" not in line


def test_lsqc_summary_has_no_iteration():
    points, cells, target = examples.sector(8)
    report = qcfem.lsqc_map(points, cells, target=target).report
    assert "teichmuller_gap" not in report
    line = report.summary("in.off", "out.off", 1.0)
    assert "folds, 1.0 s -> out.off" in line and "iterations" not in line


def test_a_conformal_map_is_called_conformal_not_far_from_form():
    """The identity of a sphere cap (|mu| of round-off): its gap, a ratio of round-off,
    came out as 4-27 and was flagged as far from Teichmüller form."""
    points, cells = examples.shapes.icosphere(2)
    keep = cells[(points[cells][:, :, 2] > 0.3).all(axis=1)]
    report = qcfem.teichmuller_map(points, keep, max_iter=3).report
    assert report["mu_abs_max"] < 1e-8
    line = report.summary("cap.off", "out.off", 1.0)
    assert f", conformal (|mu| max {report['mu_abs_max']:.1e}), 1.0 s" in line
    assert "Teichmüller gap" not in line and "above its mean" not in line


def test_a_map_that_turns_the_tangent_planes_says_so():
    """A flat square turned 60 degrees out of its plane (a rigid map): |mu| compares the
    image through the source normal (paper Definition 3.3), so the summary says how far
    the planes turned; an in-plane map says nothing."""
    points, cells = examples.shapes.rectangle(6, 6)
    t = np.radians(60.0)
    turn = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(t), -np.sin(t)], [0.0, np.sin(t), np.cos(t)]])
    turned = qcfem.lsqc_map(points, cells, target=points @ turn.T).report
    assert turned["normal_turn_max_deg"] == pytest.approx(60.0, abs=1e-9)
    assert "image planes turned up to 60 deg from the source's" in turned.summary("a", "b")
    flat = qcfem.lsqc_map(points, cells, target=2.0 * points).report
    assert flat["normal_turn_max_deg"] < 1e-6
    assert "turned" not in flat.summary("a", "b")
