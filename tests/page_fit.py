"""What on a built page is wider than the reader can see.

``OVERFLOW_JS`` runs in the page (after every folded block is opened) and
returns one line per problem:

- a display equation (MathJax's ``mjx-container[display="true"]``, or a
  ``div.math``) or a table whose content is wider than the box it is shown in:
  wider than the element itself where that scrolls or clips (``overflow-x``
  other than ``visible``), wider than a scrolling or clipping box around it
  (the theme's ``pst-scrollable-table-container``, a cell's output area), or
  reaching past the text column (past ``main`` in a cell tagged
  ``full-width``). A scrollbar is no way out: at 1280 px nobody should have to
  scroll sideways to read an equation or a table, so a long equation breaks
  over lines and a wide table is laid out anew;
- a line of code (a cell's input or a code block, not an output) wider than
  its code box, which would make the reader scroll sideways to read it, and a
  code box that does not fit the column.

Positions are the rendered boxes (``getBoundingClientRect``, ``clientWidth``)
and content widths (``scrollWidth``), so what is measured is what is drawn.
"""

from __future__ import annotations

OVERFLOW_JS = """
() => {
  const column = document.querySelector("main article") || document.querySelector("main");
  // A cell tagged full-width may use the margin beside the text, up to main's edge.
  const edgeOf = el => (el.closest(".tag_full-width") ? document.querySelector("main") : column)
    .getBoundingClientRect().right;
  const name = el => {
    const text = (el.innerText || el.textContent || "").trim().replace(/\\s+/g, " ");
    // By characters, not UTF-16 units: a cut surrogate pair cannot be printed.
    return `${el.tagName.toLowerCase()} "${Array.from(text).slice(0, 60).join("")}"`;
  };
  const overflowX = el => getComputedStyle(el).overflowX;
  const shown = el => el.getClientRects().length > 0;
  // The right edge of what a box shows of its content (inside its border and scrollbar).
  const inner = el => el.getBoundingClientRect().left + el.clientLeft + el.clientWidth;
  const problems = [];
  // Why the content of `el` is not all in view at once, or null when it is. A
  // box that scrolls or clips is measured by its content (scrollWidth), so a
  // scrollbar is no way out: what is wider than its box fails.
  const fit = el => {
    const box = el.getBoundingClientRect();
    if (overflowX(el) !== "visible" && el.scrollWidth > el.clientWidth + 1)
      return `is ${el.scrollWidth - el.clientWidth} px wider than its box`
        + ` (${el.clientWidth} px, overflow-x ${overflowX(el)})`;
    const right = box.left + Math.max(box.width, el.scrollWidth);
    for (let node = el.parentElement; node && node !== column; node = node.parentElement) {
      const how = overflowX(node);
      if (how === "visible") continue;
      if (right > inner(node) + 1)
        return `is ${Math.round(right - inner(node))} px wider than ${name(node)}`
          + ` (overflow-x ${how})`;
    }
    const edge = edgeOf(el);
    return right > edge + 1 ? `reaches ${Math.round(right - edge)} px past the text column` : null;
  };
  const wide = 'main :is(mjx-container[display="true"], div.math, table)';
  for (const el of [...document.querySelectorAll(wide)].filter(shown)) {
    const problem = fit(el);
    if (problem) problems.push(`${name(el)} ${problem}`);
  }
  // Code (cell inputs and code blocks), not outputs: outputs may scroll.
  const code = 'main div[class*="highlight-"]:not(.output) > div.highlight > pre';
  for (const pre of [...document.querySelectorAll(code)].filter(shown)) {
    const excess = pre.scrollWidth - pre.clientWidth;
    if (excess > 1) problems.push(`code ${name(pre)} is ${excess} px wider than its box`);
    else {
      const problem = fit(pre);
      if (problem) problems.push(`code box ${name(pre)} ${problem}`);
    }
  }
  return problems;
}
"""

# Open every folded block (hidden inputs, solutions), so that their content is measured.
OPEN_ALL_JS = "() => document.querySelectorAll('main details').forEach(d => (d.open = true))"

# Resolves once MathJax (when the page loads it) has typeset the page.
MATH_DONE_JS = (
    "() => (window.MathJax && MathJax.startup && MathJax.startup.promise)"
    " ? MathJax.startup.promise.then(() => true) : true"
)

# One line per image that a reader cannot use: no alt text, or a file name as
# alt text; a chapter's figure (an image in a cell's output) not in a numbered,
# captioned figure; an image that does not open enlarged on click (enlarge.js,
# or a link to the image file, as Sphinx makes for an image shown scaled).
FIGURES_JS = """
() => {
  const problems = [];
  const named = img => (img.getAttribute("src") || "").split("/").pop().slice(0, 40);
  for (const img of document.querySelectorAll("main img")) {
    if (img.closest(".jupyter-widgets")) continue;  // the sliders' images: see chapter 11's test
    const alt = (img.getAttribute("alt") || "").trim();
    if (alt.length < 12 || /\\.(png|jpe?g|gif|svg|webp)$/i.test(alt) || alt.includes("_images/"))
      problems.push(`image ${named(img)} has no alt text in words: "${alt}"`);
    const link = img.closest("a")?.getAttribute("href") || "";
    const linked = /\\.(png|jpe?g|gif|svg|webp)$/i.test(link);
    if (!img.classList.contains("enlargeable") && !linked)
      problems.push(`image ${named(img)} does not enlarge on click`);
    if (img.closest("div.cell_output") && !img.classList.contains("agent-animation")) {
      const caption = img.closest("figure")?.querySelector("figcaption");
      if (!caption || !/^Fig\\. [0-9.]+/.test(caption.innerText.trim()))
        problems.push(`figure ${named(img)} has no numbered caption`);
    }
  }
  return problems;
}
"""
