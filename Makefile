# Two entry points for a fresh machine (see README):
#   make demo  -> create .venv, install, fly the helix mission
#   make test  -> create .venv, install with test extras, lint, run the whole suite (two
#                 pytest-xdist workers; tests/conftest.py starts the longest tests first)
# and for a maintainer:
#   make lint  -> ruff check + ruff format --check (pyproject's [tool.ruff]) and the import
#                 layers (lint-imports, [tool.importlinter]); all run, the target fails if any
#                 finds something. `.venv/bin/ruff format .` fixes the formatting.
#   make test-loaded -> the suite as `make test` runs it, beside a busy loop on one core (CI's
#                 check that no test depends on an idle machine); the loop is stopped after
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,plot,campaign,solvers]'
	touch $(STAMP)

# docs/benchmarks.md "Test suite": -n 2 = this machine's cores; loadgroup keeps a module whose
# shared fixture is a flight (pytest.mark.xdist_group) on one worker; no reorder: the order of
# tests/conftest.py (longest first)
PYTEST := $(BIN)/python -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder

.PHONY: demo test test-loaded lint bench clean
demo: $(STAMP)
	$(BIN)/offboard-mpc --mission helix

test: lint
	$(PYTEST)

test-loaded: lint
	@$(BIN)/python -c 'while True: pass' & busy=$$!; \
	trap 'kill $$busy 2>/dev/null; exit 130' INT TERM; \
	echo "busy loop: pid $$busy"; $(PYTEST); rc=$$?; kill $$busy; exit $$rc

lint: $(STAMP)
	@rc=0; $(BIN)/ruff check . || rc=1; $(BIN)/ruff format --check . || rc=1; \
	$(BIN)/lint-imports || rc=1; exit $$rc

bench: $(STAMP)
	$(BIN)/python -m tools.bench

clean:
	rm -rf $(VENV) .pytest_cache
