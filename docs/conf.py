"""Sphinx configuration: ``make docs`` builds docs/_build/html with warnings as errors.

The API reference (api.rst) is autodoc + napoleon over the package's Google-style
docstrings; the pages are the Markdown files beside this one, read by MyST."""

import re

project = "pfhdp-torch"
author = "pfhdp-torch contributors"
copyright = "the pfhdp-torch contributors, MIT licence"
release = "0.1.0"

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]

autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_google_docstring = True
napoleon_numpy_docstring = False

# Markdown: headings get anchors (`page.md#section` links), tables and $-free text as is
myst_heading_anchors = 3
# the pages link to files of the repository (tests/…, benchmarks/…), which Sphinx cannot
# resolve as documents; they stay plain text links
suppress_warnings = ["myst.xref_missing"]

html_theme = "alabaster"
html_static_path: list[str] = []

_BAR = re.compile(r"(?<!\\)\|")


def _escape_bars(app, what, name, obj, options, lines):
    """|Θ| in a docstring means a set's size, not a reST substitution: escape every bar
    outside ``inline literals``."""
    for i, line in enumerate(lines):
        parts = line.split("``")
        parts[::2] = [_BAR.sub(r"\|", p) for p in parts[::2]]
        lines[i] = "``".join(parts)


def setup(app):
    from pygments.lexers.special import TextLexer

    app.connect("autodoc-process-docstring", _escape_bars)
    app.add_lexer("csv", TextLexer)  # the CSV examples of traces.md, shown as they are
