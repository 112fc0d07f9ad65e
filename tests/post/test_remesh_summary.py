"""What ``qcfem remesh`` says it did (issue 25): the summary line names what improved,
the cells still below 10 and 30 degrees, plainly "no improvement: output = input" and
why, and a smallest angle worse than the input's; the report has the same facts."""

import dataclasses
import json
from pathlib import Path

import meshio
import numpy as np
import pytest

import qcfem
from qcfem.cli import main
from qcfem.geometry.metrics import angle_statistics
from qcfem.reports import AngleFigures, RemeshReport, RemeshRun, TriedRun


def equilateral_grid(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A parallelogram of ``2 n^2`` equilateral triangles: no angle can get larger."""
    j, i = np.mgrid[0 : n + 1, 0 : n + 1]
    points = np.c_[(i + 0.5 * j).ravel(), (np.sqrt(3) / 2 * j).ravel(), np.zeros(i.size)]
    v = (j[:-1, :-1] * (n + 1) + i[:-1, :-1]).ravel()
    cells = np.concatenate([np.c_[v, v + 1, v + n + 1], np.c_[v + 1, v + n + 2, v + n + 1]])
    return points, cells


@pytest.fixture(scope="module")
def unchanged() -> RemeshReport:
    """The report of remeshing the equilateral grid (the input comes back)."""
    return qcfem.remesh(*equilateral_grid()).report


def _angles(report: RemeshReport, **changes: float) -> AngleFigures:
    return dataclasses.replace(report.input_angles, **changes)


def _with_output(report: RemeshReport, angles: AngleFigures, **changes: object) -> RemeshReport:
    """``report`` whose accepted run's output has ``angles`` (a map's run, moved)."""
    output = dataclasses.replace(report.accepted.output, angles=angles)
    output = dataclasses.replace(output, deviation_input_to_output=1e-3)
    run = dataclasses.replace(report.accepted, output=output, stop_reason="max_iter")
    return dataclasses.replace(report, accepted=run, **changes)  # type: ignore[arg-type]


def _mapped(run: RemeshRun, **output: float | AngleFigures) -> TriedRun:
    """A tried map whose output differs from ``run``'s by ``output``."""
    figures = dataclasses.replace(run.output, **output)  # type: ignore[arg-type]
    return TriedRun(1.0, dataclasses.replace(run, stop_reason="max_iter", output=figures))


def test_nothing_to_improve_gives_the_input_back_and_says_so(tmp_path: Path, capsys) -> None:
    """An equilateral grid: every map makes the 60-degree angles worse, so ``auto`` takes
    the native structure; the output's points are the input's, bit for bit, and the
    summary and the report say so."""
    points, cells = equilateral_grid()
    qcfem.write_surface(tmp_path / "in.vtu", points, cells)
    args = ["remesh", str(tmp_path / "in.vtu"), "-o", str(tmp_path / "out.vtu")]
    assert main([*args, "--report", str(tmp_path / "r.json")]) == 0
    line = [s for s in capsys.readouterr().err.splitlines() if "remesh of " in s][-1]
    assert np.array_equal(meshio.read(tmp_path / "out.vtu").points, points)
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["output_equals_input"] is True and report["worse_than_input"] is False
    assert report["deviation_input_to_output"] == report["deviation_output_to_input"] == 0.0
    assert report["structure"] == "valence*0+native*1"
    assert report["output_cells_below_10_deg"] == report["output_cells_below_30_deg"] == 0
    assert "min angle 60.00 -> 60.00 deg, below 30 deg 0.0% -> 0.0%, " in line
    assert ", no improvement: output = input (" in line
    assert "cells below 10 deg 0 -> 0, below 30 deg 0 -> 0, 0 folds" in line
    tried = [t for t in report["tried"] if t["stop_reason"] != "native"]
    if tried:  # the maps of the blends, each with a smaller smallest angle
        assert all(t["output_min_angle_deg"] < report["input_min_angle_deg"] for t in tried)
        assert "(every blend tried made the smallest angle worse)" in line


def test_a_mesh_of_separate_triangles_says_that_nothing_can_move(tmp_path: Path, capsys) -> None:
    """Every vertex on a boundary (a triangle soup: each cell its own vertices): no map
    is run, the output is the input, and the summary says why (before: "every blend
    tried improved neither figure", after three maps)."""
    points, cells = equilateral_grid()
    soup, separate = points[cells.ravel()], np.arange(cells.size).reshape(cells.shape)
    qcfem.write_surface(tmp_path / "in.vtu", soup, separate)
    args = ["remesh", str(tmp_path / "in.vtu"), "-o", str(tmp_path / "out.vtu")]
    assert main([*args, "--report", str(tmp_path / "r.json")]) == 0
    line = [s for s in capsys.readouterr().err.splitlines() if "remesh of " in s][-1]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["movable_vertices"] == 0 and report["output_equals_input"] is True
    assert [t["stop_reason"] for t in report["tried"]] == ["native"]  # no map
    assert np.array_equal(meshio.read(tmp_path / "out.vtu").points, soup)
    assert "no vertex can move: every vertex is on a boundary and fixed" in line
    assert f"; {len(cells)} components: cells whose shared vertices are duplicated?" in line


def test_unchanged_judged_from_the_figures_or_the_field(unchanged: RemeshReport) -> None:
    """Without the ``unchanged`` field the figures decide (the input's angles, deviation
    0); the field, when set, wins."""
    assert unchanged.output_equals_input and not unchanged.worse_than_input
    blank = dataclasses.replace(unchanged, unchanged=None)
    assert blank.output_equals_input
    moved = dataclasses.replace(unchanged, unchanged=False)
    assert not moved.output_equals_input
    assert moved.verdict() == "neither figure improved"
    assert moved.as_dict()["output_equals_input"] is False


def test_why_the_output_is_the_input(unchanged: RemeshReport) -> None:
    """The reason counts what became of each map tried: folds first, then the deviation
    over max_deviation, then a worse smallest angle; no map at all: the native structure."""
    native = unchanged.accepted
    low = unchanged.input_angles.min_angle_deg
    worse = dataclasses.replace(native.output.angles, min_angle_deg=low - 1.0)
    folded = _mapped(native, folds=2)
    far = _mapped(native, deviation_input_to_output=0.01)
    bad = _mapped(native, angles=worse)
    base = dataclasses.replace(unchanged, unchanged=True, max_deviation=0.005)
    two = dataclasses.replace(base, tried=(folded, folded, TriedRun(0.0, native)))
    assert two.verdict() == "no improvement: output = input (every blend tried folded)"
    mixed = dataclasses.replace(base, tried=(folded, far, bad, TriedRun(0.0, native)))
    assert mixed.unchanged_reason() == (
        "of the 3 maps tried, 1 folded, 1 moved the surface more than max_deviation 0.005, "
        "1 made the smallest angle worse"
    )
    assert "output = input (of the 3 maps tried, 1 folded, " in mixed.summary("a", "b")
    none = dataclasses.replace(base, tried=(TriedRun(0.0, native),), fixed_min_angle_deg=None)
    assert none.unchanged_reason() == (
        "the native structure keeps the input, and the finishing passes moved nothing"
    )
    # the fixture's smallest angle is a corner cell's, of fixed vertices only
    locked = dataclasses.replace(none, fixed_min_angle_deg=low)
    assert locked.unchanged_reason().startswith(
        "no angle is below 30 deg and the smallest is in a cell with no vertex free to move"
    )
    # without max_deviation, a map better on both figures was refused for its deviation
    better = dataclasses.replace(native.output.angles, min_angle_deg=low + 1.0)
    good = dataclasses.replace(native.output, angles=better)
    run = TriedRun(1.0, dataclasses.replace(native, stop_reason="max_iter", output=good))
    assert dataclasses.replace(base, max_deviation=None).rejection(run.run) == (
        "moved the surface more than max_deviation"
    )


def test_a_worse_smallest_angle_is_said(unchanged: RemeshReport) -> None:
    """An explicit structure that lowers the smallest angle from 25.8 to 25.5 degrees:
    the summary and the report say so (issue 25, VTK's nut)."""
    report = dataclasses.replace(
        unchanged, input_angles=_angles(unchanged, min_angle_deg=25.8, share_below_30_deg=0.1)
    )
    worse = _angles(unchanged, min_angle_deg=25.5, share_below_30_deg=0.05)
    report = _with_output(report, worse, structure="equiangular", weight=1.0, unchanged=False)
    assert report.worse_than_input and report.as_dict()["worse_than_input"] is True
    line = report.summary("nut.off", "out.vtu")
    assert "min angle 25.80 -> 25.50 deg, below 30 deg 10.0% -> 5.0%, " in line
    assert (
        "improved: share below 30 deg; smallest angle worse than the input's: 25.80 -> 25.50 "
        "deg, " in line
    )
    # two angles that print alike get the digits that tell them apart
    close = _with_output(report, _angles(unchanged, min_angle_deg=25.799), unchanged=False)
    assert "smallest angle worse than the input's: 25.800 -> 25.799 deg" in close.verdict()


def test_the_summary_says_what_improved_and_counts_the_cells(unchanged: RemeshReport) -> None:
    before = _angles(
        unchanged,
        min_angle_deg=4.0,
        share_below_30_deg=0.2,
        cells_below_10_deg=5,
        cells_below_30_deg=40,
    )
    after = _angles(
        unchanged,
        min_angle_deg=31.0,
        share_below_30_deg=0.0,
        cells_below_10_deg=0,
        cells_below_30_deg=0,
    )
    report = _with_output(dataclasses.replace(unchanged, input_angles=before), after)
    report = dataclasses.replace(report, unchanged=False, seconds=2.0)
    line = report.summary("in.off", "out.vtu")
    assert line == (
        f"remesh of in.off ({report.structure}): min angle 4.00 -> 31.00 deg, below 30 deg "
        "20.0% -> 0.0%, improved: smallest angle and share below 30 deg, cells below 10 deg "
        "5 -> 0, below 30 deg 40 -> 0, 0 folds, deviation 1.00e-03 of the input's size, "
        "2.0 s -> out.vtu"
    )


def test_new_keys_come_last_and_old_figures_still_load(unchanged: RemeshReport) -> None:
    """The cell counts and the verdicts are appended to the report (and to each tried
    run); an angle dict from before the counts loads, and its summary has no counts."""
    figures = unchanged.as_dict()
    assert list(figures)[-11:] == [
        "input_cells_below_10_deg",
        "input_cells_below_30_deg",
        "output_cells_below_10_deg",
        "output_cells_below_30_deg",
        "max_deviation",
        "output_equals_input",
        "worse_than_input",
        "movable_vertices",
        "crease_vertices",
        "fixed_min_angle_deg",
        "crease_vertices_slid",
    ]
    assert list(figures["tried"][-1])[-2:] == [
        "output_cells_below_10_deg",
        "output_cells_below_30_deg",
    ]
    json.dumps(figures)
    old = {k: v for k, v in angle_statistics(*equilateral_grid()).items() if "cells" not in k}
    angles = AngleFigures.from_dict(old)
    assert angles.cells_below_10_deg is None and angles.as_dict() == old
    report = dataclasses.replace(unchanged, input_angles=angles)
    assert "input_cells_below_10_deg" not in report.as_dict()
    assert "cells below" not in report.summary("a", "b")


def test_angle_statistics_count_the_cells_below_10_and_30_degrees() -> None:
    """Triangles whose smallest angles are 5, 20, 45 and 60 degrees: 1 below 10, 2 below
    30; 2 of the 12 angles are below 30."""

    def apex(deg: float) -> list[list[float]]:
        t = np.radians(deg)
        return [[0, 0, 0], [1, 0, 0], [np.cos(t), np.sin(t), 0]]

    corners = [apex(5), apex(20), [[0, 0, 0], [1, 0, 0], [0, 1, 0]], apex(60)]
    points = np.array([c for cell in corners for c in cell], dtype=np.float64)
    figures = angle_statistics(points, np.arange(12).reshape(4, 3))
    assert figures["cells_below_10_deg"] == 1 and figures["cells_below_30_deg"] == 2
    assert isinstance(figures["cells_below_10_deg"], int)
    assert figures["share_below_30_deg"] == pytest.approx(2 / 12)
    assert figures["min_angle_deg"] == pytest.approx(5.0)


def test_cli_warns_when_the_smallest_angle_got_worse(
    tmp_path: Path, capsys, monkeypatch, unchanged: RemeshReport
) -> None:
    """``qcfem remesh --quiet`` still warns, in one line, when the output's smallest angle
    is below the input's."""
    import qcfem.remeshing.driver as driver

    points, cells = equilateral_grid()
    result = qcfem.remesh(points, cells, structure="native")
    worse = _angles(unchanged, min_angle_deg=59.0)
    report = _with_output(unchanged, worse, structure="equiangular", unchanged=False)
    monkeypatch.setattr(
        driver, "remesh", lambda *a, **k: dataclasses.replace(result, report=report)
    )
    qcfem.write_surface(tmp_path / "in.vtu", points, cells)
    args = ["remesh", str(tmp_path / "in.vtu"), "-o", str(tmp_path / "o.vtu"), "--quiet"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "smallest angle is worse than the input's (60.00 -> 59.00 deg)" in err
    assert "with the structure equiangular" in err
