# trackcosim: every target installs what it needs first (make install is idempotent).
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= results

.PHONY: install run run-direct fmus test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11 or run 'make PYTHON=/path/to/python3.11'"; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: install
	$(BIN)/trackcosim run --case all --out $(OUT)

run-direct: install
	$(BIN)/trackcosim run --engine direct --case all --out $(OUT)

fmus: install
	$(BIN)/trackcosim build --out build/fmus

test: install
	$(BIN)/python -m pytest

lint: install
	$(BIN)/ruff check .

bench: install
	$(BIN)/trackcosim bench --out $(OUT)

clean:
	rm -rf build $(OUT) .pytest_cache .ruff_cache
