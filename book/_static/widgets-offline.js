// Loaded before RequireJS and the Jupyter widgets HTML manager (embed-amd.js) on
// pages that embed widgets, so that the widgets work from the local copies in
// _static/vendor/ with no network. book/install_assets.sh installs those copies.
(function () {
  "use strict";
  var vendor = new URL("vendor/", document.currentScript.src).href;

  // RequireJS reads this object as its configuration when it loads. embed-amd.js
  // finds its font files relative to this base, in
  // @jupyter-widgets/html-manager/dist/. The standard widget modules are bundled
  // in embed-amd.js; any other module would be looked for in this local folder,
  // and fail visibly there rather than reach a CDN.
  window.require = { baseUrl: vendor };

  // The widget controls typeset their labels with the MathJax 2 call
  // MathJax.Hub.Queue(["Typeset", MathJax.Hub, element]); the pages run
  // MathJax 3, so forward that call to MathJax 3's typesetPromise.
  document.addEventListener("DOMContentLoaded", function () {
    var mathjax = window.MathJax;
    if (!mathjax || mathjax.Hub) {
      return;
    }
    mathjax.Hub = {
      Queue: function (command) {
        var element = Array.isArray(command) ? command[2] : undefined;
        var ready = mathjax.startup && mathjax.startup.promise;
        Promise.resolve(ready)
          .then(function () {
            return mathjax.typesetPromise
              ? mathjax.typesetPromise(element ? [element] : undefined)
              : undefined;
          })
          .catch(function (error) {
            console.error("MathJax could not typeset a widget label:", error);
          });
      },
    };
  });
})();
