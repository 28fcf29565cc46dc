"""Let a Markdown link point at one entry of the bibliography.

JupyterLab (jupyterlab-myst) cannot read a BibTeX file, so the chapters cite
with ordinary links that read the same in JupyterLab and in the book, such as
``[Clark et al. (2024)](../book/references.md#cite-clark2024adaptive)``. The
bibliography gives each entry the id ``cite-<key>`` (``bibtex_cite_id`` in
``_config.yml``); this registers those ids as link targets of their page, as
MyST registers heading anchors, so that such a link resolves to its entry and
a link to a key that is not in the bibliography still fails the build.
"""

from __future__ import annotations

from typing import Any

from docutils import nodes
from sphinx.application import Sphinx

PREFIX = "cite-"


def register_entries(app: Sphinx, doctree: nodes.document) -> None:
    ids = [i for i in doctree.ids if i.startswith(PREFIX)]
    if not ids:
        return
    slugs = app.env.metadata[app.env.docname].setdefault("myst_slugs", {})
    for target in ids:
        slugs.setdefault(target, (0, target, target[len(PREFIX) :]))


def setup(app: Sphinx) -> dict[str, Any]:
    app.connect("doctree-read", register_entries)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
