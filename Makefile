# Two commands on a fresh machine:  make demo   and   make test
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test check-install template-study benchmark benchmark-exact far-field templates template-bases sample perf eigenfunctions notebooks clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

## make demo: describe the bundled sample with the sphere template, print a leave-one-out NN table
demo: $(STAMP)
	$(BIN)/template-descriptor demo

## make test: lint (ruff), then the test suite and the package's doctests (benchmark-data tests skip when ../shared is absent)
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

## make check-install: build the sdist and wheel, twine check, install the wheel into a fresh venv, run the CLI (CI runs it)
check-install: $(STAMP)
	bash scripts/check_install.sh $(BIN)/python

## Commands that (re)produce committed files
sample: $(STAMP)
	$(BIN)/python scripts/make_sample.py

templates: $(STAMP)
	$(BIN)/python scripts/make_templates.py

## the bundled templates' stored bases (templates/NAME.basis.npz) from their meshes as they are
template-bases: $(STAMP)
	$(BIN)/template-descriptor template basis templates/*.off

## templates selected for a collection and the rotation-invariant energy family, 2-fold class split (results/templates.md)
template-study: $(STAMP)
	$(BIN)/python scripts/template_selection.py --out results/templates.md --workers 2 --clean-cache

perf: $(STAMP)
	$(BIN)/python benchmarks/bench_mvc.py --out results/perf.md

eigenfunctions: $(STAMP)
	$(BIN)/python scripts/render_eigenfunctions.py --out results/

notebooks: $(STAMP)
	$(BIN)/python scripts/run_notebooks.py

benchmark: $(STAMP)
	$(BIN)/template-descriptor benchmark --data ../shared/data/watertight --out results/ --workers 2 --clean-cache
	$(BIN)/python scripts/investigate.py --out results/

## the benchmark with exact mean-value (tolerance 0), and every cell of results/ against it
benchmark-exact: $(STAMP)
	$(BIN)/template-descriptor benchmark --data ../shared/data/watertight --out results/exact --workers 2 \
	    --tolerance 0 --cache .cache/benchmark-exact --clean-cache
	$(BIN)/python scripts/compare_benchmarks.py --reference results/exact results/ --out results/default_vs_exact.md

## far-field runs of Tables 1-2 (clean caches, no peers), compared with the exact run of results/exact
far-field: $(STAMP)
	test -f results/exact/benchmark.json || $(MAKE) benchmark-exact
	for t in 1e-4 1e-6; do $(BIN)/template-descriptor benchmark --data ../shared/data/watertight \
	    --out results/far-field-$$t --cache .cache/benchmark-ff-$$t --clean-cache --no-peers --workers 2 --tolerance $$t; done
	$(BIN)/python scripts/compare_benchmarks.py --reference results/exact results/far-field-1e-4 \
	    results/far-field-1e-6 --out results/far_field.md

clean:
	rm -rf $(VENV) .pytest_cache .cache build *.egg-info
