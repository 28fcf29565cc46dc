# Jupyter Book (version 1) configuration.
# Build from the repository root:
#   jupyter-book build . --config _config.yml --toc book/_toc.yml --path-output book
# (`make book` does this after `bash book/install_assets.sh`.)
# Every page must work with no network: MathJax and the widget JavaScript are
# served from book/_static/vendor/, which book/install_assets.sh fills from npm.

title: "Balancing Surprise: a teaching book"
author: The surprise_lib authors
copyright: "2026"
logo: ""

# The source root is the repository root; only the pages listed in the toc are
# read, and these folders are never walked.
only_build_toc_files: true
exclude_patterns:
  - .venv
  - .venv/**
  - .git
  - build
  - build/**
  - node_modules
  - "**/node_modules"
  - book/_build
  - book/_static
  - book/_ext
  - _build
  - "**.ipynb_checkpoints"
  - .pytest_cache
  - .ruff_cache
  - surprise_lib
  - tests
  - benchmarks
  - README.md

execute:
  # `make book` runs every chapter afresh. The test run builds a copy whose
  # notebooks nbmake has already executed, with this set to 'off'.
  execute_notebooks: force
  # A slow machine must not fail a chapter: a cell may take up to half an
  # hour (the longest takes about a minute on one core of a 2-core server).
  timeout: 1800
  allow_errors: false
  stderr_output: show

parse:
  myst_enable_extensions:
    - amsmath
    - colon_fence
    - deflist
    - dollarmath
    - html_image
    - substitution

bibtex_bibfiles:
  - book/references.bib

html:
  use_edit_page_button: false
  use_repository_button: false
  use_issues_button: false
  # Each page's download button offers its notebook with the build's outputs
  # (book/_ext/notebook_downloads.py) and the page printed to PDF.
  use_download_button: true
  use_multitoc_numbering: true
  home_page_in_navbar: true
  extra_footer: |
    <p>A reimplementation of E. Clark, K. Ryu and N. Mehr, <em>Adaptive Teaching in
    Heterogeneous Agents: Balancing Surprise in Sparse Reward Scenarios</em>, L4DC 2024.</p>
  comments:
    hypothesis: false
    utterances: false

# No launch buttons: the pages are read offline; the notebooks run in JupyterLab.
launch_buttons:
  notebook_interface: jupyterlab
  binderhub_url: ""
  jupyterhub_url: ""
  colab_url: ""
  deepnote_url: ""
  thebe: false

sphinx:
  # Merge `config` below into the settings Jupyter Book derives (so that
  # html_theme_options adds to the theme options instead of replacing them).
  recursive_update: true
  local_extensions:
    # Sphinx 7 writes some extensions' inline scripts twice; keep one copy.
    dedupe_inline_scripts: book/_ext
    # Each figure a chapter draws: a numbered caption and alt text in words.
    figure_captions: book/_ext
    # The chapters cite with links to an entry of the bibliography (#cite-<key>),
    # which read the same in JupyterLab, where {cite} roles cannot be resolved.
    citation_links: book/_ext
    # Pages stay light: the theme's fontawesome.js (1.5 MB; the icons are drawn
    # by the web font its stylesheet already loads) is left out of every page,
    # and the animations that the chapters embed as data URIs become files in
    # _images/ that load lazily.
    no_fontawesome_js: book/_ext
    media_files: book/_ext
    # The download button's .ipynb is the notebook with the build's outputs.
    notebook_downloads: book/_ext
  config:
    # Static files (including the vendored JavaScript) live in book/_static.
    html_static_path:
      - book/_static
    # Long equations and wide tables scroll instead of being cut off.
    html_css_files:
      - book.css
    # Figures open at the size of the window when clicked.
    html_js_files:
      - enlarge.js
    # MathJax 3 from the local copy (a path relative to _static) instead of a CDN.
    mathjax_path: vendor/mathjax/tex-mml-chtml.js
    # On pages that embed widgets: RequireJS and the widgets HTML manager from
    # the local copies, after widgets-offline.js, which points both at
    # _static/vendor/ and lets the widget labels use MathJax 3. embed-amd.js
    # bundles the standard widget modules (@jupyter-widgets/base, controls,
    # output); any other module would be looked for in a local folder that does
    # not exist (so it fails visibly), never on a CDN. The attribute below is
    # relative to RequireJS's base, _static/vendor/.
    nb_ipywidgets_js:
      widgets-offline.js: {}
      vendor/requirejs/require.js: {}
      vendor/@jupyter-widgets/html-manager/dist/embed-amd.js:
        data-jupyter-widgets-cdn: "no-third-party-widgets/"
    # sphinx-book-theme keeps search in the sidebar; without this the PyData
    # theme underneath adds a second search box in a header bar.
    html_theme_options:
      navbar_persistent: []
    # The colour mode's default ("auto": follow the reader's system), stated:
    # left empty, a page with no stored preference logs "invalid theme mode".
    html_context:
      default_mode: auto
    # Anchors on headings down to level 3, so pages can link to sections.
    myst_heading_anchors: 3
    bibtex_reference_style: author_year
    # Each bibliography entry's id, the target of the chapters' citation links.
    bibtex_cite_id: "cite-{key}"
    bibtex_default_style: plain
    # Plain, readable notebook outputs.
    nb_merge_streams: true
