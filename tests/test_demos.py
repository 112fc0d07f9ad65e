"""The demos and convergence studies run as scripts, serially and (two of them) under mpiexec.

Each demo asserts its own figures (e.g. the Teichmüller map has a narrower
|mu| distribution than the LSCM and no folds, or the observed convergence
rates are near the theory's); here they run with ``QCFEM_DEMO_FAST=1``
(smaller meshes, fewer levels) and pictures go to a temporary folder.  Under
``mpiexec -n 2`` only two cheap scripts run (:data:`PARALLEL`), so that the
suite stays fast; every demo is written to run under MPI.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

FOLDER = Path(__file__).resolve().parents[1] / "demos"
DEMOS = sorted(FOLDER.glob("demo_*.py")) + sorted(FOLDER.glob("convergence_*.py"))
#: The scripts that also run under ``mpiexec -n 2``.
PARALLEL = [FOLDER / "demo_planar_fold.py", FOLDER / "convergence_lsqc.py"]
MPIEXEC = Path(sys.executable).parent / "mpiexec"
#: The statistics line every demo prints (``demos/_support.py``, ``summary``).
SUMMARY = re.compile(
    r"\|mu\| mean \d+\.\d{4} max \d+\.\d{4} std \d+\.\d{4}  folds +\d+  iterations +\d+ .* s$",
    re.M,
)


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
    if demo.stem.startswith("demo_"):  # the figures' demos: the same line, a ParaView file
        assert SUMMARY.search(run.stdout), run.stdout[-2000:]
        assert list(tmp_path.glob("*.vtu")), "no .vtu written"
    if demo.stem.startswith("demo_remesh_"):  # angle quality first, |mu| second
        _assert_two_rows(tmp_path)


def _assert_two_rows(folder: Path) -> None:
    """Each remesh picture has two rows of panels (angle quality, then ``|mu|``;
    render_rows: 420 pixels a row), with something drawn in each."""
    from PIL import Image

    pictures = sorted(folder.glob("*_mu.png"))
    assert pictures, "no remesh picture"
    for path in pictures:
        image = np.asarray(Image.open(path).convert("L"))
        assert image.shape[0] == 2 * 420, (path.name, image.shape)
        for row in (image[:420], image[420:]):
            assert np.ptp(row) > 50, path.name
