# Two entry points for a fresh machine (see README):
#   make demo  -> create .venv, install, fly the helix mission
#   make test  -> create .venv, install with test extras, run the whole suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,plot,campaign]'
	touch $(STAMP)

.PHONY: demo test bench clean
demo: $(STAMP)
	$(BIN)/offboard-mpc --mission helix

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python tools/bench.py

clean:
	rm -rf $(VENV) .pytest_cache
