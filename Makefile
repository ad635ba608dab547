# Two entry points for a fresh machine; each sets itself up.
#   make demo  - the main job on the small default
#   make test  - the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.thrombonav-installed
DEMO_DIR ?= outputs/demo

.PHONY: demo test lint setup

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) scripts/describe_patients.py
	$(PY) scripts/show_patients.py --out $(DEMO_DIR)/patients.png
	$(PY) scripts/play.py --task A1 --patient P01 --controller scripted --steps 120 --out $(DEMO_DIR)/play
	$(PY) scripts/pipeline.py experiment=pipeline_smoke hydra.run.dir=$(DEMO_DIR)/pipeline
	@echo "demo artefacts in $(DEMO_DIR)/"

test: $(STAMP)
	$(PY) -m pytest

lint: $(STAMP)
	$(PY) -m ruff check .
