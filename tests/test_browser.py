"""A real browser reads the built site from disk, with no network.

Headless Debian chromium, driven by Playwright's Python package, opens the
``file://`` pages of the build shared with ``test_book.py`` and checks what a
reader sees: headings, loaded images, rendered equations, working navigation
and widgets, and that no page asked for anything it could not have.
"""

from __future__ import annotations

import base64
import io
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlparse

import browsers
import pytest
from page_fit import FIGURES_JS, MATH_DONE_JS, OPEN_ALL_JS, OVERFLOW_JS
from PIL import Image
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from surprise_lib.chapters import figure_text

pytestmark = pytest.mark.browser

INTRO = "book/intro.html"
CHAPTER_1 = "notebooks/01_sparse_rewards.html"
CHAPTER_11 = "notebooks/11_weighing_surprises.html"
TIMEOUT_MS = 30_000
IDLE_MS = 5_000
LOCAL_SCHEMES = ("file:", "data:", "blob:", "about:")


@dataclass
class Traffic:
    """Everything a page did that a reader offline would trip over."""

    failed: list[str] = field(default_factory=list)
    remote: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def problems(self) -> list[str]:
        return (
            [f"failed request: {x}" for x in self.failed]
            + [f"non-local request: {x}" for x in self.remote]
            + [f"page error: {x}" for x in self.errors]
        )


@pytest.fixture(scope="session")
def book_html(request: pytest.FixtureRequest) -> Path:
    """The built site: the session's build (conftest's ``book_build``), or, with
    ``BOOK_HTML`` set, a site already built from the sources in ``BOOK_SRC``
    (``BOOK_SRC=/tmp/b BOOK_HTML=/tmp/b/book/_build/html pytest
    tests/test_browser.py`` checks an old build again without building)."""
    given = os.environ.get("BOOK_HTML")
    if given:
        html = Path(given).resolve()
        if not (html / "index.html").exists():
            pytest.fail(f"BOOK_HTML={given} holds no index.html")
        return html
    build = request.getfixturevalue("book_build")
    if build.returncode != 0 or not (build.html / "index.html").exists():
        pytest.fail(f"the book build failed (exit code {build.returncode}):\n{build.log_tail()}")
    return build.html


# Module scope: Playwright's sync API cannot start a second instance while one
# is running, and the JupyterLab test starts its own after this module.
@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    yield from browsers.launch("browser tests")


@pytest.fixture()
def open_page(browser, book_html: Path):
    """Open a page of the built site; yields (page, traffic) and checks the traffic."""
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    traffic = Traffic()

    def on_request(request) -> None:
        if not request.url.startswith(LOCAL_SCHEMES):
            traffic.remote.append(request.url)

    def on_response(response) -> None:
        if response.status >= 400:
            traffic.failed.append(f"{response.status} {response.url}")

    def on_failed(request) -> None:
        traffic.failed.append(f"{request.url} ({request.failure})")

    # Nothing may leave the machine: abort every non-local request (and record it).
    context.route(lambda url: not url.startswith(LOCAL_SCHEMES), lambda route: route.abort())
    context.on("request", on_request)
    context.on("response", on_response)
    context.on("requestfailed", on_failed)

    def opener(relative: str):
        path = book_html / relative
        assert path.exists(), f"{relative} was not built"
        page = context.new_page()
        page.on("pageerror", lambda error: traffic.errors.append(str(error)))
        page.on("console", lambda m: traffic.errors.append(m.text) if m.type == "error" else None)
        page.set_default_timeout(TIMEOUT_MS)
        page.goto(path.as_uri(), wait_until="load")
        # Let scripts started by the load (MathJax, widgets) fetch what they need.
        # Playwright's idle detection can miss the end of a request served from
        # the memory cache, so a page that never looks idle is not an error; the
        # tests wait for what they check explicitly.
        try:
            page.wait_for_load_state("networkidle", timeout=IDLE_MS)
        except PlaywrightTimeout:
            pass
        return page

    yield opener, traffic
    if context.pages:
        context.pages[-1].wait_for_timeout(200)  # late requests still get reported
    context.close()
    assert not traffic.problems(), "\n".join(traffic.problems())


def heading(page) -> str:
    return page.locator("main h1").first.inner_text().strip().rstrip("#").strip()


def assert_images_loaded(page, minimum: int) -> None:
    images = page.locator("main img")
    count = images.count()
    assert count >= minimum, f"expected at least {minimum} image(s), found {count}"
    for i in range(count):
        image = images.nth(i)
        image.scroll_into_view_if_needed()
        loaded = image.evaluate("img => img.decode().then(() => img.naturalWidth, () => 0)")
        assert loaded > 0, f"image {image.get_attribute('src')} did not load"


def test_intro_page(open_page) -> None:
    opener, traffic = open_page
    page = opener(INTRO)
    assert "Balancing Surprise" in heading(page)
    assert_images_loaded(page, minimum=1)
    # MathJax typeset the equations (and hit no TeX error).
    page.wait_for_selector("mjx-container", state="attached")
    assert page.locator("mjx-container").count() >= 4
    assert page.locator("mjx-merror").count() == 0, "MathJax reported a TeX error"


def test_chapter_1_page(open_page) -> None:
    opener, traffic = open_page
    page = opener(CHAPTER_1)
    assert heading(page), "chapter 1 has no heading"
    assert "sparse" in heading(page).lower()
    assert_images_loaded(page, minimum=1)


def test_every_page_loads_cleanly(open_page, toc_files: list[str]) -> None:
    """Each page of the toc has a heading and loads all its images, offline."""
    opener, traffic = open_page
    for page_name in toc_files:
        page = opener(f"{page_name}.html")
        assert heading(page), f"{page_name} has no heading"
        assert_images_loaded(page, minimum=0)
        page.close()


def test_nothing_is_wider_than_the_page(open_page, toc_files: list[str]) -> None:
    """On every page, every display equation and table fits the box it is
    shown in and the text column, with no sideways scrolling, and every line
    of code fits its code box."""
    opener, traffic = open_page
    problems = []
    for page_name in toc_files:
        page = opener(f"{page_name}.html")
        page.evaluate(MATH_DONE_JS)
        page.evaluate(OPEN_ALL_JS)
        problems += [f"{page_name}: {p}" for p in page.evaluate(OVERFLOW_JS)]
        page.close()
    assert not problems, "\n".join(problems)


def test_figures_are_numbered_described_and_enlarge(open_page, toc_files: list[str]) -> None:
    """Every image has alt text in words and opens enlarged; every figure a
    chapter draws is numbered and captioned."""
    opener, traffic = open_page
    problems = []
    for page_name in toc_files:
        page = opener(f"{page_name}.html")
        problems += [f"{page_name}: {p}" for p in page.evaluate(FIGURES_JS)]
        page.close()
    assert not problems, "\n".join(problems)


# Every image a reader sees (shown, not a widget's hidden cell), once loaded:
# its URL, its natural and displayed widths, what names it (its figure number,
# else its file), and, for an image with no file (a widget's data: or blob:
# URL), its bytes in base64.
SHOWN_IMAGES_JS = """
async () => {
  const images = [...document.querySelectorAll("main img")].filter(
    img => img.getClientRects().length > 0);
  const shown = [];
  for (const img of images) {
    img.loading = "eager";
    try { await img.decode(); } catch (error) {}  // a broken image: another test's
    const src = img.currentSrc || img.src;
    let data = null;
    if (!src.startsWith("file:")) {
      const bytes = new Uint8Array(await (await fetch(src)).arrayBuffer());
      let text = "";
      for (let i = 0; i < bytes.length; i += 8192)
        text += String.fromCharCode(...bytes.subarray(i, i + 8192));
      data = btoa(text);
    }
    const caption = img.closest("figure")?.querySelector("figcaption")?.innerText || "";
    const number = (caption.trim().match(/^Fig\\. [0-9.]+/) || [""])[0];
    const file = src.startsWith("file:") ? src.split("/").pop() : "a widget's image";
    shown.push({
      src, data, natural: img.naturalWidth, shown: img.getBoundingClientRect().width,
      name: number ? `${number} (${file.slice(0, 16)})` : file.slice(0, 40),
    });
  }
  return shown;
}
"""


def image_bytes(image: dict) -> bytes:
    """The bytes of an image :data:`SHOWN_IMAGES_JS` found: its file, else its data."""
    if image.get("data") is not None:
        return base64.b64decode(image["data"])
    return Path(unquote(urlparse(image["src"]).path)).read_bytes()


def small_text(images: list[dict], read: Callable[[dict], bytes] = image_bytes) -> list[str]:
    """One line per image whose smallest text a reader sees under
    ``figure_text.LEGIBLE_PX``: from its PNG's ``Smallest text`` (``"7.5 pt at
    90 dpi"``), natural width and displayed width (``pt * dpi / 72 * shown /
    natural``), and per chapter figure (a PNG with ``Description``) that does
    not say how small its text is. Other images (photographs, animations,
    the book's own drawings) carry no text to measure and are passed over."""
    problems = []
    for image in images:
        data = read(image)
        if not data.startswith(b"\x89PNG"):
            continue
        with Image.open(io.BytesIO(data)) as png:
            words, width = dict(getattr(png, "text", {}) or {}), png.width
        field = words.get("Smallest text")
        if field is None:
            if words.get("Description"):
                problems.append(f"{image['name']} does not say how small its text is")
            continue
        natural = image["natural"] or width
        px = figure_text.shown_px(field, natural, image["shown"])
        if px < figure_text.LEGIBLE_PX:
            problems.append(
                f"{image['name']}: smallest text {px:.1f} px "
                f"({field}, {natural} px wide shown at {image['shown']:.0f} px; "
                f"at least {figure_text.LEGIBLE_PX:g} px wanted)"
            )
    return problems


def wait_for_widgets(page) -> None:
    """Wait until the widget manager has drawn every widget view of the page."""
    expected = page.locator("script[type='application/vnd.jupyter.widget-view+json']").count()
    if expected:
        page.wait_for_function(
            "n => document.querySelectorAll('.widget-subarea > .jupyter-widgets').length >= n",
            arg=expected,
        )


def test_small_text_measures_what_the_reader_sees() -> None:
    """The helper of the test below, on made-up images (no browser needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(13, 3.4), dpi=90)
    ax.plot([0, 1], [0, 1], label="Teacher")
    ax.legend(fontsize=8)
    ax.set(title="Returns", xlabel="epoch", ylabel="return")
    wide = figure_text.png(fig)
    plt.close(fig)
    natural = Image.open(io.BytesIO(wide)).width
    files = {"wide": wide, "photo": b"GIF89a", "bare": _png({})}
    files["no field"] = _png({"Description": "Chart: a curve."})

    def read(image: dict) -> bytes:
        return files[image["name"]]

    seen = [{"name": "wide", "natural": natural, "shown": 672.0}]
    (line,) = small_text(seen, read)
    px = 8 * 90 / 72 * 672 / natural  # 8 pt at 90 dpi, scaled to the column
    assert line.startswith(f"wide: smallest text {px:.1f} px (8 pt at 90 dpi, {natural} px")
    assert px < figure_text.LEGIBLE_PX
    # Shown at its own width the same text is 10 px: legible.
    assert small_text([{"name": "wide", "natural": natural, "shown": natural}], read) == []
    others = [{"name": n, "natural": 100, "shown": 100.0} for n in ("photo", "bare", "no field")]
    assert small_text(others, read) == ["no field does not say how small its text is"]


def _png(words: dict[str, str]) -> bytes:
    from PIL import PngImagePlugin

    info = PngImagePlugin.PngInfo()
    for key, value in words.items():
        info.add_text(key, value)
    out = io.BytesIO()
    Image.new("RGB", (100, 50), "white").save(out, format="png", pnginfo=info)
    return out.getvalue()


def test_figure_text_is_legible_at_1280_px(open_page, toc_files: list[str]) -> None:
    """At a 1280 px window no figure on any page shows text smaller than
    ``figure_text.LEGIBLE_PX`` (9 px), tick labels included: each figure's PNG
    names its smallest text, and the page scales the PNG to what it shows."""
    opener, traffic = open_page
    problems = []
    for page_name in toc_files:
        page = opener(f"{page_name}.html")
        page.evaluate(OPEN_ALL_JS)
        wait_for_widgets(page)
        problems += [f"{page_name}: {p}" for p in small_text(page.evaluate(SHOWN_IMAGES_JS))]
        page.close()
    assert not problems, "\n".join(problems)


def test_a_figure_opens_enlarged_and_closes(open_page) -> None:
    opener, traffic = open_page
    page = opener(CHAPTER_1)
    figure = page.locator("main figure img.enlargeable").first
    figure.scroll_into_view_if_needed()
    small = figure.bounding_box()
    figure.click()
    big = page.locator(".figure-overlay img")
    big.wait_for(state="visible")
    assert big.get_attribute("alt") == figure.get_attribute("alt")
    assert big.bounding_box()["width"] > small["width"]
    page.keyboard.press("Escape")
    big.wait_for(state="detached")


def test_sidebar_navigates(open_page) -> None:
    opener, traffic = open_page
    page = opener(INTRO)
    nav = page.locator("nav.bd-docs-nav")
    hrefs = [a.get_attribute("href") for a in nav.locator("a").all()]
    assert any(h and h.endswith("01_sparse_rewards.html") for h in hrefs), hrefs
    assert any(h and h.endswith("fidelity.html") for h in hrefs), hrefs
    assert any(h and h.endswith("references.html") for h in hrefs), hrefs

    nav.locator("a[href$='01_sparse_rewards.html']").first.click()
    page.wait_for_url("**/notebooks/01_sparse_rewards.html")
    page.wait_for_load_state("load")
    assert "sparse" in heading(page).lower()

    # ... and back to the appendix from the chapter.
    page.locator("nav.bd-docs-nav a[href$='fidelity.html']").first.click()
    page.wait_for_url("**/book/fidelity.html")
    assert "Fidelity" in heading(page)


def test_embedded_widgets_render(open_page, book_html: Path) -> None:
    """Every page that embeds ipywidgets state shows the widgets, offline."""
    pages = sorted(
        path.relative_to(book_html).as_posix()
        for path in book_html.rglob("*.html")
        if "application/vnd.jupyter.widget-state+json" in path.read_text(encoding="utf8")
    )
    assert CHAPTER_11 in pages, f"chapter 11's sliders embed no widget state; pages: {pages}"
    opener, traffic = open_page
    for relative in pages:
        page = opener(relative)
        views = page.locator("script[type='application/vnd.jupyter.widget-view+json']")
        expected = views.count()
        assert expected > 0, f"{relative}: widget state but no widget view"
        # The HTML manager puts a rendered view before each view script.
        page.wait_for_function(
            "n => document.querySelectorAll('.widget-subarea > .jupyter-widgets').length >= n",
            arg=expected,
        )
        errors = page.locator(".jupyter-widgets-error-widget, .widget-error")
        assert errors.count() == 0, f"{relative}: a widget failed to render"


def _shown(page) -> tuple[str, str]:
    """The caption and image source of the grid cell the sliders show."""
    caption = page.locator(".widget-html:visible", has_text="η0_T =").first.inner_text()
    image = page.locator(".widget-image:visible").first.get_attribute("src")
    return caption, image


def _step(page, slider_index: int, key: str) -> None:
    """Move one visible slider a step with the keyboard, as a reader would."""
    handle = page.locator(".widget-slider:visible .noUi-handle").nth(slider_index)
    handle.focus()
    handle.press(key)


def test_chapter_11_sliders_change_the_shown_cell(open_page) -> None:
    """The eta sliders work offline: each one, and the experiment selector,
    changes the curves and the marked cell that the page shows."""
    opener, traffic = open_page
    page = opener(CHAPTER_11)
    page.wait_for_selector(".widget-slider:visible .noUi-handle")
    assert page.locator(".widget-slider:visible").count() == 2
    caption, image = _shown(page)
    assert caption.startswith("mountaincar-power: η0_T = 0.01, η0_S = 0.05"), caption
    steps = (
        (0, "ArrowRight", "η0_T = 0.03, η0_S = 0.05"),
        (1, "ArrowLeft", "η0_T = 0.03, η0_S = 0.005"),
    )
    for slider, key, expected in steps:
        _step(page, slider, key)
        page.wait_for_function(
            "want => [...document.querySelectorAll('.widget-html')].some("
            "e => e.offsetParent !== null && e.innerText.includes(want))",
            arg=expected,
        )
        new_caption, new_image = _shown(page)
        assert expected in new_caption and new_image != image, (slider, new_caption)
        image = new_image
    page.locator(".widget-dropdown:visible select").first.select_option("cartpole-xlimit")
    page.wait_for_function(
        "() => [...document.querySelectorAll('.widget-html')].some("
        "e => e.offsetParent !== null && e.innerText.startsWith('cartpole-xlimit'))"
    )
    caption, new_image = _shown(page)
    assert caption.startswith("cartpole-xlimit: η0_T = 0.005, η0_S = 0.005"), caption
    assert new_image != image
    readouts = page.locator(".widget-slider:visible .widget-readout")
    assert [readouts.nth(i).inner_text() for i in range(2)] == ["0.005", "0.005"]
    # Back on the first task, the cell chosen there before is shown again.
    page.locator(".widget-dropdown:visible select").first.select_option("mountaincar-power")
    page.wait_for_function(
        "() => [...document.querySelectorAll('.widget-html')].some("
        "e => e.offsetParent !== null && e.innerText.startsWith('mountaincar-power'))"
    )
    caption, _ = _shown(page)
    assert caption.startswith("mountaincar-power: η0_T = 0.03, η0_S = 0.005"), caption


def test_chapter_11_slider_labels_are_maths(open_page) -> None:
    """The two sliders are labelled with the weights' symbols, typeset by MathJax."""
    opener, traffic = open_page
    page = opener(CHAPTER_11)
    page.wait_for_selector(".widget-slider:visible .noUi-handle")
    labels = page.locator(".widget-slider:visible .widget-label")
    page.wait_for_function(
        "() => [...document.querySelectorAll('.widget-slider .widget-label')]"
        ".filter(e => e.offsetParent !== null && e.querySelector('mjx-container'))"
        ".length >= 2"
    )
    assert labels.count() == 2
    assert page.locator(".widget-slider .widget-label mjx-merror").count() == 0
