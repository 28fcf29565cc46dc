"""Every built page is light, and carries nothing the build left behind by mistake.

**Weight.** A page's weight is its HTML file plus every local file it makes the
browser fetch, found by parsing the HTML: ``<script src>``, ``<link
rel=stylesheet|preload|modulepreload|icon href>``, ``<img src>`` (and
``srcset``), ``<video src|poster>``, ``<audio src>``, ``<source src>``,
``<iframe src>``, ``<embed src>`` and ``<object data>``; and, through the
stylesheets, whatever they ``@import`` and the first source of each
``@font-face`` (the one a browser takes; it fetches a font only when the page
uses it, so this is an upper bound). Each file counts once per page. Media
loaded lazily (``<img loading=lazy>``, ``<video preload=none>``) count too: the
weight is what a reader who scrolls through the whole page fetches. Files that
scripts fetch while they run (MathJax's fonts and extensions, the widgets'
modules) cannot be seen in the HTML and are not counted.

The lightest page must weigh at most 1.5 MB, chapter 9's HTML file at most
1 MB, and no page's HTML may hold a data URI over 200 kB (media belong in files
of their own, which a page can load when they are needed).

Pages also load MathJax (1.2 MB) only where they have maths, and each
notebook page's download button gives the notebook with the build's outputs
(``book/_ext/notebook_downloads.py``), which a reader opens in JupyterLab with
every figure in place, while the page itself links its media as files.

**Junk.** A page's *visible text* is its HTML's text with the content of
``<script>`` (which holds the widgets' state and views as JSON), ``<style>``,
``<template>`` and ``<noscript>`` elements removed, and with a code cell's
*input* removed where it says so below (code may name a log level or a warning
class in earnest; what it printed may not). Junk on a built page is:

* a Python traceback: ``Traceback (most recent call last)`` anywhere in the
  visible text, or any error output of a cell (myst-nb's ``traceback`` class);
* anything a cell wrote to stderr (myst-nb's ``stderr`` output class):
  warnings, log lines and progress bars go there, and a chapter prints what it
  means to say to stdout;
* warning text outside code: ``Warning:`` with the word before it
  (``UserWarning: ...``, ``warnings.warn``'s format) or at the start of a line;
* a stray value in a cell's output: an output that is nothing but a quoted log
  level, such as ``'warning'`` (the value of an expression such as
  ``os.environ.setdefault(...)`` left as a cell's last line), or an object's
  default repr, ``<matplotlib.legend.Legend at 0x7f...>``;
* a log line outside code: a log level (``DEBUG``, ``INFO``, ``WARNING``,
  ``ERROR``, ``CRITICAL``) followed by a ``file.py:line`` or preceded by a
  time stamp (Ray's and ``logging``'s formats), ``INFO:name:`` at the start of
  a line, a Ray worker's ``(pid=...)`` prefix, and in a cell's output any
  log level as a word of its own in capitals (``INFO``, ``[INFO]``);
* a path of the machine that built the book: ``/tmp/``, ``/root/`` or
  ``/home/`` in the visible text (code included), and the absolute path of the
  built sources, of the site or of this repository anywhere in the HTML file,
  scripts and attributes included.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest
from bs4 import BeautifulSoup

REPO = Path(__file__).resolve().parents[1]
LIGHTEST_MAX = 1_500_000  # bytes: the lightest page, everything included
CHAPTER_9 = "notebooks/09_heterogeneous_students"
CHAPTER_9_HTML_MAX = 1_000_000  # bytes: chapter 9's HTML file alone
DATA_URI_MAX = 200_000  # bytes: the longest data URI a page's HTML may hold
MATHJAX = "_static/vendor/mathjax/"
WIDGET_STATE = "application/vnd.jupyter.widget-state+json"

# The elements (and attributes) through which a page fetches a file by itself.
FETCHED = {
    "script": ("src",),
    "img": ("src", "srcset"),
    "video": ("src", "poster"),
    "audio": ("src",),
    "source": ("src", "srcset"),
    "iframe": ("src",),
    "embed": ("src",),
    "object": ("data",),
}
LINK_RELS = {"stylesheet", "preload", "modulepreload", "icon"}
CSS_IMPORT = re.compile(r"@import\s+(?:url\()?\s*['\"]?([^'\")\s;]+)")
CSS_FONT_FACE = re.compile(r"@font-face\s*{([^}]*)}")
CSS_URL = re.compile(r"url\(\s*['\"]?([^'\")]+)['\"]?\s*\)")
DATA_URI = re.compile(r"data:[\w.+-]+/[\w.+-]+(?:;[\w.+-]+=[\w.+-]+)*(?:;base64)?,[\w+/=%.~-]*")
HIDDEN = ("script", "style", "template", "noscript")

TRACEBACK = re.compile(r"Traceback \(most recent call last\)")
WARNING_TEXT = re.compile(r"\b[A-Za-z]*Warning: |^\s*Warning:", re.MULTILINE)
LEVEL = r"(?:DEBUG|INFO|WARNING|ERROR|CRITICAL)"
LOG_LINE = re.compile(
    rf"\b{LEVEL}\b[ \t]+[\w./-]+\.py:\d+"  # Ray: "INFO worker.py:1841 -- Started ..."
    rf"|\d{{4}}-\d\d-\d\d[ T]\d\d:\d\d:\d\d[,.\d]*\s+{LEVEL}\b"  # "2026-01-02 10:00:00,1 INFO"
    rf"|^\s*{LEVEL}:[\w.]*:"  # logging.basicConfig's "INFO:root:..."
    r"|\((?:\w+ )?pid=\d+(?:, ip=[\d.]+)?\)",  # a Ray worker's "(raylet pid=123)" prefix
    re.MULTILINE,
)
OUTPUT_LOG_WORD = re.compile(rf"(?<![\w-]){LEVEL}(?![\w-])")
OBJECT_REPR = re.compile(r"<[\w.]+(?: object)? at 0x[0-9a-fA-F]+>")
QUOTED_LEVEL = re.compile(r"""\s*(['"])(?:debug|info|warning|warn|error|critical)\1\s*""", re.I)
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:tmp|root|home)/")


def _local_file(page: Path, ref: str, site: Path) -> Path | None:
    """The file of the site that ``ref`` (as written in ``page``) names, if any."""
    ref = ref.strip()
    if not ref or ref.startswith("#"):
        return None
    parts = urlsplit(ref)
    if parts.scheme or parts.netloc or not parts.path:
        return None  # data:, https:, //host/...: not a file of the site
    target = (page.parent / unquote(parts.path)).resolve()
    if not target.is_file() or not target.is_relative_to(site.resolve()):
        return None
    return target


def _stylesheet_files(css: Path, site: Path, seen: set[Path]) -> None:
    """Add what ``css`` imports and the first source of each of its fonts."""
    text = css.read_text(encoding="utf8", errors="replace")
    refs = CSS_IMPORT.findall(text)
    for face in CSS_FONT_FACE.findall(text):
        sources = [u for u in CSS_URL.findall(face) if not u.startswith("data:")]
        refs += sources[:1]
    _add_files(css, refs, site, seen)


def _add_files(base: Path, refs: list[str], site: Path, seen: set[Path]) -> None:
    """Add the local files ``refs`` (relative to ``base``) name, and what their
    stylesheets load in turn."""
    for ref in refs:
        target = _local_file(base, ref, site)
        if target is not None and target not in seen:
            seen.add(target)
            if target.suffix == ".css":
                _stylesheet_files(target, site, seen)


def fetched_files(page: Path, site: Path, doc: BeautifulSoup | None = None) -> set[Path]:
    """Every local file ``page`` makes a browser fetch (see the module's docstring)."""
    if doc is None:
        doc = BeautifulSoup(page.read_text(encoding="utf8"), "html.parser")
    refs = []
    for tag, attributes in FETCHED.items():
        for element in doc.find_all(tag):
            for attribute in attributes:
                value = element.get(attribute)
                if not value:
                    continue
                if attribute == "srcset":
                    refs += [item.split()[0] for item in value.split(",") if item.strip()]
                else:
                    refs.append(value)
    for link in doc.find_all("link", href=True):
        if LINK_RELS & set(link.get("rel", [])):
            refs.append(link["href"])
    seen: set[Path] = set()
    _add_files(page, refs, site, seen)
    return seen


@dataclass
class Weight:
    """What one page weighs, in bytes."""

    page: str
    html: int
    files: dict[str, int] = field(default_factory=dict)  # site-relative path: bytes

    @property
    def total(self) -> int:
        return self.html + sum(self.files.values())

    def heaviest(self, n: int = 4) -> str:
        top = sorted(self.files.items(), key=lambda item: -item[1])[:n]
        return ", ".join(f"{name} {size / 1e6:.2f} MB" for name, size in top)


def page_weight(site: Path, page: str) -> Weight:
    path = site / f"{page}.html"
    files = fetched_files(path, site)
    root = site.resolve()
    return Weight(
        page,
        path.stat().st_size,
        {f.relative_to(root).as_posix(): f.stat().st_size for f in sorted(files)},
    )


def weight_table(weights: list[Weight]) -> str:
    rows = [f"{'page':<42} {'HTML':>8} {'total':>8}  heaviest files"]
    rows += [
        f"{w.page:<42} {w.html / 1e6:>6.2f}MB {w.total / 1e6:>6.2f}MB  {w.heaviest()}"
        for w in weights
    ]
    return "\n".join(rows)


def large_data_uris(text: str, limit: int = DATA_URI_MAX) -> list[str]:
    """A short description of each data URI in ``text`` longer than ``limit``."""
    return [
        f"{m.group()[:40]}... ({len(m.group()) / 1e3:.0f} kB)"
        for m in DATA_URI.finditer(text)
        if len(m.group()) > limit
    ]


def _text(element) -> str:
    return element.get_text("", strip=False)


def _without(doc: BeautifulSoup, selector: str) -> BeautifulSoup:
    copy = BeautifulSoup(str(doc), "html.parser")
    for element in copy.select(selector):
        element.decompose()
    return copy


def _excerpt(text: str, match: re.Match) -> str:
    start, end = max(0, match.start() - 60), min(len(text), match.end() + 80)
    return " ".join(text[start:end].split())


def junk_on_page(html: str, own_paths: list[str]) -> list[str]:
    """What counts as junk on a built page (see the module's docstring), each
    with a short excerpt of where it is."""
    found = []
    for own in own_paths:
        if own in html:
            index = html.index(own)
            found.append(f"the build machine's path {own}: {html[index - 60 : index + 80]!r}")
    doc = BeautifulSoup(html, "html.parser")
    for element in doc.find_all(HIDDEN):
        element.decompose()
    visible = _text(doc)
    for pattern, what in ((TRACEBACK, "a traceback"), (MACHINE_PATH, "a path of the machine")):
        found += [f"{what}: {_excerpt(visible, m)!r}" for m in pattern.finditer(visible)]
    for output in doc.select("div.output.traceback, div.output.stderr"):
        kind = "an error output" if "traceback" in output["class"] else "output on stderr"
        found.append(f"{kind}: {' '.join(_text(output).split())[:160]!r}")
    prose = _text(_without(doc, "div.cell_input, .cell_input"))
    found += [f"warning text: {_excerpt(prose, m)!r}" for m in WARNING_TEXT.finditer(prose)]
    found += [f"a log line: {_excerpt(prose, m)!r}" for m in LOG_LINE.finditer(prose)]
    for output in doc.select("div.cell_output div.output"):
        text = _text(output)
        if QUOTED_LEVEL.fullmatch(text):
            found.append(f"a stray output {text.strip()!r}")
        found += [f"a stray object's repr: {m.group()!r}" for m in OBJECT_REPR.finditer(text)]
        for m in OUTPUT_LOG_WORD.finditer(text):
            if not LOG_LINE.search(text):  # reported once, above
                found.append(f"a log level in an output: {_excerpt(text, m)!r}")
    return found


def _own_paths(book_html: Path) -> list[str]:
    src = book_html.parents[2]  # <src>/book/_build/html
    paths = {str(src), str(src.resolve()), str(book_html.resolve()), str(REPO), sys.prefix}
    return sorted(p for p in paths if len(p) > 1)


@pytest.fixture(scope="module")
def weights(book_html: Path, toc_files: list[str]) -> list[Weight]:
    return [page_weight(book_html, page) for page in toc_files]


@pytest.mark.book
def test_the_lightest_page_is_light(weights: list[Weight]) -> None:
    lightest = min(weights, key=lambda w: w.total)
    assert lightest.total <= LIGHTEST_MAX, (
        f"the lightest page, {lightest.page}, weighs {lightest.total / 1e6:.2f} MB "
        f"(at most {LIGHTEST_MAX / 1e6:.1f} MB):\n{weight_table(weights)}"
    )


@pytest.mark.book
def test_chapter_9_html_is_small(book_html: Path, weights: list[Weight]) -> None:
    (chapter,) = [w for w in weights if w.page == CHAPTER_9]
    assert chapter.html <= CHAPTER_9_HTML_MAX, (
        f"{CHAPTER_9}.html is {chapter.html / 1e6:.2f} MB "
        f"(at most {CHAPTER_9_HTML_MAX / 1e6:.1f} MB):\n{weight_table(weights)}"
    )


@pytest.mark.book
def test_no_page_inlines_large_data(book_html: Path, toc_files: list[str]) -> None:
    offenders = []
    for page in toc_files:
        text = (book_html / f"{page}.html").read_text(encoding="utf8")
        offenders += [f"{page}: {uri}" for uri in large_data_uris(text)]
    assert not offenders, "data URIs over 200 kB (move them to files):\n" + "\n".join(offenders)


@pytest.mark.book
def test_no_junk_on_any_page(book_html: Path, toc_files: list[str]) -> None:
    own = _own_paths(book_html)
    found = []
    for page in toc_files:
        html = (book_html / f"{page}.html").read_text(encoding="utf8")
        found += [f"{page}: {junk}" for junk in junk_on_page(html, own)]
    assert not found, "junk on the built pages:\n" + "\n".join(found)


@pytest.mark.book
def test_mathjax_only_where_there_is_maths(book_html: Path, toc_files: list[str]) -> None:
    """MathJax loads on a page with maths (or widgets, whose labels it typesets),
    and nowhere else."""
    wrong = []
    for page in toc_files:
        text = (book_html / f"{page}.html").read_text(encoding="utf8")
        doc = BeautifulSoup(text, "html.parser")
        loads = any(MATHJAX in s.get("src", "") for s in doc.find_all("script"))
        maths = bool(doc.select("span.math, div.math")) or WIDGET_STATE in text
        if loads != maths:
            wrong.append(f"{page}: loads MathJax {loads}, has maths {maths}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.book
def test_notebook_pages_offer_the_notebook_with_outputs(
    book_html: Path, book_src: Path, toc_files: list[str]
) -> None:
    """Each notebook page's download button links the notebook as the build
    rendered it (myst-nb's copy in ``jupyter_execute/``), with its outputs."""
    problems = []
    notebooks = [page for page in toc_files if (book_src / f"{page}.ipynb").is_file()]
    assert notebooks, "the toc lists no notebook"
    for page in notebooks:
        path = book_html / f"{page}.html"
        doc = BeautifulSoup(path.read_text(encoding="utf8"), "html.parser")
        links = [
            a["href"]
            for a in doc.select("a.btn-download-source-button[href]")
            if a["href"].split("?")[0].endswith(".ipynb")
        ]
        if not links:
            problems.append(f"{page}: no download button for its notebook")
            continue
        target = (path.parent / links[0].split("?")[0]).resolve()
        if not target.is_file():
            problems.append(f"{page}: the download {links[0]} is not in the site")
            continue
        cells = json.loads(target.read_text(encoding="utf8"))["cells"]
        if not any(cell.get("outputs") for cell in cells if cell["cell_type"] == "code"):
            problems.append(f"{page}: the downloaded notebook has no outputs")
        rendered = book_html.parent / "jupyter_execute" / f"{page}.ipynb"
        if rendered.is_file() and rendered.read_bytes() != target.read_bytes():
            problems.append(f"{page}: the download is not the notebook the build rendered")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("html", "expected"),
    [
        ("<p>All fine, INFO in prose is a word.</p>", []),
        (
            "<div class='cell_output'><div class='output'><pre>'warning'</pre></div></div>",
            ["stray"],
        ),
        ("<pre>2026-01-02 10:00:01,123\tINFO worker.py:1841 -- Started</pre>", ["log line"]),
        ("<div class='cell_output'><div class='output'><pre>x INFO y</pre></div></div>", ["level"]),
        ("<p>/x/a.py:3: UserWarning: careful</p>", ["warning text"]),
        ("<div class='cell_input'><pre># INFO worker.py:1 and UserWarning: ok</pre></div>", []),
        ("<pre>Traceback (most recent call last):</pre>", ["traceback"]),
        (
            "<pre>INFO worker.py:1918 -- Connecting to existing Ray cluster at /tmp/ray</pre>",
            ["path of the machine", "log line"],
        ),
        (
            "<div class='cell_output'><div class='output'><pre>[INFO] started</pre></div></div>",
            ["level"],
        ),
        (
            "<div class='cell_output'><div class='output'>"
            "<pre>&lt;matplotlib.legend.Legend at 0x7f3a2c&gt;</pre></div></div>",
            ["repr"],
        ),
        ("<p>saved to /tmp/run/x</p>", ["path of the machine"]),
        ('<script>{"path": "/tmp/x"}</script>', []),
        ("<div class='output stderr'><pre>50%|###</pre></div>", ["stderr"]),
    ],
)
def test_the_junk_finder_finds_junk(html: str, expected: list[str]) -> None:
    """The finder itself: each kind of junk is found, and what is not junk is not."""
    found = junk_on_page(html, ["/nowhere/build"])
    assert len(found) == len(expected), found
    for junk, word in zip(found, expected, strict=True):
        assert word in junk, found
