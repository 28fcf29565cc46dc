"""Leave out the PyData theme's Font Awesome script (1.5 MB on every page).

The theme's stylesheet carries Font Awesome as a web font (its ``@font-face``
rules and one ``.fa-<name>:before`` rule per icon), and every icon the theme
shows is an ``<i class="fa-solid fa-...">`` that the font draws. The script
``_static/scripts/fontawesome.js`` is there only so that a site can register
icons of its own (the theme's template says so), which this book does not: it
would redraw the same icons as inline SVG after downloading 1.5 MB. The theme
writes the script's tag from a template macro, not through ``app.add_js_file``,
so it is taken out of each rendered page here.
"""

from __future__ import annotations

import re
from typing import Any

from sphinx.application import Sphinx

FONTAWESOME_SCRIPT = re.compile(
    r"[ \t]*(?:<!--[^>]*custom icons[^>]*-->\s*)?"
    r"<script\b[^>]*\bsrc=\"[^\"]*_static/scripts/fontawesome\.js(?:\?[^\"]*)?\"[^>]*>"
    r"\s*</script>[ \t]*\n?"
)


def without_fontawesome_js(html: str) -> str:
    """``html`` with the tag that loads the theme's fontawesome.js removed."""
    return FONTAWESOME_SCRIPT.sub("", html)


def wrap_renderer(app: Sphinx) -> None:
    templates = getattr(app.builder, "templates", None)
    if templates is None or getattr(templates, "_without_fontawesome", False):
        return
    render = templates.render

    def render_page(template: str, context: dict) -> str:
        return without_fontawesome_js(render(template, context))

    templates.render = render_page
    templates._without_fontawesome = True


def setup(app: Sphinx) -> dict[str, Any]:
    # The HTML builder makes its template renderer before this event.
    app.connect("builder-inited", wrap_renderer)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
