# kneepipe developer tasks. Every target sets up .venv itself: on a fresh machine with only
# Python 3.11+, `make demo` and `make test` are the whole set-up. The venv is installed from
# requirements.lock (every dependency and extra at an exact version, with hashes), so two fresh
# installs run the same code; `make lock` / `make lock-upgrade` rewrite it (docs/install.md).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
COHORT := build/cohort10
COHORT100 := build/cohort100
PYTEST_ARGS ?=

LOCK   := requirements.lock
# every optional extra is locked and installed: CI exercises what a user can install
LOCK_ARGS := pyproject.toml --extra dev --extra dask --extra dicom --extra opensim --extra docs \
	--universal --python-version 3.11 --generate-hashes -o $(LOCK)

.PHONY: demo test test-fast tables bench bench-cohort docs lint golden clean venv lock lock-upgrade

venv: $(STAMP)

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --require-hashes -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

## Re-resolve requirements.lock after a change of pyproject.toml, keeping every pin it can.
lock:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet "uv>=0.13"
	$(BIN)/uv pip compile $(LOCK_ARGS)

## Upgrade every locked dependency to its newest release (then `make test` and `make golden`).
lock-upgrade:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet "uv>=0.13"
	$(BIN)/uv pip compile --upgrade $(LOCK_ARGS)

## Run the whole pipeline on the committed sample study (data-samples/).
demo: $(STAMP)
	$(BIN)/kneepipe run configs/sample-study.yaml

## The test suite (what CI runs), slow tests included (about 7 min on 2 cores).
test: $(STAMP)
	KNEEPIPE_REQUIRE_EXTRAS=1 $(BIN)/python -m pytest -q -n 2 --dist loadfile $(PYTEST_ARGS)

## Quick check while developing: everything except the tests marked slow.
test-fast: $(STAMP)
	KNEEPIPE_REQUIRE_EXTRAS=1 $(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not slow" $(PYTEST_ARGS)

## Generate the 10-subject synthetic cohort, run the whole pipeline and write the paper's tables.
tables: $(COHORT)/study.yaml
	$(BIN)/kneepipe run $(COHORT)/study.yaml --keep-going || test -f $(COHORT)/output/report/table1.md
	@echo "report: $(COHORT)/output/report (table1.md ... figure3.png)"
	@cat $(COHORT)/output/report/table1.md

# the generator and its truth (kneepipe/synth; the trochlea truth uses no trochlea stage code,
# kneepipe/synth/trochlea_truth.py)
$(COHORT)/study.yaml: $(STAMP) $(wildcard kneepipe/synth/*.py)
	rm -rf $(COHORT)
	$(BIN)/kneepipe synth --subjects 10 --seed 2019 $(COHORT)

## Benchmarks: speed and accuracy figures, printed (not timed tests) and written to
## docs/results/benchmarks.md and the README's figures block.
bench: $(STAMP)
	$(BIN)/python tests/benchmarks/run_all.py

## The trust benchmarks on issue 19's 100-subject cohort (seed 11) -> docs/results/cohort.md
## (the whole pipeline on 100 subjects: about an hour on 2 cores the first time, cached after).
bench-cohort: $(COHORT100)/study.yaml
	$(BIN)/kneepipe run $(COHORT100)/study.yaml --quiet || true
	$(BIN)/python tests/benchmarks/run_all.py --cohort $(COHORT100)/study.yaml

$(COHORT100)/study.yaml: $(STAMP) $(wildcard kneepipe/synth/*.py)
	rm -rf $(COHORT100)
	$(BIN)/kneepipe synth --subjects 100 --seed 11 $(COHORT100)

## The documentation: docs/config.md from the code, then mkdocs build --strict (warnings fail).
docs: $(STAMP)
	$(BIN)/python -c "from kneepipe.config import reference_markdown as r; open('docs/config.md', 'w').write(r())"
	$(BIN)/mkdocs build --strict --site-dir build/site

lint: $(STAMP)
	$(BIN)/ruff check kneepipe tests

## Regenerate the regression golden files from data-samples/ (review the diff before committing).
golden: $(STAMP)
	$(BIN)/python tests/golden/make_golden.py

clean:
	rm -rf build out .pytest_cache
