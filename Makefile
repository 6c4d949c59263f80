# Quick start on a fresh clone:  make demo   |   make test
# Both create .venv if it is missing and install the project into it.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test lint bench diagram clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/icub-teleop run squat

# the layers and the absence of import cycles (contracts in pyproject.toml)
lint: $(STAMP)
	$(VENV)/bin/lint-imports

# two workers: CI has 2 cores, and the suite is CPU-bound (the timing-
# sensitive live tests adapt to the speed they measure); then the browser
# test alone (headless Chromium hangs when both cores are busy)
test: lint
	$(VENV)/bin/pytest -q -n 2 --dist worksteal -m "not browser"
	$(VENV)/bin/pytest -q -m browser

bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,bench]'
	$(VENV)/bin/icub-teleop bench

diagram: $(STAMP)
	$(VENV)/bin/icub-teleop diagram

clean-venv:
	rm -rf $(VENV)
