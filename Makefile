# realctl: setup is `make install` then `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
PROFILE ?= paper
# The CPU build of torch: a bare `torch` on a machine without it pulls a multi-GB CUDA build.
TORCH ?= torch==2.13.0
TORCH_INDEX ?=

.PHONY: install test lint reproduce bench clean

install: $(BIN)/realctl

$(BIN)/realctl: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(TORCH) $(TORCH_INDEX)
	$(BIN)/pip install -q -e '.[dev]'
	@touch $@

# Test files spread over TEST_JOBS processes (pytest-xdist), each file whole on one process so
# its module fixtures (the smoke stores) are built once; every process runs torch on one thread.
TEST_JOBS ?= 2
test: install
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadfile

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

reproduce: install
	$(BIN)/realctl reproduce --profile $(PROFILE)

bench: install
	$(BIN)/python bench/run.py

clean:
	rm -rf .pytest_cache build *.egg-info
