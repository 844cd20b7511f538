# chebyshade: every target sets up .venv on first use.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
OUT    ?= build

.PHONY: all error test test-slow bench clean

all: error

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# main job (until the Verilog generator lands): error report of the default preset
error: $(STAMP)
	$(PY) -m gen error --preset default --json $(OUT)/error_default.json

# the README's test command: everything but the slow tier (`make test-slow`)
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(PY) bench/bench_model.py

clean:
	rm -rf $(OUT) .pytest_cache
