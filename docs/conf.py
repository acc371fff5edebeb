"""Sphinx configuration of the tdcr-planner site (``make docs`` builds it into ``docs/_build/html``)."""

import os
import sys
from pathlib import Path

import matplotlib

# The gallery runs headless (CI has no screen).
matplotlib.use("Agg")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "docs"))  # cli_parser, for the CLI reference

import tdcr_planner  # noqa: E402

project = "tdcr-planner"
author = "tdcr-planner developers"
copyright = "tdcr-planner developers"
version = release = tdcr_planner.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "sphinxarg.ext",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]

# The API reference: one page per public name, generated from the numpydoc docstrings.
autosummary_generate = True
templates_path = ["_templates"]
autodoc_typehints = "none"  # numpydoc's Parameters sections give the types (and units)
autodoc_default_options = {"member-order": "bysource"}
numpydoc_show_class_members = False  # members are listed by the class template, not numpydoc
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# Markdown pages (method.md, PROTOCOL.md, ...): headings get anchors so in-page links resolve.
myst_heading_anchors = 4
myst_enable_extensions = ["dollarmath", "colon_fence"]
suppress_warnings = ["myst.xref_missing"]

intersphinx_mapping = {
    "python": ("https://docs.python.org/3", None),
    "numpy": ("https://numpy.org/doc/stable", None),
}
# Building must not need the network: intersphinx is consulted only when TDCR_DOCS_ONLINE is set.
if not os.environ.get("TDCR_DOCS_ONLINE"):
    intersphinx_mapping = {}

sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples" / "gallery"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "abort_on_example_error": True,
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
}

html_theme = "pydata_sphinx_theme"
html_title = "tdcr-planner"
html_theme_options = {"navigation_with_keys": False, "show_toc_level": 2}
html_static_path: list[str] = []


def _reexported_data_doc(app, what, name, obj, options, lines):
    """Document ``tp.METHODS``, ``tp.PAPER_START``, ... by the ``#:`` comment where they are defined.

    autodoc looks for a data object's comment in the module named in the directive
    (``tdcr_planner``), which only re-exports them; without this the page would show the
    docstring of the object's type (``Registry``, ``ndarray``).
    """
    parts = name.split(".")
    if what != "data" or len(parts) != 2 or parts[0] != "tdcr_planner":
        return
    from sphinx.pycode import ModuleAnalyzer

    module = "tdcr_planner." + tdcr_planner._LAZY.get(parts[1], "model.robot")
    comment = ModuleAnalyzer.for_module(module).find_attr_docs().get(("", parts[1]))
    if comment:
        lines[:] = list(comment)


def setup(app):
    # Before numpydoc (priority 500), so that it formats the comment found.
    app.connect("autodoc-process-docstring", _reexported_data_doc, priority=400)
