# sonoptic — the two commands: `make demo` and `make test`. Both create the
# environment (.venv) on a fresh machine first.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
DEMO_OUT ?= demo-output
PYTEST_ARGS ?= -n 2

CHROMIUM ?= /usr/bin/chromium

.PHONY: env browser demo test test-fast lint typecheck bench clean

$(STAMP): pyproject.toml setup.py src/sonoptic/_kernels.pyx src/sonoptic/optical/_kernels.pyx \
		src/sonoptic/calibration/_kernels.pyx
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

env: $(STAMP)

# Debian's chromium for the GUI's browser tests (Playwright drives it; no browser download).
# Installed when running as root; otherwise those tests skip and say how to install it.
browser:
	@[ -x $(CHROMIUM) ] || [ "$$(id -u)" != 0 ] || { echo "installing Debian chromium for the browser tests"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }
	@[ -x $(CHROMIUM) ] || echo "note: $(CHROMIUM) missing, browser tests will skip (sudo apt-get install chromium)"

demo: env
	$(VENV)/bin/sonoptic demo --out $(DEMO_OUT)

lint: env
	$(VENV)/bin/ruff check src tests benchmarks

typecheck: env
	$(VENV)/bin/mypy

test: env browser lint typecheck
	$(PY) -m pytest $(PYTEST_ARGS)

test-fast: env
	$(PY) -m pytest $(PYTEST_ARGS) -m "not slow"

bench: env
	$(PY) benchmarks/run.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache .ruff_cache .mypy_cache .hypothesis
