# Two entry points for a fresh machine (see README):
#   make demo  -> create .venv, install, fly the helix mission
#   make test  -> create .venv, install with test extras, lint, run the whole suite
# and for a maintainer:
#   make lint  -> ruff check + ruff format --check (pyproject's [tool.ruff]) and the import
#                 layers (lint-imports, [tool.importlinter]); all run, the target fails if any
#                 finds something. `.venv/bin/ruff format .` fixes the formatting.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,plot,campaign]'
	touch $(STAMP)

.PHONY: demo test lint bench clean
demo: $(STAMP)
	$(BIN)/offboard-mpc --mission helix

test: lint
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	@rc=0; $(BIN)/ruff check . || rc=1; $(BIN)/ruff format --check . || rc=1; \
	$(BIN)/lint-imports || rc=1; exit $$rc

bench: $(STAMP)
	$(BIN)/python -m tools.bench

clean:
	rm -rf $(VENV) .pytest_cache
