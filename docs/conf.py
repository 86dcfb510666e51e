"""Sphinx configuration of the omniservo documentation (MyST Markdown, autodoc, furo).

Build: ``python3 -m sphinx -W --keep-going -b html docs docs/_build/html``. Before reading the
sources, :func:`generate` writes the pages made from the code into ``docs/generated/``: the
scenario-file reference from the schema (:mod:`omniservo.scenarios.reference`) and the
concepts figure (``docs/figures/unified_model.py``).
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import omniservo  # noqa: E402
from omniservo.scenarios.reference import reference_markdown  # noqa: E402

project = "omniservo"
author = "the omniservo contributors"
copyright = "the omniservo contributors"
version = release = omniservo.__version__

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3
exclude_patterns = ["_build", "**/_build", "Thumbs.db", ".DS_Store"]
html_theme = "furo"
html_title = f"omniservo {release}"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
napoleon_google_docstring = False
napoleon_numpy_docstring = False
suppress_warnings = ["myst.header"]


def generate() -> None:
    """Write the generated pages and figures into ``docs/generated/``."""
    out = HERE / "generated"
    out.mkdir(exist_ok=True)
    page = out / "scenario-reference.md"
    text = reference_markdown()
    if not page.exists() or page.read_text(encoding="utf-8") != text:
        page.write_text(text, encoding="utf-8")
    figure = out / "unified-model.png"
    if not figure.exists():
        runpy.run_path(str(HERE / "figures" / "unified_model.py"))["draw"](figure)


generate()
