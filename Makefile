# Two entry points (see README): `make demo` runs the main job (the quick look), `make test` runs the whole test
# suite; `make ablation` is the evidence run (docs/main_job.md). All create .venv on first use and install everything
# they need into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The CPU build of torch 2.13.0 (pip takes the file this machine carries; see docs/stack.md).
TORCH_SPEC ?= torch==2.13.0
# The synthetic VoD dataset of the small preset (conf/experiment/small.yaml: 600 frames, half of the clips for
# validation, annotated within 24 m, seed 0, real camera size).
DATA ?= data/synth_vod_600f_1936x1216_24.0m_s0
SEEDS ?= 3
JOBS ?= 2
OUT ?= outputs/ablation_small
# The evidence run's dataset: the same world with 1000 validation frames in 100 clips (sweeps/ablation.yaml, preset
# evidence), 5 seeds, 780 steps (the folder names the budget: one of another budget is never resumed into).
EVIDENCE_DATA ?= data/synth_vod_1300f_1936x1216_24.0m_s0
EVIDENCE_SEEDS ?= 5
EVIDENCE_OUT ?= outputs/ablation_evidence_780steps

.PHONY: demo ablation test lint ui-screenshot gpu-check clean-venv

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[dev,deploy]"
	touch $(STAMP)

# One ablation job: the synthetic dataset -> its check -> the image encoder's pretraining (once, cached; before the
# sweep, so that it has both cores rather than one job's thread while the other job waits for it) -> the sweep ->
# the report. $(1) dataset folder, $(2) frames, $(3) validation fraction, $(4) preset of sweeps/ablation.yaml,
# $(5) seeds, $(6) output folder, $(7) report.
define ABLATION_JOB
$(BIN)/lxl-data synth --out $(1) --frames $(2) --seed 0 --image-size 1936x1216 --set val_fraction=$(3) --set max_range=24
$(BIN)/lxl-data check --root $(1) --dataset vod --split val --quiet
$(BIN)/lxl-pretrain experiment=small
$(BIN)/lxl-sweep sweeps/ablation.yaml --preset $(4) --seeds $(5) --launcher joblib --jobs $(JOBS) --output $(6)
$(BIN)/lxl-report sweeps/ablation.yaml --preset $(4) --output $(6) --report $(7) --overwrite
endef

# Main job, the quick look: 8 rows x $(SEEDS) seeds, small preset, frozen features cached once
# -> reports/ablation_quick.md / .json / .png
demo: $(STAMP)
	$(call ABLATION_JOB,$(DATA),600,0.5,small,$(SEEDS),$(OUT),reports/ablation_quick.md)

# The evidence run: the same rows and recipe, 5 seeds, a validation set of 1000 frames in 100 sequences, the same
# pretraining; resumable (re-running trains only the runs that are missing) -> reports/ablation.md / .json / .png
ablation: $(STAMP)
	$(call ABLATION_JOB,$(EVIDENCE_DATA),1300,0.7692307692307693,evidence,$(EVIDENCE_SEEDS),$(EVIDENCE_OUT),reports/ablation.md)

test: $(STAMP)
	$(BIN)/ruff check lxl tests
	$(BIN)/python -m pytest -n 2 --durations=15

# The README's MLflow UI screenshot: the lxl-rows view of the main job's store, rendered in headless Chromium.
ui-screenshot: $(STAMP)
	$(BIN)/python -m lxl.track.browser --store sqlite:///$(CURDIR)/outputs/mlflow.db --experiment ablation --view lxl-rows --out docs/mlflow_ui.png

# The GPU check (docs/performance.md §8; at most 8 minutes): the tests marked gpu, then lxl-bench at the paper
# preset on CUDA, into a new outputs/gpu_check-<UTC time>/. It runs with the Python that has torch with CUDA
# (GPU_PY), not the CPU .venv, and lxl from this checkout; GPU_REPORT=1 also writes reports/bench_gpu.json / .md.
GPU_PY ?= python3
gpu-check:
	PYTHONPATH=$(CURDIR) $(GPU_PY) -m lxl.bench.gpu_check $(if $(filter 1,$(GPU_REPORT)),--report reports)

lint: $(STAMP)
	$(BIN)/ruff check lxl tests

clean-venv:
	rm -rf $(VENV)
