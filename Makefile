# rtexo: `make` sets up .venv and runs the paper's simulation; `make test` runs the whole suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/rehearse

.PHONY: all setup rehearse simulate compare test bench clean help

all: rehearse

help:
	@echo "make            set up .venv and rehearse the paper run over CAN into $(OUT)/"
	@echo "make simulate   the same run in one process into out/paper/"
	@echo "make compare    JS-IC, JS-TC and TS-IC side by side into out/compare/"
	@echo "make test       the whole test suite"
	@echo "make bench      benchmarks (figures printed as JSON)"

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
	$(BIN)/python bench/bench_simulate.py

clean:
	rm -rf out .pytest_cache .hypothesis
