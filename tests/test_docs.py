"""The documentation (docs/) builds without warnings; skips without the docs extra.

The demos are rendered into the docs (``docs/conf.py`` converts them with
jupytext), and ``docs/cli.md`` names every flag of every subcommand.
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx", reason="the docs extra (sphinx) is not installed")
pytest.importorskip("myst_parser", reason="the docs extra (myst-parser) is not installed")
pytest.importorskip("jupytext", reason="jupytext (the test extra) renders the demos")

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DEMOS = sorted((ROOT / "demos").glob("demo_*.py")) + sorted(
    (ROOT / "demos").glob("convergence_*.py")
)
SUBCOMMANDS = ("map", "remesh", "info", "example", "convergence")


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
    # every demo is rendered (not run) as a page of its own, listed on demos.html
    assert len(DEMOS) >= 14
    listing = (tmp_path / "html" / "demos.html").read_text()
    for script in DEMOS:
        page = tmp_path / "html" / "demos" / f"{script.stem}.html"
        assert page.exists(), page.name
        html = page.read_text()
        assert "highlight-python" in html, page.name  # the code cells, as code
        assert re.search(rf'href="[^"]*_downloads/[^"]*/{script.name}"', html), page.name
        assert f'href="demos/{script.stem}.html"' in listing, script.stem


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_cli_reference_names_every_flag(command: str) -> None:
    """docs/cli.md names every option that ``qcfem COMMAND --help`` lists."""
    run = subprocess.run(
        [sys.executable, "-m", "qcfem", command, "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    flags = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", run.stdout)) - {"--help"}
    reference = (DOCS / "cli.md").read_text()
    assert f"## qcfem {command}" in reference
    assert f"usage: qcfem {command}" in reference
    missing = sorted(flag for flag in flags if flag not in reference)
    assert not missing, f"docs/cli.md does not mention {missing}"
