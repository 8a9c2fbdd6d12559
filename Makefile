# Set-up is part of every target: `.venv/` is created and filled on first use.
PYTHON ?= python3.12
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test lint format bench

$(BIN)/.installed: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e ".[dev]"
	@touch $@

run: $(BIN)/.installed
	$(BIN)/lerobot-fire-report --output_dir=outputs/demos

test: $(BIN)/.installed
	$(BIN)/pytest -q

lint: $(BIN)/.installed
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

format: $(BIN)/.installed
	$(BIN)/ruff check --fix . && $(BIN)/ruff format .

bench: $(BIN)/.installed
	$(BIN)/lerobot-fire-bench
