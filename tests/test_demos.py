"""The demos and convergence studies run as scripts, serially and (two of them) under mpiexec.

Each demo asserts its own figures (e.g. the Teichmüller map has a narrower
|mu| distribution than the LSCM and no folds, or the observed convergence
rates are near the theory's); here they run with ``QCFEM_DEMO_FAST=1``
(smaller meshes, fewer levels) and pictures go to a temporary folder.  Under
``mpiexec -n 2`` only two cheap scripts run (:data:`PARALLEL`), so that the
suite stays fast; every demo is written to run under MPI.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

FOLDER = Path(__file__).resolve().parents[1] / "demos"
DEMOS = sorted(FOLDER.glob("demo_*.py")) + sorted(FOLDER.glob("convergence_*.py"))
#: The scripts that also run under ``mpiexec -n 2``.
PARALLEL = [FOLDER / "demo_planar_fold.py", FOLDER / "convergence_lsqc.py"]
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def _env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "MPI_", "HYDRA_"))}
    env.update(QCFEM_DEMO_FAST="1", QCFEM_DEMO_OUTPUT=str(tmp_path))
    return env


@pytest.mark.parametrize("demo", DEMOS, ids=[d.stem for d in DEMOS])
def test_demo_serial(demo: Path, tmp_path: Path):
    """The demo runs to the end and writes its pictures."""
    run = subprocess.run(
        [sys.executable, str(demo)],
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    assert list(tmp_path.glob("*.png")), "no picture written"


def test_parallel_demos_exist():
    assert all(p in DEMOS for p in PARALLEL)


@pytest.mark.skipif(not MPIEXEC.exists(), reason="no mpiexec next to the Python executable")
@pytest.mark.parametrize("demo", PARALLEL, ids=[d.stem for d in PARALLEL])
def test_demo_mpiexec(demo: Path, tmp_path: Path):
    """The same demo under ``mpiexec -n 2`` (pictures off: rank 0 already tested)."""
    env = _env(tmp_path)
    env["QCFEM_DEMO_NO_PICTURES"] = "1"
    run = subprocess.run(
        [str(MPIEXEC), "-n", "2", sys.executable, "-m", "mpi4py", str(demo)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
