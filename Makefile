# The two user commands: `make serve` (the dashboard on the simulated plant of the `rig`
# preset at http://127.0.0.1:8080; the design study is `rwp-twin serve --preset design-study`
# or one click in the Plant folder) and `make test` (the whole suite).
# Both build .venv from nothing when it is missing or older than pyproject.toml.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: serve test lint bench clean cli-reference firmware-check

$(BIN)/rwp-twin: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

serve: $(BIN)/rwp-twin
	$(BIN)/rwp-twin serve --preset rig --host 127.0.0.1 --port 8080

# The suite in two steps (docs/testing.md): what does not depend on the machine's timing on
# two xdist workers, one test file per worker, then the timing-sensitive tests alone. Both
# steps run; the target fails if either does. Each prints its slowest tests: where the
# suite's time goes (docs/testing.md).
test: $(BIN)/rwp-twin
	$(BIN)/ruff check rwp_twin tests
	$(BIN)/mypy
	status=0; \
	$(BIN)/python -m pytest -n 2 --dist loadfile -m "not serial" --durations=15 || status=$$?; \
	$(BIN)/python -m pytest -m serial --durations=25 || status=$$?; \
	exit $$status

lint: $(BIN)/rwp-twin
	$(BIN)/ruff check rwp_twin tests
	$(BIN)/mypy

# docs/cli.md from the parser (tests/test_cli_reference.py fails when they disagree); written
# to a temporary file first, so that a failing build leaves the page as it was.
cli-reference: $(BIN)/rwp-twin
	$(BIN)/rwp-twin --cli-reference > docs/cli.md.new
	mv docs/cli.md.new docs/cli.md

# The exported controller on Cortex-M4F and Cortex-M3 under qemu (docs/firmware.md).
firmware-check: $(BIN)/rwp-twin
	mkdir -p build/firmware
	for target in cortex-m4 cortex-m3; do for real in double float; do \
	  $(BIN)/rwp-twin export c --preset rig --real $$real --out build/firmware/$$real \
	    --verify --target $$target --json build/firmware/$$target-$$real.json || exit 1; \
	done; done

bench: $(BIN)/rwp-twin
	$(BIN)/rwp-twin bench size

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
