# Two commands set everything up on a machine with only python3: `make repro` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The CPU wheel of torch lies on disk on our machines; an unpinned torch would pull a CUDA build.
TORCH_SPEC ?= torch==2.13.0

export MLFLOW_TRACKING_URI ?= sqlite:///mlflow.db
# No usage data leaves the machine: MLflow telemetry off (DVC analytics: .dvc/config).
export MLFLOW_DISABLE_TELEMETRY ?= true
export DEFONET_ACCELERATOR ?= cpu

.PHONY: install test lint repro ui clean bench fuzz faults

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q "$(TORCH_SPEC)"
	$(BIN)/python -m pip install -q -e ".[train,dev,export,cluster]"
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check src tests $(wildcard benchmarks)

# Two pytest workers, each module on one worker (its module fixtures are built once), BLAS and
# torch single-threaded in each so the two do not oversubscribe 2 cores (measured: 15 min 25 s
# serial, ~10 min like this). TEST_WORKERS=0 runs serially in one process.
TEST_WORKERS ?= 2
test: lint
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
	  $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=12

repro: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dvc repro

# Prints each experiment's training-runs URL (MLflow 3 would open its GenAI pages), then serves.
ui: $(STAMP)
	$(BIN)/python -m defonet.tracking.ui --backend-store-uri "$(MLFLOW_TRACKING_URI)" --default-artifact-root ./mlartifacts --port 5000

# The long fuzz campaign: 1,000 mutated inputs per user-facing file kind (make test runs 25).
# Each run draws a seed and prints it: `make fuzz FUZZ_SEED=<seed>` replays that run's inputs
# (how a failure CI found is replayed, its clone gone). Locally, failing examples are also kept
# in .hypothesis/ and tried first by the next run.
FUZZ_SEED ?=
fuzz: $(STAMP)
	@seed="$(FUZZ_SEED)"; seed="$${seed:-$$($(BIN)/python -c 'import secrets; print(secrets.randbelow(2**32))')}"; \
	echo "fuzz seed $$seed (replay: make fuzz FUZZ_SEED=$$seed)"; \
	DEFONET_FUZZ=long $(BIN)/python -m pytest -q -s --hypothesis-seed="$$seed" \
	  tests/test_fuzz_inputs.py \
	  || { echo "fuzz campaign failed; replay it with: make fuzz FUZZ_SEED=$$seed"; exit 1; }

# The long kill -9 campaign: 20 seeded kill points each for simulate, import, train and a sweep
# (make test runs 1 of simulate and of import), two at a time.
faults: $(STAMP)
	rm -f reports/kill_campaign.jsonl
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 DEFONET_KILL_CAMPAIGN=long \
	  DEFONET_KILL_REPORT=$(CURDIR)/reports/kill_campaign.jsonl \
	  $(BIN)/python -m pytest -q -n 2 --dist load tests/test_reliability_kill_campaign.py

bench: $(STAMP)
	$(BIN)/python -m pip install -q -e ".[engines]"
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) outputs .pytest_cache .ruff_cache
