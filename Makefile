# agrilog set-up: a virtual environment in .venv, torch's CPU build first, then the project.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO_OUT ?= demo-out

.PHONY: install demo test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

install: $(VENV)/.kernels-compiled

# torch is installed on its own first: a plain `pip install torch` would fetch a multi-GB CUDA
# build, while torch==2.13.0 is the CPU build this machine keeps on disk.
$(VENV)/.installed: $(BIN)/python pyproject.toml
	@$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install --quiet "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $@

# numba compiles each kernel on its first call and caches it beside the source: do it once here
# (about 50 s), not in the first simulate / ingest / label, and again whenever agrilog changes.
$(VENV)/.kernels-compiled: $(VENV)/.installed $(shell find agrilog -name '*.py')
	$(BIN)/python -m agrilog.compile_kernels
	touch $@

demo: install
	$(BIN)/agrilog demo --out $(DEMO_OUT) --force

test: install
	$(BIN)/python -m pytest -q -n 2

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: install
	$(BIN)/python benchmarks/hough.py
	$(BIN)/python benchmarks/ingest.py
	$(BIN)/python benchmarks/model.py speed

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info
