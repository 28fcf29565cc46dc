"""Number, caption and describe the figures that the chapters draw.

Each matplotlib figure a chapter shows is a PNG that carries two text fields
(``surprise_lib.chapters.figure_text``): ``Title`` and ``Description``. Here each such
image in a cell's output becomes a numbered figure whose caption is the title
(its ``$...$`` typeset as maths) and whose alt text is the description, in
place of the image's file name. Images without those fields are left alone.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from docutils import nodes
from PIL import Image
from sphinx.application import Sphinx


def _in_cell_output(node: nodes.Node) -> bool:
    parent = node.parent
    while parent is not None:
        if (
            isinstance(parent, nodes.Element)
            and parent.get("nb_element") == "mime_bundle"
        ):
            return True
        parent = parent.parent
    return False


def _words(path: Path) -> tuple[str, str] | None:
    if path.suffix.lower() != ".png" or not path.is_file():
        return None
    with Image.open(path) as image:
        text = dict(getattr(image, "text", {}) or {})
    if not text.get("Description"):
        return None
    return text.get("Title", ""), text["Description"]


def _caption(title: str) -> nodes.caption:
    caption = nodes.caption()
    for part in re.split(r"(\$[^$]+\$)", title):
        if len(part) > 2 and part.startswith("$") and part.endswith("$"):
            caption += nodes.math(part, part[1:-1])
        elif part:
            caption += nodes.Text(part)
    return caption


def caption_figures(app: Sphinx, doctree: nodes.document) -> None:
    docname = app.env.docname
    count = 0
    for image in list(doctree.findall(nodes.image)):
        if not _in_cell_output(image):
            continue
        # Before Sphinx collects the image its uri is "/<path from the source
        # root>"; after, it is that path without the slash and the original is kept.
        uri = image.get("original_uri", image["uri"])
        words = _words(Path(app.env.relfn2path(uri, docname)[1]))
        if words is None:
            continue
        title, description = words
        count += 1
        figure = nodes.figure(classes=["cell-figure"])
        figure["ids"] = [nodes.make_id(f"cell-figure-{count}")]
        shown = image.deepcopy()
        shown["alt"] = description
        figure += shown
        figure += _caption(title)
        image.replace_self(figure)


def setup(app: Sphinx) -> dict[str, Any]:
    app.connect("doctree-read", caption_figures)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
