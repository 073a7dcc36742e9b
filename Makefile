# Each target sets itself up: a virtual environment in .venv with the project installed.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# the project and its test extras installed by make (a plain `pip install .` is not enough for test and docs)
STAMP := $(VENV)/.installed
export NO_MKDOCS_2_WARNING := 1

.PHONY: demo test docs bench clean

# reinstalled (a regular install, the C kernels compiled) whenever the project or any of its sources changes
SOURCES := pyproject.toml setup.py MANIFEST.in $(shell find src -name '*.py' -o -name '*.c' -o -name '*.h')

$(STAMP): $(SOURCES)
	test -x $(BIN)/pip || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --no-compile ".[test]"
	touch $@

demo: $(STAMP)
	$(BIN)/tiltcal demo

# ruff, the import layers (docs/architecture.md), the docs built strictly, then the tests on both cores, each
# worker (and each command it starts) with one BLAS and one OpenCV thread: two workers of two threads each
# oversubscribed the two cores
test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports
	$(BIN)/mkdocs build --strict --quiet --site-dir $(VENV)/site
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENCV_FOR_THREADS_NUM=1 $(BIN)/python -m pytest -n 2 --dist loadgroup

docs: $(STAMP)
	$(BIN)/mkdocs build --strict
	@echo "open site/index.html"

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) build site src/*.egg-info
