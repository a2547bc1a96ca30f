# realctl: setup is `make install` then `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
PROFILE ?= paper
# The CPU build of torch: a bare `torch` on a machine without it pulls a multi-GB CUDA build.
TORCH ?= torch==2.13.0
TORCH_INDEX ?=

.PHONY: install test lint reproduce bench mutants clean cli-reference peers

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

# docs/CLI.md's options table, generated from the CLI (a test fails while they disagree).
cli-reference: install
	$(BIN)/python -m realctl.cli.reference docs/CLI.md

bench: install
	$(BIN)/python bench/run.py

# The peers' own virtual environments (bench/peers/README.md), never the project's .venv:
# mbrl-lib's MBPO in bench/peers/.venv-mbrl, its versions written to bench/peers/mbrl-freeze.txt.
peers:
	PY=$(PY) TORCH='$(TORCH)' TORCH_INDEX='$(TORCH_INDEX)' bench/peers/build.sh

# Mutation testing (docs/TESTING.md): mutmut mutates real/ and realctl/report/claims.py
# ([tool.mutmut] in pyproject.toml) and runs the fast unit tests against each mutant, on
# MUTANT_JOBS processes. MUTANTS picks the mutants by name pattern: by default the core modules
# (planners, adversary, model_env, models, claims): 2834 mutants, 44 min on a fresh clone with
# about one core of 2 free (docs/TESTING.md); `make mutants MUTANTS=` runs every mutant of
# real/ (several hours).
# The report (per-module kill rate, the survivors) goes to mutants/report.md.
MUTANT_JOBS ?= 2
CORE_MUTANTS := real.planners.* real.adversary.* real.model_env.* real.models.* realctl.report.claims.*
MUTANTS ?= $(CORE_MUTANTS)
mutants: install
	OMP_NUM_THREADS=1 $(BIN)/mutmut run --max-children $(MUTANT_JOBS) $(foreach p,$(MUTANTS),"$(p)")
	$(BIN)/python tools/mutants_report.py $(foreach p,$(MUTANTS),"$(p)") | tee mutants/report.md

clean:
	rm -rf .pytest_cache build *.egg-info mutants
