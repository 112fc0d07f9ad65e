"""Sphinx configuration of the qcfem documentation (``sphinx-build -W docs docs/_build``).

The demos (``demos/demo_*.py``, ``demos/convergence_*.py``) are jupytext
percent scripts.  As dolfinx does with its own demos, each is converted to a
MyST Markdown page at build time, into ``docs/demos/`` (generated, ignored by
git), and listed by ``docs/demos.md``.  They are not executed: the code cells
are shown as code, with a link to download the script.
"""

from pathlib import Path

import jupytext
from docutils.parsers.rst import directives
from sphinx.application import Sphinx
from sphinx.directives.code import CodeBlock

import qcfem

project = "qcfem"
author = "qcfem developers"
release = qcfem.__version__
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
html_theme = "alabaster"

# Docstrings write |mu| in prose; in reStructuredText that is a substitution reference.
rst_prolog = r"""
.. |mu| replace:: \|mu\|
"""

DOCS = Path(__file__).resolve().parent
DEMOS = DOCS.parent / "demos"
GENERATED = DOCS / "demos"


def demo_scripts() -> list[Path]:
    """The demo scripts rendered in the documentation, in the order of ``docs/demos.md``."""
    return sorted(DEMOS.glob("demo_*.py")) + sorted(DEMOS.glob("convergence_*.py"))


def convert_demos() -> None:
    """Write ``docs/demos/NAME.md`` (MyST) for every demo script, without running it.

    The first Markdown cell (the title) is followed by a download link to the
    script; a page is rewritten only when its text changes, so that Sphinx
    rebuilds only what changed.
    """
    GENERATED.mkdir(exist_ok=True)
    for script in demo_scripts():
        notebook = jupytext.read(script)
        link = f"Download the script: {{download}}`{script.name} <../../demos/{script.name}>`"
        for cell in notebook.cells:
            if cell.cell_type == "markdown":
                title, _, rest = cell.source.partition("\n")
                cell.source = f"{title}\n\n{link}\n{rest}"
                break
        text = jupytext.writes(notebook, fmt="md:myst")
        page = GENERATED / f"{script.stem}.md"
        if not page.exists() or page.read_text() != text:
            page.write_text(text)


class CodeCell(CodeBlock):
    """``{code-cell}`` of a jupytext MyST page, shown as Python code and not executed.

    myst-nb would execute the cells; the documentation only shows them.
    """

    required_arguments = 0
    optional_arguments = 1
    option_spec = {**CodeBlock.option_spec, "tags": directives.unchanged}

    def run(self) -> list:
        self.arguments = ["python"]
        self.options.pop("tags", None)
        return super().run()


convert_demos()


def setup(app: Sphinx) -> None:
    """Register the ``code-cell`` directive of the generated demo pages."""
    app.add_directive("code-cell", CodeCell)
