# Two entry points (see README): `make demo` runs the main job, `make test` runs the whole test suite.
# Both create .venv on first use and install everything they need into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The CPU build of torch 2.13.0 (pip takes the file this machine carries; see ../shared/notes/STACK.md).
TORCH_SPEC ?= torch==2.13.0
DATA ?= data/synth_vod
FRAMES ?= 300

.PHONY: demo test lint clean-venv

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/lxl-data synth --out $(DATA) --frames $(FRAMES) --seed 0
	$(BIN)/lxl-data check --root $(DATA) --dataset vod --split train --quiet
	$(BIN)/lxl-data check --root $(DATA) --dataset vod --split val --quiet
	$(BIN)/lxl-data stats --root $(DATA) --dataset vod --split train --quiet

test: $(STAMP)
	$(BIN)/ruff check lxl tests
	$(BIN)/python -m pytest -n 2 --durations=15

lint: $(STAMP)
	$(BIN)/ruff check lxl tests

clean-venv:
	rm -rf $(VENV)
