# rtexo: `make` sets up .venv and runs the paper's simulation; `make test` runs the whole suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/paper

.PHONY: all setup simulate compare test bench clean help

all: simulate

help:
	@echo "make            set up .venv and run the paper simulation into $(OUT)/"
	@echo "make compare    JS-IC, JS-TC and TS-IC side by side into out/compare/"
	@echo "make test       the whole test suite"
	@echo "make bench      benchmarks (figures printed as JSON)"

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $@

setup: $(STAMP)

simulate: setup
	$(BIN)/rtexo simulate --config config/paper.yaml --out $(OUT)

compare: setup
	$(BIN)/rtexo simulate --config config/paper.yaml --controller all --out out/compare

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python bench/bench_simulate.py

clean:
	rm -rf out .pytest_cache .hypothesis
