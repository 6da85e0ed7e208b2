"""Sphinx configuration: the API reference from the numpydoc docstrings, and the
Markdown pages (model, decisions, tutorials) through myst-parser.

Build: ``sphinx-build -W -b html docs docs/_build/html`` (a test does this).
"""

# hycosim is imported as installed (``pip install -e .``): its rooms map into one namespace.
project = "hycosim"
author = "hycosim developers"
copyright = "hycosim developers"  # noqa: A001 - Sphinx reads this name
extensions = ["sphinx.ext.autodoc", "sphinx.ext.mathjax", "numpydoc", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc sections say the types
html_theme = "alabaster"
