# Two commands do all set-up on a fresh machine:  make run   and   make test
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
FMUS   := build/fmus/.built

.PHONY: run test fmus lint bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

$(FMUS): $(STAMP) $(shell find fmus twin -name '*.py' -o -name '*.c' -o -name '*.cpp' -o -name '*.h' -o -name '*.txt' -o -name '*.xml' 2>/dev/null)
	$(PY) fmus/build.py --out build/fmus
	touch $(FMUS)

fmus: $(FMUS)

RUN_DIR ?= runs/make-run
TRAIN_STEPS ?= 50000
LIBRARY := 'scenarios/*.yaml'

# The main job: one scripted episode through the FMU co-simulation, MAPPO trained on the
# whole scenario library (one policy for every joint; resumed if interrupted), evaluated
# against the rule and the geometric controller on every shipped scenario under both
# acceptance rules, and the HTML report.
run: $(FMUS)
	$(PY) -m agent.cli demo --scenario scenarios/default.yaml --episodes 1
	$(PY) -m agent.cli train --scenario $(LIBRARY) --algo mappo \
	  --steps $(TRAIN_STEPS) --run-dir $(RUN_DIR) $$([ -f $(RUN_DIR)/checkpoint.pt ] && echo --resume)
	$(PY) -m agent.cli evaluate --policy $(RUN_DIR) rule geometric --scenarios $(LIBRARY) \
	  --episodes 50 --acceptance both --out $(RUN_DIR)/eval
	$(PY) -m agent.cli report $(RUN_DIR)/eval
	@echo "report: $(RUN_DIR)/eval/report/report.html"

# Two test processes (pytest-xdist; the tests' own env workers fill the cores too, so more
# only contend), each test module in one of them (groups: tests/conftest.py).
test: $(FMUS)
	$(PY) -m ruff check .
	$(PY) -m pytest -q -n 2 --dist loadgroup

bench: $(FMUS)
	$(PY) bench/twin_speed.py

clean:
	rm -rf build runs
