"""Each chapter's download button gives its notebook with the build's outputs.

The theme's download button (``.ipynb``) links the copy of the page's source
that Sphinx puts in ``_sources/``: for a notebook, the committed file, which
has no outputs. myst-nb writes the notebook it rendered, outputs included
(executed by this build, or as they were when execution is off), to
``jupyter_execute/`` beside the site. When the build has finished, that
notebook replaces the source's copy, so that a reader downloads the chapter as
the page shows it, and can open it in JupyterLab with every figure in place.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from sphinx.application import Sphinx
from sphinx.util import logging

logger = logging.getLogger(__name__)

EXECUTED = "jupyter_execute"  # myst_nb.sphinx_ext.OUTPUT_FOLDER


def _source_copy(app: Sphinx, docname: str) -> str | None:
    """Where Sphinx copies ``docname``'s source under ``_sources/`` (as its HTML
    builder names it), or None when the page is no notebook or has no copy."""
    suffix = str(app.env.doc2path(docname, False))[len(docname) :]
    if suffix != ".ipynb" or not app.config.html_copy_source:
        return None
    name = docname + suffix
    if suffix != app.config.html_sourcelink_suffix:
        name += app.config.html_sourcelink_suffix
    return name


def publish_executed(app: Sphinx, exception: Exception | None) -> None:
    if exception is not None or app.builder.format != "html":
        return
    outdir = Path(app.outdir)
    executed = outdir.parent / EXECUTED
    for docname in sorted(app.env.found_docs):
        source = _source_copy(app, docname)
        if source is None:
            continue
        notebook = executed.joinpath(*f"{docname}.ipynb".split("/"))
        target = outdir.joinpath("_sources", *source.split("/"))
        if not notebook.is_file():
            logger.warning(
                "%s: no rendered notebook at %s to offer for download",
                docname,
                notebook,
            )
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(notebook, target)


def setup(app: Sphinx) -> dict[str, Any]:
    app.connect("build-finished", publish_executed)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
