# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cnmhe reproduce --quick --out runs/demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks scripts
	$(VENV)/bin/lint-imports
	$(VENV)/bin/pyright

# everything, as CI runs it, on two worker processes (scripts/run_tests.py: files whole, the
# longest first; a file whose worker died by a signal, not a test failure, runs once more)
test: $(STAMP) lint
	$(PY) scripts/run_tests.py

# without the tests marked slow (whole commands, long flights, programs of their own): a
# developer's quick check, on two workers like `make test`; `make test` runs everything
test-fast: $(STAMP) lint
	$(PY) -m pytest -m "not slow" -n 2 --dist loadfile

bench: $(STAMP)
	$(PY) benchmarks/bench_flight.py

clean:
	rm -rf $(VENV) runs .pytest_cache
