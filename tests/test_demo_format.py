"""The demos are jupytext percent scripts that open as notebooks with a narrative.

Each demo (``demos/demo_*.py``, ``demos/convergence_*.py``) must read as a
notebook (``jupytext``), start with a markdown cell whose level-1 title is
followed by text naming the paper figures it mirrors, explain itself in more
markdown cells between the code, and have no empty code cell.  Running them
is ``tests/test_demos.py``.
"""

import re
from pathlib import Path

import jupytext
import pytest

FOLDER = Path(__file__).resolve().parents[1] / "demos"
DEMOS = sorted([*FOLDER.glob("demo_*.py"), *FOLDER.glob("convergence_*.py")])


def test_there_are_demos():
    assert len(DEMOS) >= 3


@pytest.mark.parametrize("demo", DEMOS, ids=[d.stem for d in DEMOS])
def test_percent_notebook_with_narrative(demo: Path):
    notebook = jupytext.read(demo)
    assert notebook.metadata["jupytext"]["text_representation"]["format_name"] == "percent"
    cells = notebook.cells
    first = cells[0]
    assert first.cell_type == "markdown", "the first cell must be the narrative"
    assert re.match(r"# \S", first.source), "the first cell opens with a '# Title'"
    if demo.stem.startswith("demo_"):
        assert re.search(r"\bFig(s?\.|ures?)\s*\d", first.source), "name the paper's figure(s)"
    code = [c for c in cells if c.cell_type == "code"]
    markdown = [c for c in cells if c.cell_type == "markdown"]
    assert code and all(c.source.strip() for c in code), "an empty code cell"
    assert len(markdown) >= 2, "explain the steps in markdown cells between the code"
