"""Words for a figure: a title for its caption and a description for its alt text.

The chapters draw with matplotlib; :func:`install` (called by
:func:`surprise_lib.chapters.plots.style`) makes each figure a notebook shows carry two
text fields in its PNG: ``Title`` (its :func:`caption`, else the figure's
title, else its panels' titles) and ``Description`` (each panel's title,
axes, curves and colour scale, in words). The book turns the first into the
figure's numbered caption and the second into the image's alt text
(``book/_ext/figure_captions.py``), so the words always match what was drawn.
A third field, ``Smallest text``, gives the size in points of the smallest
text drawn and the resolution the PNG was drawn at (``"7.5 pt at 90 dpi"``):
with the width a page shows the image at, that says how large its smallest
text appears to a reader (:func:`smallest_text`, :func:`shown_px`).

A page shows a PNG at its own width, or scaled down to the text column
(:data:`COLUMN_PX` at a 1280 px window; :data:`FULL_WIDTH_PX` in a cell
tagged ``full-width``), so text of ``pt`` points appears at
``pt * dpi / 72 * shown / natural`` CSS px; the book shows none smaller than
:data:`LEGIBLE_PX` (``tests/test_browser.py`` measures every page). In
inches: once scaled to the column, a figure ``w`` inches wide shows 10 pt
text at about ``93 / w`` px, so at 10 pt a figure in the column is at most
about 10 inches wide.

A figure's caption should say what to see in it rather than repeat its
panels' titles: :func:`caption` gives it one that the image does not draw.
"""

from __future__ import annotations

import builtins
import io
import re
import unicodedata

from matplotlib.axes import Axes
from matplotlib.figure import Figure

__all__ = [
    "COLUMN_PX",
    "FULL_WIDTH_PX",
    "LEGIBLE_PX",
    "caption",
    "describe",
    "install",
    "parse_smallest",
    "png",
    "png_px",
    "shown_px",
    "smallest_field",
    "smallest_text",
]

#: The width in CSS px at which the book's text column shows a figure at a
#: 1280 px window (a 688 px cell output less the figure's margins); a wider
#: PNG is scaled down to it.
COLUMN_PX = 672
#: The same in a cell tagged ``full-width``, which also takes the margin
#: beside the text (136 % of the column above 992 px of window; narrower
#: windows hide the sidebars and show a wider column, so 1280 px is the
#: narrowest column a figure meets).
FULL_WIDTH_PX = 920
#: The smallest text, in CSS px, that any figure of the book shows at 1280 px.
LEGIBLE_PX = 9.0
_CAPTION = "_figure_text_caption"  # the attribute :func:`caption` sets


def _letter(name: str) -> str:
    """A TeX command as its Greek letter (``eta`` as η), else its name."""
    case = "CAPITAL" if name[:1].isupper() else "SMALL"
    try:
        return unicodedata.lookup(f"GREEK {case} LETTER {name.upper()}")
    except KeyError:
        return name


def _clean(text: str) -> str:
    return " ".join(text.split())


def plain(text: str) -> str:
    """``text`` with its TeX (``$\\eta_{0,S}$``) spelt out for alt text (η_0,S)."""
    text = re.sub(r"\\([A-Za-z]+)", lambda m: _letter(m.group(1)), text)
    return _clean(text.replace("$", "").replace("{", "").replace("}", "").replace("\\", ""))


def caption(fig: Figure, text: str) -> Figure:
    """Give ``fig`` the caption the book prints beneath it (its ``Title``) in
    place of its suptitle or its panels' titles; the image does not draw it.

    A caption says what to see: which panels to compare and what they show,
    not the panels' titles again. ``$...$`` is typeset as maths. Returns ``fig``.
    """
    setattr(fig, _CAPTION, _clean(text))
    return fig


def _title(fig: Figure) -> str:
    if _clean(getattr(fig, _CAPTION, "")):
        return getattr(fig, _CAPTION)
    suptitle = fig._suptitle.get_text() if fig._suptitle is not None else ""
    if _clean(suptitle):
        return _clean(suptitle)
    titles = [_clean(ax.get_title()) for ax in fig.axes if _clean(ax.get_title())]
    return "; ".join(dict.fromkeys(titles))


def _panel(ax: Axes, title: str) -> str:
    parts = []
    if _clean(ax.get_title()) and _clean(ax.get_title()) != title:
        parts.append(_clean(ax.get_title()))
    for axis, label in (("horizontal", ax.get_xlabel()), ("vertical", ax.get_ylabel())):
        if _clean(label):
            parts.append(f"{axis} axis: {_clean(label)}")
    legend = ax.get_legend()
    if legend is not None:
        entries = [_clean(t.get_text()) for t in legend.get_texts() if _clean(t.get_text())]
        if entries:
            parts.append("legend: " + ", ".join(entries))
    if ax.lines:
        parts.append(f"{len(ax.lines)} line{'s' if len(ax.lines) > 1 else ''}")
    if ax.images:
        parts.append("an image or heat map")
    elif ax.collections:
        parts.append("filled areas, points or cells")
    return "; ".join(parts)


def describe(fig: Figure) -> tuple[str, str]:
    """``(title, description)`` of ``fig``: the title its caption shows and a
    description of every panel for readers who cannot see the image."""
    title = _title(fig)
    panels = [p for p in (_panel(ax, title) for ax in fig.axes if ax.get_visible()) if p]
    if len(panels) == 1:
        body = panels[0]
    else:
        body = " ".join(f"Panel {i}: {p}." for i, p in enumerate(panels, start=1))
    # A legend for the whole figure (``fig.legend``) belongs to no panel.
    for legend in fig.legends:
        entries = [_clean(t.get_text()) for t in legend.get_texts() if _clean(t.get_text())]
        if entries:
            body = f"{body.rstrip('. ')}. Legend of the figure: {', '.join(entries)}"
    kind = "Chart" if fig.axes else "Image"
    # A caption is a sentence; its full stop is not doubled.
    description = f"{kind}: {title.rstrip('. ')}. {body}" if title else f"{kind}. {body}"
    return title, plain(description.rstrip(". ") + ".")


def smallest_text(fig: Figure) -> float | None:
    """The size in points of the smallest non-empty visible text of ``fig``
    (titles, labels, tick labels, legends, annotations); None if it has none.

    The figure is laid out first (without rendering a pixel): a tick label has
    no text, and so would not count, until the figure has been drawn once."""
    from matplotlib.text import Text

    fig.draw_without_rendering()
    sizes = [
        t.get_fontsize()
        for t in fig.findobj(Text)
        if t.get_visible() and t.get_text().strip() and t.figure is not None
    ]
    return min(sizes) if sizes else None


def smallest_field(fig: Figure, dpi: float | None = None) -> str | None:
    """The ``Smallest text`` field of ``fig`` drawn at ``dpi`` (default: the
    figure's own), e.g. ``"7.5 pt at 90 dpi"``; None if it has no text."""
    smallest = smallest_text(fig)
    if smallest is None:
        return None
    return f"{smallest:g} pt at {fig.dpi if dpi is None else dpi:g} dpi"


def parse_smallest(field: str) -> tuple[float, float]:
    """The points and dpi of a ``Smallest text`` field (``"7.5 pt at 90 dpi"``)."""
    match = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?) pt at ([0-9]+(?:\.[0-9]*)?) dpi\s*", field)
    if match is None:
        raise ValueError(f"not a Smallest text field ('<points> pt at <dpi> dpi'): {field!r}")
    return float(match.group(1)), float(match.group(2))


def shown_px(field: str, natural_width: float, shown_width: float) -> float:
    """How large, in CSS px, the smallest text of a PNG whose ``Smallest text``
    is ``field`` appears when the PNG, ``natural_width`` pixels wide, is shown
    ``shown_width`` px wide: ``pt * dpi / 72 * shown_width / natural_width``."""
    if natural_width <= 0:
        raise ValueError(f"natural_width must be positive; got {natural_width!r}")
    points, dpi = parse_smallest(field)
    return points * dpi / 72 * shown_width / natural_width


def png_px(data: bytes, width: float = COLUMN_PX) -> float | None:
    """How large the smallest text of the PNG ``data`` appears where the book
    shows it at most ``width`` px wide (its own width if narrower); None if
    the PNG carries no ``Smallest text``."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as image:
        field = dict(getattr(image, "text", {}) or {}).get("Smallest text")
        natural = image.width
    return None if field is None else shown_px(field, natural, min(natural, width))


def png(fig: Figure) -> bytes | None:
    """``fig`` as the PNG a notebook shows (as IPython's inline backend draws
    it), with its title and description; None for an empty figure."""
    if not fig.axes and not fig.lines:
        return None
    title, description = describe(fig)
    metadata = {"Title": title, "Description": description}
    field = smallest_field(fig)
    if field is not None:
        metadata["Smallest text"] = field
    buffer = io.BytesIO()
    fig.canvas.print_figure(
        buffer,
        format="png",
        facecolor=fig.get_facecolor(),
        edgecolor=fig.get_edgecolor(),
        dpi=fig.dpi,
        bbox_inches="tight",
        metadata=metadata,
    )
    return buffer.getvalue()


def install() -> bool:
    """Show every matplotlib figure of the running IPython kernel through
    :func:`png`; returns whether a kernel was there to install into."""
    get_ipython = getattr(builtins, "get_ipython", None)  # defined in a kernel
    shell = get_ipython() if get_ipython is not None else None
    if shell is None:
        return False
    import matplotlib.pyplot as plt

    # The first figure loads the inline backend, which registers its own PNG
    # formatter; this one replaces it, now and before every cell (a later
    # `%matplotlib inline` registers the inline one again).
    plt.close(plt.figure())

    def register(*_args: object) -> None:
        shell.display_formatter.formatters["image/png"].for_type(Figure, png)

    register()
    if not getattr(shell, "_figure_text_installed", False):
        shell.events.register("pre_run_cell", register)
        shell._figure_text_installed = True
    return True
