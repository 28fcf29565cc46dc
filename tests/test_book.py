"""The book builds with warnings as errors, and the built pages are complete.

The build itself happens once per session in ``conftest.py`` (``book_build``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from bs4 import BeautifulSoup

if TYPE_CHECKING:
    from conftest import BookBuild

pytestmark = pytest.mark.book

MATHJAX = "_static/vendor/mathjax/tex-mml-chtml.js"
REQUIREJS = "_static/vendor/requirejs/require.js"
WIDGETS = "_static/vendor/@jupyter-widgets/html-manager/dist/embed-amd.js"
OFFLINE = "_static/widgets-offline.js"

# Pages whose first heading we wrote, with a phrase it must contain.
HEADINGS = {
    "book/intro": "Balancing Surprise",
    "book/provenance": "Provenance of the verdicts",
    "book/fidelity": "Fidelity notes",
    "book/reproducing": "Reproducing every figure",
    "book/references": "References",
    "notebooks/00_reproduction_report": "Reproduction report",
    "notebooks/01_sparse_rewards": "Sparse reward",
    "notebooks/02_dynamics": "Learning the dynamics",
    "notebooks/03_surprise": "Surprise",
    "notebooks/04_trpo": "TRPO from scratch",
    "notebooks/05_exploring_by_surprise": "Exploring by surprise",
    "notebooks/06_behaviour_cloning": "Behaviour cloning",
    "notebooks/07_balancing_teacher": "The balancing Teacher",
    "notebooks/08_identical_agents": "Identical Teacher and Student",
    "notebooks/09_heterogeneous_students": "Heterogeneous Students",
    "notebooks/10_what_the_teacher_shows": "What the Teacher shows",
    "notebooks/11_weighing_surprises": "Weighing the two surprises",
    "notebooks/12_scaling_out": "Scaling out",
}

# Anything a page would fetch from another host: scheme-relative or absolute URLs.
REMOTE = re.compile(r"^(?:[a-z][a-z0-9+.-]*:)?//", re.IGNORECASE)


def soup(html: Path, page: str) -> BeautifulSoup:
    return BeautifulSoup((html / f"{page}.html").read_text(encoding="utf8"), "html.parser")


def h1(doc: BeautifulSoup) -> str:
    heading = doc.select_one("main h1") or doc.find("h1")
    assert heading is not None, "page has no h1"
    return heading.get_text(" ", strip=True).rstrip("#").strip()


def test_build_succeeds_without_warnings(book_build: BookBuild) -> None:
    assert book_build.returncode == 0, book_build.log_tail()
    warnings = [line for line in book_build.log.splitlines() if "WARNING:" in line]
    assert not warnings, "\n".join(warnings)
    assert (book_build.html / "index.html").exists()


def test_build_ran_no_notebook(book_build: BookBuild) -> None:
    """The test build must use nbmake's outputs, not execute a second time."""
    assert "Executing notebook" not in book_build.log
    assert "Executed notebook" not in book_build.log


def test_every_toc_page_is_built_with_a_heading(book_html: Path, toc_files: list[str]) -> None:
    for page in toc_files:
        path = book_html / f"{page}.html"
        assert path.exists(), f"{page} was not built"
        assert h1(soup(book_html, page)), f"{page} has an empty h1"


@pytest.mark.parametrize("page, phrase", sorted(HEADINGS.items()))
def test_page_headings(book_html: Path, page: str, phrase: str) -> None:
    assert phrase.lower() in h1(soup(book_html, page)).lower()


def test_chapters_are_numbered(book_html: Path) -> None:
    """The chapters part is numbered, so chapter 1 appears as "1." in the sidebar."""
    nav = soup(book_html, "book/intro").select_one("nav.bd-docs-nav")
    assert nav is not None, "no sidebar navigation"
    link = nav.find("a", href=re.compile(r"01_sparse_rewards\.html$"))
    assert link is not None, "the sidebar does not link chapter 1"
    assert link.get_text(" ", strip=True).startswith("1."), link.get_text()


def test_sidebar_links_every_page(book_html: Path, toc_files: list[str]) -> None:
    nav = soup(book_html, "book/intro").select_one("nav.bd-docs-nav")
    assert nav is not None
    targets = {a["href"].split("#")[0] for a in nav.find_all("a", href=True)}
    for page in toc_files[1:]:  # the root page is the intro itself
        expected = Path(os.path.relpath(f"{page}.html", "book")).as_posix()
        assert expected in targets, f"the sidebar does not link {page} ({sorted(targets)})"


def test_vendored_scripts_are_in_the_site(book_html: Path) -> None:
    for path in (MATHJAX, REQUIREJS, WIDGETS):
        assert (book_html / path).is_file(), f"{path} missing from the built site"
    fonts = book_html / "_static/vendor/mathjax/output/chtml/fonts/woff-v2"
    assert any(fonts.glob("*.woff")), "MathJax's fonts are missing"


def test_pages_load_mathjax_locally(book_html: Path) -> None:
    doc = soup(book_html, "book/intro")
    sources = [s.get("src", "") for s in doc.find_all("script")]
    assert any(src.split("?")[0] == f"../{MATHJAX}" for src in sources), sources
    assert doc.select("div.math, span.math"), "the intro page lost its equations"


def test_widget_pages_load_the_local_widget_manager(book_html: Path) -> None:
    """Pages that embed widget state must load RequireJS and embed-amd.js locally."""
    pages = [
        path
        for path in book_html.rglob("*.html")
        if "application/vnd.jupyter.widget-state+json" in path.read_text(encoding="utf8")
    ]
    names = [path.relative_to(book_html).as_posix() for path in pages]
    assert "notebooks/11_weighing_surprises.html" in names, f"chapter 11 embeds no widgets: {names}"
    for path in pages:
        text = path.read_text(encoding="utf8")
        depth = "../" * (len(path.relative_to(book_html).parts) - 1)
        doc = BeautifulSoup(text, "html.parser")
        sources = [s.get("src", "").split("?")[0] for s in doc.find_all("script")]
        assert depth + REQUIREJS in sources, f"{path.name} lacks local RequireJS"
        assert depth + WIDGETS in sources, f"{path.name} lacks local embed-amd.js"
        # widgets-offline.js configures both, so it has to come first.
        order = [sources.index(depth + name) for name in (OFFLINE, REQUIREJS, WIDGETS)]
        assert order == sorted(order), f"{path.name}: widget scripts out of order"


def test_no_page_refers_to_remote_resources(book_html: Path) -> None:
    """Nothing a page loads by itself (scripts, styles, images, fonts) is remote.

    Links a reader may click (``<a href>``) are allowed to point anywhere.
    """
    offenders = []
    for path in sorted(book_html.rglob("*.html")):
        doc = BeautifulSoup(path.read_text(encoding="utf8"), "html.parser")
        for tag, attr in (
            ("script", "src"),
            ("link", "href"),
            ("img", "src"),
            ("iframe", "src"),
            ("source", "src"),
            ("video", "src"),
            ("audio", "src"),
        ):
            for element in doc.find_all(tag):
                value = element.get(attr)
                if (
                    tag == "link"
                    and "stylesheet" not in element.get("rel", [])
                    and (
                        "preload" not in element.get("rel", [])
                        and "icon" not in element.get("rel", [])
                    )
                ):
                    continue  # rel=next/prev/index/search: navigation, not loaded
                if value and REMOTE.match(value):
                    offenders.append(f"{path.relative_to(book_html)}: <{tag} {attr}={value}>")
        for element in doc.find_all(attrs={"data-jupyter-widgets-cdn": True}):
            value = element["data-jupyter-widgets-cdn"]
            if REMOTE.match(value):
                offenders.append(f"{path.relative_to(book_html)}: widgets CDN {value}")
    for path in sorted((book_html / "_static").rglob("*.css")):
        for url in re.findall(r"url\(\s*['\"]?([^'\")]+)", path.read_text(encoding="utf8")):
            if REMOTE.match(url):
                offenders.append(f"{path.relative_to(book_html)}: url({url})")
    assert not offenders, "\n".join(offenders)


def test_bibliography_and_citations(book_html: Path) -> None:
    references = soup(book_html, "book/references").get_text(" ", strip=True)
    for author in ("Clark", "Achiam", "Houthooft", "Schulman", "Chua"):
        assert author in references, f"{author} missing from the references"
    intro = soup(book_html, "book/intro")
    cited = [a["href"] for a in intro.find_all("a", href=True) if "references.html#" in a["href"]]
    assert cited, "the introduction cites nothing"


def test_framework_figure_is_published(book_html: Path) -> None:
    intro = soup(book_html, "book/intro")
    images = [img["src"] for img in intro.find_all("img", src=True)]
    assert any(src.endswith("framework.png") for src in images), images
    for src in images:
        assert (book_html / "book" / src).resolve().is_file(), f"{src} not in the site"


def test_every_table_a_cell_shows_has_a_title(book_html: Path, toc_files: list[str]) -> None:
    """A table printed by a cell carries its own caption (``report.titled``)."""
    untitled = []
    for page in toc_files:
        for i, table in enumerate(soup(book_html, page).select("div.cell_output table")):
            caption = table.find("caption")
            if caption is None or not caption.get_text(strip=True):
                untitled.append(f"{page}: table {i + 1}")
    assert not untitled, "tables without a title:\n" + "\n".join(untitled)
