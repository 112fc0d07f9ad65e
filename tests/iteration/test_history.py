"""``--history-file``: the iterates of the QC Iteration as a ParaView time series."""

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.spatial import cKDTree

from qcfem import examples, teichmuller_map
from qcfem.errors import InputError
from qcfem.iteration.history import HistoryWriter


def _series(path: Path) -> tuple[np.ndarray, dict[str, list[np.ndarray]]]:
    """The mesh positions and, per field, the arrays of every time step, from the HDF5 file."""
    with h5py.File(path.with_suffix(".h5"), "r") as f:
        x = f["Mesh/mesh/geometry"][:]
        fields = {
            name: [group[k][:] for k in sorted(group, key=float)]
            for name, group in f["Function"].items()
        }
    return x, fields


@pytest.fixture(scope="module")
def sector_run(tmp_path_factory):
    """The C-shaped sector from its folded LSCM start, 25 iterations, with a history."""
    points, cells, target = examples.sector(8)
    path = tmp_path_factory.mktemp("history") / "sector.xdmf"
    result = teichmuller_map(points, cells, target=target, max_iter=25, tol=0, history_file=path)
    return points, result, path


def test_every_iterate_is_a_time_step(sector_run):
    """One step per iteration; each step's |mu| max/mean and folds are the record's."""
    points, result, path = sector_run
    assert path.exists() and path.with_suffix(".h5").exists()
    x, fields = _series(path)
    assert set(fields) == {"displacement", "mu_abs", "K", "folded"}
    assert len(fields["mu_abs"]) == len(result.history) == 25
    assert result.history[0].folds > 0  # the LSCM start folds: 'folded' has something to show
    for record, mu_abs, K, folded in zip(
        result.history, fields["mu_abs"], fields["K"], fields["folded"], strict=True
    ):
        assert mu_abs.max() == pytest.approx(record.mu_abs_max, rel=1e-12)
        assert mu_abs.mean() == pytest.approx(record.mu_abs_mean, rel=1e-12)
        assert int(folded.sum()) == record.folds
        a = mu_abs[:, 0]
        assert np.allclose(K[:, 0], (1 + a) / np.abs(1 - a), rtol=1e-12)


def test_best_iterate_is_in_the_series(sector_run):
    """Source plus the best iterate's displacement is the returned map, vertex by vertex."""
    points, result, path = sector_run
    x, fields = _series(path)
    best = result.report["best_iteration"]
    order = cKDTree(points).query(x)[1]  # the file's vertices in input numbering
    assert np.allclose(points[order], x, rtol=0, atol=1e-12 * np.ptp(points))
    image = x + fields["displacement"][best]
    size = np.ptp(points, axis=0).max()
    assert np.abs(image - result.points[order]).max() <= 1e-12 * size


def test_bp_series(tmp_path):
    """ADIOS2 VTX: one .bp folder for the displacement, one for the cell fields."""
    points, cells, target = examples.sector(6)
    path = tmp_path / "run.bp"
    teichmuller_map(points, cells, target=target, max_iter=3, tol=0, history_file=path)
    assert path.is_dir() and (tmp_path / "run-cells.bp").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run-cells.bp", "run.bp"]


def test_failed_run_leaves_no_file(tmp_path):
    """An iteration that fails half-way leaves neither the series nor its temporary files."""
    points, cells, target = examples.sector(6)

    def stop(record):
        if record.iteration == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        teichmuller_map(
            points, cells, target=target, max_iter=10, tol=0, callback=stop,
            history_file=tmp_path / "run.xdmf",
        )  # fmt: skip
    assert list(tmp_path.iterdir()) == []


def test_wrong_suffix_is_refused_before_any_work(tmp_path):
    with pytest.raises(InputError, match=r"\.xdmf .*\.bp"):
        HistoryWriter(tmp_path / "run.vtu")


def test_cli_history_file(tmp_path):
    """``qcfem map --history-file``; with ``--method lsqc`` it is an error (exit 2)."""
    cli = [sys.executable, "-m", "qcfem"]
    run = subprocess.run(
        [*cli, "example", "cylinder", "-o", str(tmp_path)], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    src, tgt = tmp_path / "cylinder.vtu", tmp_path / "cylinder-target.vtu"
    args = [*cli, "map", str(src), "--target", str(tgt), "-o", str(tmp_path / "m.vtu"), "--quiet"]
    run = subprocess.run(
        [*args, "--max-iter", "4", "--tol", "0", "--history-file", str(tmp_path / "h.xdmf")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert len(_series(tmp_path / "h.xdmf")[1]["mu_abs"]) == 4
    bad = subprocess.run(
        [*args, "--method", "lsqc", "--history-file", str(tmp_path / "x.xdmf")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "--history-file" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.xdmf").exists()
