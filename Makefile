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
# (about 45 s), not in the first simulate / ingest / label, and again when a kernel's file (or
# the install) changes. A failure here only warns: the commands then compile on first use.
KERNEL_SOURCES := $(shell grep -rl --include='*.py' 'numba\.njit' agrilog) agrilog/compile_kernels.py
$(VENV)/.kernels-compiled: $(VENV)/.installed $(KERNEL_SOURCES)
	$(BIN)/python -m agrilog.compile_kernels || echo "warning: numba kernels not compiled ahead"
	touch $@

demo: install
	$(BIN)/agrilog demo --out $(DEMO_OUT) --force

test: install
	$(BIN)/python -m pytest -q -n 2

lint: $(VENV)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: install
	$(BIN)/python benchmarks/hough.py
	$(BIN)/python benchmarks/ingest.py
	$(BIN)/python benchmarks/model.py speed

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info
