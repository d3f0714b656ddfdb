# rtexo: `make` sets up .venv and runs the paper's simulation; `make test` runs the whole suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/rehearse

.PHONY: all setup rehearse simulate compare paper test test-serial test-slow schema bench bench-long clean help

all: rehearse

help:
	@echo "make            set up .venv and rehearse the paper run over CAN into $(OUT)/"
	@echo "make simulate   the same run in one process into out/paper/"
	@echo "make compare    JS-IC, JS-TC and TS-IC side by side into out/compare/"
	@echo "make test       the test suite on two workers, about 5 min (make test-serial: one process; the slow studies: make test-slow)"
	@echo "make schema     regenerate config/rtexo.schema.json after changing the config structs"
	@echo "make bench      benchmarks beside their anchors -> bench/results.json, bench/results.md"
	@echo "make bench-long the same with 10-minute realtime runs"

# the compiled hot path (setup.py): a module with a .pxd beside its .py; editing either rebuilds
HOT    := $(wildcard rtexo/*.pxd rtexo/*/*.pxd sim_plant/*.pxd sim_plant/*/*.pxd)

$(STAMP): pyproject.toml setup.py rtexo/compiled.py $(HOT) $(HOT:.pxd=.py)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $@

setup: $(STAMP)

rehearse: setup
	$(BIN)/rtexo rehearse --config config/paper.yaml --out $(OUT)

simulate: setup
	$(BIN)/rtexo simulate --config config/paper.yaml --out out/paper

compare: setup
	$(BIN)/rtexo simulate --config config/paper.yaml --controller all --out out/compare

# the figures docs/science.md quotes, from fresh runs: docs/results.md, docs/results_mismatch.png
# (rtexo/paper.py; the tuned gains come from config/tuned/, made by `rtexo tune`)
.PHONY: paper
paper: setup
	$(BIN)/python -m rtexo.paper

# the gate (CI): two workers (pytest-xdist, --dist loadgroup). The tests on the 1 kHz schedule run
# one after another in one worker (tests/conftest.py, group "realtime"), the in-process tests in
# the other at nice 10, so the realtime group, the long pole, gets the CPU when it needs it.
test: setup
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

# the same suite in one process (about 8 minutes here)
test-serial: setup
	$(BIN)/python -m pytest -q

test-slow: setup
	$(BIN)/python -m pip install --quiet -e '.[cluster]'
	$(BIN)/python -m pytest -q -m slow

schema: setup
	$(BIN)/rtexo config schema --out config/rtexo.schema.json

bench: setup
	@command -v cyclictest >/dev/null || (apt-get update -qq && apt-get install -y -qq rt-tests) \
		|| echo "cyclictest unavailable: its anchor figures will be missing"
	$(BIN)/python bench/run_all.py

bench-long: setup
	@command -v cyclictest >/dev/null || (apt-get update -qq && apt-get install -y -qq rt-tests) || true
	$(BIN)/python bench/run_all.py --long

clean:
	rm -rf out .pytest_cache .hypothesis build $(STAMP)
	find rtexo sim_plant \( -name '*.so' -o -name '*.c' -o -name '*.source-sha256' \) -delete
