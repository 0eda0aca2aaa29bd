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

# everything, as CI runs it: the fast set, the slow end-to-end runs, and the README's commands
# with the tiny reproduction, each set in its own process. A set whose process dies by a signal
# (seen: a segfault inside libgcc's unwinder during XLA work; an abort inside JAX's persistent
# compilation-cache read, of an entry left by a process killed while it wrote; not a test
# failure) is run once more and says so; a failing test fails at once.
E2E = tests/test_readme_commands.py tests/test_reproduce_tiny.py
test: $(STAMP) lint
	@for set in "-m 'not slow'" "-m slow $(addprefix --ignore=,$(E2E))" "-m slow $(E2E)"; do \
	  echo "== pytest $$set"; \
	  eval $(PY) -X faulthandler -m pytest $$set; rc=$$?; \
	  if [ $$rc -ge 128 ]; then \
	    echo "pytest $$set died by signal $$((rc - 128)); running that set once more" >&2; \
	    eval $(PY) -X faulthandler -m pytest $$set; rc=$$?; \
	  fi; \
	  [ $$rc -eq 0 ] || exit $$rc; \
	done

# without the end-to-end runs marked slow (whole commands, long flights): a developer's quick check
test-fast: $(STAMP) lint
	$(PY) -m pytest -m "not slow"

bench: $(STAMP)
	$(PY) benchmarks/bench_flight.py

clean:
	rm -rf $(VENV) runs .pytest_cache
