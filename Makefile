# rtexo: `make` sets up .venv and runs the paper's simulation; `make test` runs the whole suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/rehearse

.PHONY: all setup rehearse simulate compare test bench bench-long clean help

all: rehearse

help:
	@echo "make            set up .venv and rehearse the paper run over CAN into $(OUT)/"
	@echo "make simulate   the same run in one process into out/paper/"
	@echo "make compare    JS-IC, JS-TC and TS-IC side by side into out/compare/"
	@echo "make test       the whole test suite"
	@echo "make bench      benchmarks beside their anchors -> bench/results.json, bench/results.md"
	@echo "make bench-long the same with 10-minute realtime runs"

$(STAMP): pyproject.toml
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

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	@command -v cyclictest >/dev/null || (apt-get update -qq && apt-get install -y -qq rt-tests) \
		|| echo "cyclictest unavailable: its anchor figures will be missing"
	$(BIN)/python bench/run_all.py

bench-long: setup
	@command -v cyclictest >/dev/null || (apt-get update -qq && apt-get install -y -qq rt-tests) || true
	$(BIN)/python bench/run_all.py --long

clean:
	rm -rf out .pytest_cache .hypothesis
