# Everything the project needs is installed by these targets into .venv (Python >= 3.11 only).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup  ## build the FMUs, then drive the plant with the reference experiment
	$(VENV)/bin/mrm-cosim build --out build/fmus
	$(VENV)/bin/mrm-cosim replay ../shared/data/reference_nominal.csv.gz --stop-time 2 --out out/replay

test: setup  ## lint and the test suite (what CI runs)
	$(VENV)/bin/ruff check mrm_cosim fmus tests benchmarks
	$(PY) -m pytest -q

bench: setup  ## speed and accuracy figures (not part of the tests)
	$(PY) benchmarks/plant_speed.py
	$(PY) benchmarks/convergence.py

clean:
	rm -rf build out .pytest_cache
