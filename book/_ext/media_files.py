"""Move large media out of the pages into files that load when they are needed.

A chapter shows an animation as an ``<img>`` whose ``src`` is a data URI
(``surprise_lib.chapters.animation.Animation``), so that the notebook stays
self-contained in JupyterLab. Copied as they are into a page, a few of them
weigh megabytes that a reader downloads before seeing the first line. Here,
while each page is written, every ``<img>``, ``<video>``, ``<audio>`` or
``<source>`` whose ``src`` (or ``poster``) is a data URI of at least
``media_files_min_size`` characters has the data written to
``_images/media-<hash>.<ext>`` (one file per distinct content, shared by the
pages that show it) and the attribute pointed at that file. The image then
loads lazily (``loading="lazy"``, as it nears the window) and a video waits
for a click (``preload="none"``). Only the page's body is touched; data URIs
inside scripts (the widgets' state) are left alone.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import mimetypes
import os
import re
from pathlib import Path
from typing import Any

from sphinx.application import Sphinx
from sphinx.util import logging

logger = logging.getLogger(__name__)

MEDIA_DIR = "_images"
EXTENSIONS = {
    "image/webp": ".webp",
    "image/gif": ".gif",
    "image/png": ".png",
    "image/jpeg": ".jpg",
    "image/svg+xml": ".svg",
    "video/mp4": ".mp4",
    "video/webm": ".webm",
    "video/ogg": ".ogv",
    "audio/mpeg": ".mp3",
    "audio/ogg": ".ogg",
    "audio/wav": ".wav",
}
MEDIA_TAG = re.compile(r"<(?P<name>img|video|audio|source)\b[^>]*>", re.IGNORECASE)
DATA_ATTRIBUTE = re.compile(
    r"\b(?P<attr>src|poster)=(?P<q>[\"'])data:(?P<mime>[\w.+-]+/[\w.+-]+)"
    r"(?:;[\w.+-]+=[\w.+-]+)*;base64,(?P<data>[A-Za-z0-9+/=\s]*)(?P=q)",
    re.IGNORECASE,
)


def _extension(mime: str) -> str:
    return EXTENSIONS.get(mime.lower()) or mimetypes.guess_extension(mime) or ".bin"


def _write_once(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` unless it is there already (names are hashes
    of the content); through a temporary file, so that no reader (or parallel
    writer) ever sees half a file."""
    if path.is_file() and path.stat().st_size == len(data):
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _with_attribute(tag: str, name: str, value: str) -> str:
    """``tag`` with ``name="value"`` added after the element's name, unless set."""
    if re.search(rf"\s{name}\s*=", tag, re.IGNORECASE):
        return tag
    head = re.match(r"<\w+", tag)
    assert head is not None
    return f'{tag[: head.end()]} {name}="{value}"{tag[head.end() :]}'


def move_media(body: str, outdir: Path, pathto, min_size: int) -> tuple[str, int]:
    """``body`` with each large data URI of a media element replaced by a file
    written under ``outdir``; ``pathto(name, 1)`` gives a file's URL from the
    page. Also returns how many were moved."""
    moved = 0

    def replace_attribute(match: re.Match) -> str:
        nonlocal moved
        if len(match.group("data")) < min_size:
            return match.group()
        try:
            data = base64.b64decode("".join(match.group("data").split()), validate=True)
        except binascii.Error:
            return match.group()
        digest = hashlib.sha256(data).hexdigest()[:20]
        name = f"{MEDIA_DIR}/media-{digest}{_extension(match.group('mime'))}"
        _write_once(outdir / name, data)
        moved += 1
        quote = match.group("q")
        return f"{match.group('attr')}={quote}{pathto(name, 1)}{quote}"

    def replace_tag(match: re.Match) -> str:
        tag = DATA_ATTRIBUTE.sub(replace_attribute, match.group())
        element = match.group("name").lower()
        if element == "img" and tag != match.group():
            tag = _with_attribute(
                _with_attribute(tag, "loading", "lazy"), "decoding", "async"
            )
        elif element == "video":
            tag = _with_attribute(tag, "preload", "none")
        return tag

    return MEDIA_TAG.sub(replace_tag, body), moved


def media_out_of_page(
    app: Sphinx, pagename: str, templatename: str, context: dict, doctree
) -> None:
    body = context.get("body")
    if not body or "data:" not in body or app.builder.format != "html":
        return
    context["body"], moved = move_media(
        body, Path(app.outdir), context["pathto"], app.config.media_files_min_size
    )
    if moved:
        logger.verbose("%s: %d media moved into %s/", pagename, moved, MEDIA_DIR)


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_config_value("media_files_min_size", 20_000, "html", types=[int])
    app.connect("html-page-context", media_out_of_page)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
