# chebyshade: every target sets up .venv on first use.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
OUT    ?= build

.PHONY: all error test bench clean

all: error

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# main job (until the Verilog generator lands): error report of the default preset
error: $(STAMP)
	$(PY) -m gen error --preset default --json $(OUT)/error_default.json

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/bench_model.py

clean:
	rm -rf $(OUT) .pytest_cache
