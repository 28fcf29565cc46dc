# Two entry points: `make book` builds the site, `make test` runs every test.
# Both create .venv/ from environment.txt first when it is missing or stale.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# The test run executes each chapter once with nbmake in a copy of the book
# sources, then builds the book from those outputs with execution off.
TEST_SRC := build/book-src

.PHONY: book test assets lab clean

$(STAMP): environment.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r environment.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

# Offline JavaScript (MathJax, widget manager) from the npm registry.
assets: $(STAMP)
	bash book/install_assets.sh

book: $(STAMP) assets
	MUJOCO_GL=egl $(VENV)/bin/jupyter-book build . --config _config.yml --toc book/_toc.yml \
		--path-output book -W -n --keep-going

test: $(STAMP) assets
	rm -rf $(TEST_SRC) && mkdir -p $(TEST_SRC)
	cp -r _config.yml book notebooks results plans sweeps studies $(TEST_SRC)/
	rm -rf $(TEST_SRC)/book/_build
	MUJOCO_GL=egl BOOK_SRC=$(TEST_SRC) $(PY) -m pytest $(TEST_SRC)/notebooks \
		$(TEST_SRC)/book/provenance.ipynb $(TEST_SRC)/book/fidelity.ipynb tests \
		--nbmake --nbmake-timeout=1800 --overwrite $(PYTEST_ARGS)

# JupyterLab on the chapters (LAB_DIR), with .venv's kernel, its widget
# extension and jupyterlab-myst: JUPYTER_PREFER_ENV_PATH puts .venv ahead of a
# user's own Jupyter folders even when another user owns .venv. JupyterLab will
# not start as root unless told to, and containers often run as root, so
# --allow-root is passed for root only; a normal user's server is unchanged.
# It prints the address to open (with its token). LAB_ARGS adds options, e.g.
#   make lab LAB_ARGS="--no-browser --port=8899"
#   make lab LAB_DIR=build/book-src/notebooks   # the chapters `make test` ran
LAB_DIR ?= notebooks
LAB_ARGS ?=
LAB_ROOT := $(if $(filter 0,$(shell id -u)),--allow-root)

lab: $(STAMP)
	JUPYTER_PREFER_ENV_PATH=1 $(VENV)/bin/jupyter lab $(LAB_ROOT) $(LAB_ARGS) $(LAB_DIR)

clean:
	rm -rf build book/_build book/_static/vendor
