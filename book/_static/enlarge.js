// Every figure and animation of a page opens over the page at the full size of
// the window when clicked (or on Enter), and closes on a click, Escape or
// Enter. No network: the enlarged image is the one already on the page.
(function () {
  "use strict";

  function close(overlay, opener) {
    overlay.remove();
    document.removeEventListener("keydown", overlay.onKey, true);
    if (opener) opener.focus();
  }

  function enlarge(img) {
    const overlay = document.createElement("div");
    overlay.className = "figure-overlay";
    overlay.setAttribute("role", "dialog");
    overlay.setAttribute("aria-modal", "true");
    overlay.setAttribute("aria-label", "Enlarged figure; press Escape to close");
    overlay.tabIndex = -1;
    const big = document.createElement("img");
    big.src = img.currentSrc || img.src;
    big.alt = img.alt;
    overlay.appendChild(big);
    overlay.addEventListener("click", () => close(overlay, img));
    overlay.onKey = (event) => {
      if (event.key === "Escape" || event.key === "Enter") {
        event.preventDefault();
        event.stopPropagation();
        close(overlay, img);
      }
    };
    document.addEventListener("keydown", overlay.onKey, true);
    document.body.appendChild(overlay);
    overlay.focus();
  }

  function setUp() {
    const images = document.querySelectorAll(
      "main figure img, main div.cell_output img, main img.agent-animation"
    );
    for (const img of images) {
      if (img.closest(".jupyter-widgets, a, .figure-overlay")) continue;
      if (img.classList.contains("enlargeable")) continue;
      img.classList.add("enlargeable");
      img.tabIndex = 0;
      img.setAttribute("role", "button");
      img.title = "Click to enlarge";
      img.addEventListener("click", () => enlarge(img));
      img.addEventListener("keydown", (event) => {
        if (event.key === "Enter" || event.key === " ") {
          event.preventDefault();
          enlarge(img);
        }
      });
    }
  }

  if (document.readyState === "loading") {
    document.addEventListener("DOMContentLoaded", setUp);
  } else {
    setUp();
  }
})();
