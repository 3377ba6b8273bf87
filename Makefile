# Two commands on a fresh machine:  make demo   and   make test
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test benchmark templates sample perf eigenfunctions notebooks clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

## make demo: describe the bundled sample with the sphere template, print a leave-one-out NN table
demo: $(STAMP)
	$(BIN)/template-descriptor demo

## make test: the test suite (benchmark-data tests skip when ../shared is absent)
test: $(STAMP)
	$(BIN)/python -m pytest -q

## Commands that (re)produce committed files
sample: $(STAMP)
	$(BIN)/python scripts/make_sample.py

templates: $(STAMP)
	$(BIN)/python scripts/make_templates.py

perf: $(STAMP)
	$(BIN)/python benchmarks/bench_mvc.py --out results/perf.md

eigenfunctions: $(STAMP)
	$(BIN)/python scripts/render_eigenfunctions.py --out results/

notebooks: $(STAMP)
	$(BIN)/python scripts/run_notebooks.py

benchmark: $(STAMP)
	$(BIN)/template-descriptor benchmark --data ../shared/data/watertight --out results/

clean:
	rm -rf $(VENV) .pytest_cache .cache build *.egg-info
