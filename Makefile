# Two commands on a fresh machine:  `make run` (install + main job)  and  `make test` (install + tests).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip install --constraint constraints/cpu.txt

.PHONY: install run test lint bench clean
$(BIN)/activate:
	$(PY) -m venv $(VENV)

$(VENV)/.installed: $(BIN)/activate pyproject.toml constraints/cpu.txt
	$(PIP) -e '.[dev,ray]'
	touch $@

install: $(VENV)/.installed

run: install
	$(BIN)/navsim main

# PYTEST_ARGS: e.g. --check (every shipped episode in the data sweeps, as .ci/run does)
test: install
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n auto --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

lint: install
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) .cache
