# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates .venv when missing, installs torch first (a pinned CPU build; override with
# TORCH=...) and then this package with its dev extras.
PYTHON ?= python3
TORCH ?= torch==2.13.0
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out
PYTEST_ARGS ?= -q

.PHONY: demo test bench lint format clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m viz.demo --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

bench: $(STAMP)
	@# PASSIVE: idle OpenMP threads sleep instead of spinning, so 2 torch threads do not
	@# starve each other when anything else runs on this 2-core machine.
	@for f in benchmarks/bench_*.py; do OMP_WAIT_POLICY=PASSIVE $(PY) $$f || exit 1; done

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: $(STAMP)
	$(PY) -m ruff check --fix .
	$(PY) -m ruff format .

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache
