"""The documentation (docs/) builds without warnings; skips without the docs extra."""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx", reason="the docs extra (sphinx) is not installed")
pytest.importorskip("myst_parser", reason="the docs extra (myst-parser) is not installed")

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_docs_build_without_warnings(tmp_path: Path) -> None:
    """Sphinx with -W: every page and every docstring of the API reference is clean."""
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-W",
            "--keep-going",
            "-q",
            "-b",
            "html",
            "-d",
            str(tmp_path / "doctrees"),
            str(DOCS),
            str(tmp_path / "html"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-4000:]
    assert run.stderr.strip() == "", run.stderr[-4000:]
    api = (tmp_path / "html" / "api.html").read_text()
    for name in ("teichmuller_map_functions", "lsqc_map", "StopRule", "map_fields"):
        assert name in api, name
    conventions = (tmp_path / "html" / "conventions.html").read_text()
    assert "relative to the mean cell area" in conventions
