# biomassfe: the two set-up commands of the README are `make demo` and `make test`.
# Every target that runs Python first runs scripts/setup.sh (idempotent; about 2 s when nothing is
# missing) and then uses .venv/bin/python: Debian's interpreter, the only one that sees DOLFINx.

SHELL := /bin/bash
.DEFAULT_GOAL := help

PYTHON := .venv/bin/python
DEMO ?= demos/hopper_discharge.py
MPI_RANKS ?= 2
PYTEST_ARGS ?=

# Open MPI refuses to start as root (CI and Docker run as root) and to place more ranks than
# cores without these; environment variables, unlike --allow-run-as-root/--oversubscribe, are
# ignored by MPI implementations that do not know them. (rmaps_base_*: Open MPI 4, Debian 12;
# PRTE_*: Open MPI 5, Debian 13.)
MPI_ENV := OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 \
	OMPI_MCA_rmaps_base_oversubscribe=1 PRTE_MCA_rmaps_default_mapping_policy=:oversubscribe

# Under mpirun only rank 0 prints its pytest report (through a pipe, so without terminal
# progress codes) and the output ends with one summary line; another rank's report is printed
# only when that rank fails.
RANK0_ONLY := bash -c 'rank=$${OMPI_COMM_WORLD_RANK:-$${PMI_RANK:-0}}; \
	if [ "$$rank" = 0 ]; then "$$@" 2>&1 | cat; exit $${PIPESTATUS[0]}; fi; \
	log=$$(mktemp); rc=0; "$$@" >"$$log" 2>&1 || rc=$$?; \
	if [ $$rc -ne 0 ]; then echo "--- pytest on MPI rank $$rank (exit $$rc) ---"; cat "$$log"; fi; \
	rm -f "$$log"; exit $$rc' rank0-only

# pytest exits 5 when it collected no test: that is a failure here, not a pass.
define run_pytest
	rc=0; $(1) || rc=$$?; \
	if [ $$rc -eq 5 ]; then \
		echo "make test: FAILED: pytest collected no tests ($(2))" >&2; exit 1; \
	fi; exit $$rc
endef

.PHONY: help setup demo test test-serial test-mpi bench lint clean distclean

help:
	@echo "make demo   run $(DEMO)"
	@echo "make test   pytest tests serially, then tests/mpi under mpirun -n $(MPI_RANKS)"
	@echo "make bench  run every benchmarks/bench_*.py"
	@echo "make lint   ruff check and hadolint Dockerfile"
	@echo "make clean  remove caches and build files (distclean: also .venv)"
	@echo "Each runs scripts/setup.sh first (Debian packages, .venv, pip install -e .[dev])."

setup:
	@bash scripts/setup.sh

demo: setup
	@test -f "$(DEMO)" || { echo "make demo: $(DEMO) does not exist" >&2; exit 1; }
	$(PYTHON) $(DEMO)

test: setup
	@$(MAKE) --no-print-directory test-serial
	@$(MAKE) --no-print-directory test-mpi

test-serial:
	@echo "+ $(PYTHON) -m pytest tests $(PYTEST_ARGS)"
	@$(call run_pytest,$(PYTHON) -m pytest tests $(PYTEST_ARGS),serial run of tests/)

test-mpi:
	@if ! compgen -G "tests/mpi/test_*.py" >/dev/null && \
		! compgen -G "tests/mpi/*_test.py" >/dev/null; then \
		echo "make test: no tests/mpi/test_*.py, skipping the MPI run"; exit 0; \
	fi; \
	echo "+ mpirun -n $(MPI_RANKS) $(PYTHON) -m pytest tests/mpi -m mpi"; \
	$(call run_pytest,$(MPI_ENV) mpirun -n $(MPI_RANKS) $(RANK0_ONLY) \
		$(PYTHON) -m pytest tests/mpi -m mpi -p no:cacheprovider --color=no $(PYTEST_ARGS),\
		mpirun -n $(MPI_RANKS) on tests/mpi -m mpi)

bench: setup
	@shopt -s nullglob; benches=(benchmarks/bench_*.py); \
	if [ $${#benches[@]} -eq 0 ]; then echo "make bench: no benchmarks/bench_*.py yet"; fi; \
	for bench in "$${benches[@]}"; do \
		echo "+ $(PYTHON) $$bench"; $(PYTHON) "$$bench" || exit 1; \
	done

lint: setup
	$(PYTHON) -m ruff check .
	.venv/bin/hadolint Dockerfile

clean:
	find . \( -path ./.venv -o -path ./.git \) -prune -o \
		\( -name __pycache__ -o -name '*.egg-info' \) -type d -print0 | xargs -0 rm -rf
	find . \( -path ./.venv -o -path ./.git \) -prune -o \
		\( -name '*.nbi' -o -name '*.nbc' -o -name '*.pyc' \) -type f -print0 | xargs -0 rm -f
	rm -rf .pytest_cache .ruff_cache build dist

distclean: clean
	rm -rf .venv
