# make test : create .venv if missing, install holopose with its test extras, run the suite.
# make demo : same set-up, then run `holopose demo`.
# make docs : same set-up plus the docs extras, then build the site strictly into site/
#             (runs the examples of the tutorial; a warning, a broken link or a failing
#             example fails it).
# make test-gui : same set-up plus the napari extra, then the napari plugin's headless tests
#             (tests_gui/: Qt offscreen, a private Xvfb for napari's OpenGL canvas unless
#             DISPLAY is set); SCREENSHOTS=docs/images/napari also rewrites the docs' screenshots.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: test test-gui demo docs install bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	# torch first, with the exact pin, so that nothing pulls a CUDA build.
	$(BIN)/python -m pip install torch==2.13.0
	$(BIN)/python -m pip install -e '.[test]'
	touch $(STAMP)

DOCS_STAMP := $(VENV)/.installed-docs

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install -e '.[docs]'
	touch $(DOCS_STAMP)

GUI_STAMP := $(VENV)/.installed-gui

$(GUI_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install -e '.[test,napari]'
	touch $(GUI_STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q tests

test-gui: $(GUI_STAMP)
	QT_QPA_PLATFORM=offscreen OMP_NUM_THREADS=1 MPLBACKEND=Agg $(BIN)/python -m pytest \
		-c tests_gui/pytest.ini -q -p no:cacheprovider tests_gui \
		$(if $(SCREENSHOTS),--screenshots=$(SCREENSHOTS))

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 MPLBACKEND=Agg $(BIN)/mkdocs build --strict

demo: $(STAMP)
	$(BIN)/holopose demo --out demo-out

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulate.py

clean:
	rm -rf $(VENV) demo-out .pytest_cache site docs/generated
