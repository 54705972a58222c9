# vict: `make study` reproduces the study, `make test` runs the tests, `make bench` the benchmarks.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
CORES  ?= 2

.PHONY: study test test-slurm bench dry-run lint format clean-results system-deps

# The virtual environment, with vict installed in editable mode; rebuilt when the pins change.
$(BIN)/vict: requirements.txt requirements-test.txt pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "make: $(PYTHON) not found; set PYTHON=/path/to/python3.11"; exit 2; }
	@$(MAKE) --no-print-directory system-deps
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r requirements.txt -r requirements-test.txt
	$(BIN)/pip install --quiet --no-deps -e .
	@touch $@

# open3d needs libusb-1.0 at import time; install it when we can, else say exactly what to run.
system-deps:
	@if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing libusb-1.0-0 (needed by open3d)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	else \
	  echo "make: open3d needs the system library libusb-1.0; run: sudo apt-get install libusb-1.0-0"; exit 2; \
	fi

study: $(BIN)/vict
	$(BIN)/snakemake --cores $(CORES)

dry-run: $(BIN)/vict
	$(BIN)/snakemake -n --cores $(CORES)

test: $(BIN)/vict
	$(BIN)/python -m pytest

# Opt-in, not part of `make test`: a one-node SLURM cluster on this machine (root, Debian's slurm-wlm and
# munge), the test study locally and through `--executor slurm --profile profiles/slurm`, the same metrics.
test-slurm: $(BIN)/vict
	@start=$$(date +%s); \
	bash tests/slurm/setup_cluster.sh && bash tests/slurm/run_slurm_test.sh; rc=$$?; \
	bash tests/slurm/teardown_cluster.sh; \
	echo "make test-slurm: $$(( $$(date +%s) - start )) s wall time (exit status $$rc)"; exit $$rc

bench: $(BIN)/vict
	$(BIN)/python bench/run_all.py

# ruff's linter on the Python, snakefmt (the formatter) on the Snakemake files, then Snakemake's own lint; pinned
# in requirements-test.txt and configured in pyproject.toml. `make format` applies the fixes. (ruff's formatter is
# not applied: it would reflow 110 files, +7049/-2581 lines, and lengthen functions past the 120-line limit.)
lint: $(BIN)/vict
	$(BIN)/ruff check .
	$(BIN)/snakefmt --check Snakefile rules
	$(BIN)/snakemake --lint --configfile config/config.yaml -d $$(mktemp -d)

format: $(BIN)/vict
	$(BIN)/ruff check --fix .
	$(BIN)/snakefmt Snakefile rules

clean-results:
	rm -rf results/* .snakemake
