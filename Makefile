# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates .venv when missing, installs torch first (a pinned CPU build; override with
# TORCH=...) and then this package with its dev extras.
PYTHON ?= python3
TORCH ?= torch==2.13.0
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out
# One pytest worker per core, a file's tests on one worker (they share its module fixtures);
# tests/conftest.py starts the longest files first. `make test PYTEST_ARGS=-q` runs serially.
PYTEST_ARGS ?= -q -n auto --dist loadfile

.PHONY: demo test test-fast bench lint format clean venv browser

venv: $(STAMP)

# The dashboard tests and the demo's screenshots drive a real headless Chromium (Debian's
# package): installed here when missing and allowed (root, or sudo without a password);
# otherwise stop at once with the command to run, not minutes into the suite. It comes before the
# venv in the prerequisites so that a machine that cannot get a browser fails in its first second.
browser:
	@for b in chromium chromium-browser google-chrome chrome; do command -v $$b >/dev/null 2>&1 && exit 0; done; { \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; \
	  elif sudo -n true 2>/dev/null; then SUDO="sudo -n"; \
	  else echo "make: Chromium is missing; run: sudo apt-get install chromium"; exit 1; fi; \
	  echo "installing Debian's chromium (dashboard tests and demo screenshots)"; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q chromium >/dev/null; }

# pip at -qq: errors still print, but not the machine's index warnings nor setuptools' build
# notes (screens of them at -q); the echo lines say what is being installed.
$(STAMP): pyproject.toml
	@test -x $(PY) || { echo "make: creating $(VENV) with $(PYTHON)"; $(PYTHON) -m venv $(VENV); }
	@echo "make: installing pip and $(TORCH) (CPU build)"
	@$(PY) -m pip install -qq --upgrade pip
	@$(PY) -m pip install -qq "$(TORCH)"
	@echo "make: installing torchref with its dev extras (minutes on a fresh machine)"
	@$(PY) -m pip install -qq -e ".[dev]"
	@touch $(STAMP)
	@echo "make: $(VENV) ready"

demo: browser $(STAMP)
	$(PY) -m viz.demo --out $(OUT)

test: browser $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

# The fast tier for a contributor's edit loop: everything but the long files and the browser.
test-fast: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS) -m "not slow and not browser"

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
