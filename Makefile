# One entry point for people and CI: `make test` builds .venv from nothing but Python 3.11.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test demo bench lint typecheck clean chromium docs

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

# The view test renders pages in headless Chromium: Debian's package, installed when missing
# (CI runs as root; elsewhere the test is skipped with a note if it cannot be installed).
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 \
	  || echo "warning: could not install chromium; the page-rendering test will be skipped"; }

# Over src/ as configured in pyproject.toml ([tool.mypy]).
typecheck: $(STAMP)
	$(BIN)/mypy

test: lint typecheck chromium docs
	$(BIN)/python -m pytest -n 2

# The site: user guide, API reference and the gallery, whose examples run at every build.
# -W: a warning (a broken reference, a docstring numpydoc cannot read, a failing example) fails it.
docs: $(STAMP)
	$(BIN)/python -m sphinx -W --keep-going -q -b html docs docs/_build/html

demo: $(STAMP)
	$(BIN)/tdcr-planner demo --out demo-out

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do $(BIN)/python $$b; done

clean:
	rm -rf $(VENV) demo-out .pytest_cache docs/_build docs/auto_examples docs/api/generated docs/sg_execution_times.rst
