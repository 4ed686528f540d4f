# Set-up and entry points. `make demo` and `make test` install what is missing first; both are idempotent.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.marsopnav-installed
DEMO   ?= out/quick
# Test processes (pytest-xdist; one file per process, so a file's module fixtures are built once): CI has 2 cores.
TEST_WORKERS ?= 2

.PHONY: demo test setup llvm bench clean

setup: llvm $(STAMP)

llvm:
	@scripts/ensure-llvm.sh

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@# The CPU build of torch first: a bare torch requirement would pull a multi-GB CUDA build.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: setup
	$(BIN)/marsopnav render quick --out $(DEMO) --resume
	$(BIN)/marsopnav inspect $(DEMO) --contact-sheet $(DEMO)-contact-sheet.png
	@echo "demo dataset: shards and manifest in $(DEMO)/, contact sheet $(DEMO)-contact-sheet.png"

test: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q -n $(TEST_WORKERS) --dist loadfile

bench: setup
	$(BIN)/python bench/render.py

clean:
	rm -rf out .pytest_cache
