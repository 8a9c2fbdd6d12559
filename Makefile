# Set-up is part of every target: `.venv/` is created and filled on first use.
PYTHON ?= python3.12
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run demos test lint format bench
RUN_DIR ?= outputs/main_$(shell date +%Y%m%d_%H%M%S)

$(BIN)/.installed: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e ".[dev]"
	@touch $@

# Main job: FIRE on PushingXY with the simulated human (about 7 minutes here, 20,000 env steps).
run: $(BIN)/.installed
	HF_HUB_OFFLINE=1 $(BIN)/lerobot-fire-run --config_path=configs/pushing_xy.yaml \
		--budget.env_steps=20000 --output_dir=$(RUN_DIR)

# Scripted demonstrations on all three tasks with a short report (the pre-FIRE main job).
demos: $(BIN)/.installed
	HF_HUB_OFFLINE=1 $(BIN)/lerobot-fire-report --output_dir=outputs/demos

test: $(BIN)/.installed
	HF_HUB_OFFLINE=1 $(BIN)/pytest -q

lint: $(BIN)/.installed
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

format: $(BIN)/.installed
	$(BIN)/ruff check --fix . && $(BIN)/ruff format .

bench: $(BIN)/.installed
	$(BIN)/lerobot-fire-bench
