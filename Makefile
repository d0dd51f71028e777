# Two commands from a fresh clone: `make demo` and `make test`. Both bootstrap .venv from the
# repo's own files (python3 -m venv + pip install, then numba's kernels compiled once by
# app.warm_up so no service compiles on its first start), and are quick once it is set up.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
ARGS ?=

.PHONY: demo test bench soak venv clean

$(STAMP): pyproject.toml
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[test]'
	$(VENV)/bin/python -m app.warm_up
	@touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -p no:cacheprovider $(ARGS)

demo: $(STAMP)
	$(VENV)/bin/srs demo $(ARGS)

# The soak (2 simulated hours of the launched system, 15-25 min of wall time) is its own target.
bench: $(STAMP)
	@for b in bench/bench_*.py; do m=$$(basename $$b .py); [ $$m = bench_soak ] && continue; echo "== $$m"; $(VENV)/bin/python -m bench.$$m || exit 1; done

soak: $(STAMP)
	$(VENV)/bin/python -m bench.bench_soak $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
