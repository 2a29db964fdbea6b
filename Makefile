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

demo: setup  ## build the FMUs, run the paper's experiment, then find a hidden effect and fix it
	$(VENV)/bin/mrm-cosim build --out build/fmus
	$(VENV)/bin/mrm-cosim run scenarios/paper_2dof.toml --out out/paper_2dof
	$(VENV)/bin/mrm-cosim figures out/paper_2dof/results.csv --out out/paper_2dof/figures
	$(VENV)/bin/mrm-cosim synth --effect position_friction --seed 1 -o out/position_friction.csv.gz
	$(VENV)/bin/mrm-cosim diagnose out/position_friction.csv.gz --json out/diagnosis.json --report out/report
	$(VENV)/bin/mrm-cosim improve out/position_friction.csv.gz --add position_friction --save-model out/model.toml --json out/improve.json --report out/report

test: setup  ## lint and the test suite (what CI runs); installs libtbb12 and chromium if it can
	bash .ci/sysdeps
	$(VENV)/bin/ruff check mrm_cosim fmus tests benchmarks
	$(PY) -m pytest -q

lint: setup  ## ruff over the code, tests and benchmarks
	$(VENV)/bin/ruff check mrm_cosim fmus tests benchmarks

bench: setup  ## speed and accuracy figures (not part of the tests; about an hour)
	$(PY) benchmarks/plant_speed.py
	$(PY) benchmarks/convergence.py
	$(PY) benchmarks/arm_convergence.py
	$(PY) benchmarks/estimator_accuracy.py --closed-loop 80 --fmu-timing
	$(PY) benchmarks/estimator_crossval.py --jobs 2
	$(PY) benchmarks/tracking.py
	$(PY) benchmarks/paper_experiment.py --out out/bench_figures
	$(PY) benchmarks/cosim_speed.py
	$(PY) benchmarks/arm_closed_loop.py
	$(PY) benchmarks/diagnosis_table.py --improve
	$(PY) benchmarks/diagnosis_alien.py

clean:
	rm -rf build out .pytest_cache
