"""Drop inline scripts that Sphinx 7 writes into a page twice.

An extension that adds an inline script (``app.add_js_file(None, body=...)``)
after the HTML builder has started gets it registered twice under Sphinx 7.4:
once with the file name ``None`` and once, replayed from the registry, with
``''``. The two look different to Sphinx, so both reach the page. For
sphinx-thebe's configuration, which declares ``const THEBE_JS_URL``, the second
copy is a JavaScript error on every page. This keeps the first copy of each.
"""

from __future__ import annotations

from typing import Any

from sphinx.application import Sphinx


def _key(script: Any) -> tuple:
    filename = getattr(script, "filename", script) or ""
    attributes = getattr(script, "attributes", {})
    return (str(filename), tuple(sorted((k, str(v)) for k, v in attributes.items())))


def dedupe_scripts(
    app: Sphinx, pagename: str, templatename: str, context: dict, doctree
) -> None:
    scripts = context.get("script_files")
    if not scripts:
        return
    seen: set[tuple] = set()
    unique = []
    for script in scripts:
        key = _key(script)
        if key not in seen:
            seen.add(key)
            unique.append(script)
    # A new list: the builder's own list is restored after each page anyway.
    context["script_files"] = unique


def setup(app: Sphinx) -> dict[str, Any]:
    # Late, after the handlers that add per-page scripts (myst-nb's widgets).
    app.connect("html-page-context", dedupe_scripts, priority=900)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
