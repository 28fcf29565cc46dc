"""Words for a figure: a title for its caption and a description for its alt text.

The chapters draw with matplotlib; :func:`install` (called by
:func:`surprise_lib.plots.style`) makes each figure a notebook shows carry two
text fields in its PNG: ``Title`` (the figure's title, else its panels'
titles) and ``Description`` (each panel's title, axes, curves and colour
scale, in words). The book turns the first into the figure's numbered caption
and the second into the image's alt text (``book/_ext/figure_captions.py``),
so the words always match what was drawn. A third field, ``Smallest text``,
gives the size in points of the smallest text drawn and the resolution the
PNG was drawn at (``"7.5 pt at 90 dpi"``): with the width a page shows the
image at, that says how large its smallest text appears to a reader
(:func:`smallest_text`).
"""

from __future__ import annotations

import builtins
import io
import re
import unicodedata

from matplotlib.axes import Axes
from matplotlib.figure import Figure

__all__ = ["describe", "install", "png", "smallest_text"]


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


def _title(fig: Figure) -> str:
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
    kind = "Chart" if fig.axes else "Image"
    description = f"{kind}: {title}. {body}" if title else f"{kind}. {body}"
    return title, plain(description.rstrip(". ") + ".")


def smallest_text(fig: Figure) -> float | None:
    """The size in points of the smallest non-empty visible text of ``fig``
    (titles, labels, tick labels, legends, annotations); None if it has none."""
    from matplotlib.text import Text

    sizes = [
        t.get_fontsize()
        for t in fig.findobj(Text)
        if t.get_visible() and t.get_text().strip() and t.figure is not None
    ]
    return min(sizes) if sizes else None


def png(fig: Figure) -> bytes | None:
    """``fig`` as the PNG a notebook shows (as IPython's inline backend draws
    it), with its title and description; None for an empty figure."""
    if not fig.axes and not fig.lines:
        return None
    title, description = describe(fig)
    metadata = {"Title": title, "Description": description}
    smallest = smallest_text(fig)
    if smallest is not None:
        metadata["Smallest text"] = f"{smallest:g} pt at {fig.dpi:g} dpi"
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
