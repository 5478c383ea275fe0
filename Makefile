# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
SBC := $(BIN)/sbc

.PHONY: demo test fuzz bench install clean interop

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (Python 3.11 is required)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

install: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .

# The standard gate grid (sbc_cli/gate.py, its one home), read once the package is installed.
STD_BOUNDS = $(shell $(BIN)/python -c 'from sbc_cli.gate import STANDARD_BOUNDS_M as b; print(",".join(map(str, b)))')

demo: install
	$(SBC) warmup
	$(SBC) build-map samples/gate.stl --bounds-m=$(STD_BOUNDS) --force -o maps/gate.h5 --xdmf
	$(SBC) inflate maps/gate.h5 --translation-m 0.1,0.1,0.1 --yaw-deg 10 --force \
		-o maps/gate-inflated.h5 --mesh-out maps/gate-inflated.stl
	$(SBC) plot-field maps/gate.h5 --compare maps/gate-inflated.h5 --force -o maps/field.png
	$(SBC) replay samples/log.mcap --map maps/gate-inflated.h5 --force \
		-o maps/log-safe.mcap --report maps/log-report.json --plot maps/log-replay.png
	@echo
	@echo "outputs:"
	@echo "  maps/gate.h5               distance map of the sample gate (maps/gate.xmf opens it in ParaView)"
	@echo "  maps/gate-inflated.h5      worst-case map under 0.1 m / 10 deg gate-pose error"
	@echo "  maps/gate-inflated.stl     the inflated gate surface"
	@echo "  maps/field.png             safe-action arrow fields, raw vs inflated (like the paper's Figs. 1-2)"
	@echo "  maps/log-safe.mcap         the sample flight with the filter's safe commands (open in Foxglove)"
	@echo "  maps/log-report.json       where the filter stepped in; maps/log-replay.png its trajectory plot"

test: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@# the TypeScript readers Foxglove uses (tests/test_interop.py), where node and npm are; without them those tests skip
	@if command -v npm >/dev/null 2>&1; then \
		(cd tests/interop && npm ci --no-audit --no-fund --silent) || echo "warning: npm ci failed in tests/interop: the TypeScript interop tests will skip"; \
	else echo "note: no npm: the TypeScript interop tests (tests/test_interop.py) will skip"; fi
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# sbc's outputs read by the TypeScript readers Foxglove uses (node and npm needed; `make test` skips them)
interop: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	cd tests/interop && npm ci --no-audit --no-fund
	$(BIN)/python -m pytest -q tests/test_interop.py

# the byte-mutation fuzzers with a longer budget than CI's (SBC_FUZZ_EXAMPLES examples each)
FUZZ_EXAMPLES ?= 20000
fuzz: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	SBC_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(BIN)/python -m pytest -q tests/test_fuzz_maps.py

bench: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	$(BIN)/python benchmarks/build_map.py
	$(BIN)/python benchmarks/inflate.py
	$(BIN)/python benchmarks/filter.py
	$(BIN)/python benchmarks/replay.py

# the MCAP byte-mutation fuzzer with a longer budget than the normal suite's (random seeds)
FUZZ_LOG_EXAMPLES ?= 5000
fuzz-logs: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	SBC_FUZZ_EXAMPLES=$(FUZZ_LOG_EXAMPLES) $(BIN)/python -m pytest -q tests/test_fuzz_logs.py

clean:
	rm -rf $(VENV) build *.egg-info
