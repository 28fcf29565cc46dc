"""What on a built page is wider than the reader can see.

``OVERFLOW_JS`` runs in the page (after every folded block is opened) and
returns one line per problem:

- a display equation or a table whose content reaches past the text column
  without a scrolling box (``overflow-x: auto`` or ``scroll``) between them, or
  that a box with ``overflow-x: hidden`` cuts off;
- a line of code (a cell's input or a code block, not an output) wider than
  its code box, which would make the reader scroll sideways to read it.

A scrolling box itself must fit the column. Positions are the rendered boxes
(``getBoundingClientRect``) and content widths (``scrollWidth``), so what is
measured is what is drawn.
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
    return `${el.tagName.toLowerCase()} "${text.slice(0, 60)}"`;
  };
  const overflowX = el => getComputedStyle(el).overflowX;
  const scrolls = el => ["auto", "scroll"].includes(overflowX(el));
  const shown = el => el.getClientRects().length > 0;
  const problems = [];
  // Where the content of `el` ends on the right, and whether something cuts it off.
  const fit = el => {
    const box = el.getBoundingClientRect();
    let right = scrolls(el) ? box.right : box.left + Math.max(box.width, el.scrollWidth);
    for (let node = el.parentElement; node && node !== column; node = node.parentElement) {
      const how = overflowX(node);
      if (how === "visible") continue;
      const outer = node.getBoundingClientRect();
      if ((how === "hidden" || how === "clip") && right > outer.right + 1)
        return `is cut off by ${name(node)} (${Math.round(right - outer.right)} px)`;
      right = outer.right;  // a scrolling box shows its content within itself
    }
    const edge = edgeOf(el);
    return right > edge + 1
      ? `reaches ${Math.round(right - edge)} px past the text column without a scrollbar`
      : null;
  };
  const wide = [
    ...document.querySelectorAll('main mjx-container[display="true"]'),
    ...document.querySelectorAll("main div.math"),
    ...document.querySelectorAll("main table"),
  ];
  for (const el of wide.filter(shown)) {
    const problem = fit(el);
    if (problem) problems.push(`${name(el)} ${problem}`);
  }
  // Code (cell inputs and code blocks), not outputs: outputs may scroll.
  const code = 'main div[class*="highlight-"]:not(.output) > div.highlight > pre';
  for (const pre of [...document.querySelectorAll(code)].filter(shown)) {
    const excess = pre.scrollWidth - pre.clientWidth;
    if (excess > 1) problems.push(`code ${name(pre)} is ${excess} px wider than its box`);
    const problem = fit(pre);
    if (problem) problems.push(`code box ${name(pre)} ${problem}`);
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
