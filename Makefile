# Two commands: `make demo` and `make test`. Both create .venv and install the package first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench bench-memory readme-numbers check-readme clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@# compile the numba kernels and the bytecode now, so that the first run is as fast as the next ones
	$(PY) -m compileall -q rapins_grav
	$(PY) -c "import rapins_grav.ins.rapins as r, rapins_grav.gravity.interp as i; r.warm(); i.warm()"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rapins-grav run scenarios/survey_lawnmower.toml --out out/survey_lawnmower

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(VENV)/bin/rapins-grav bench

# rewrite the README's demo table and noise budget from a fresh demo run (after an intended change of the numbers)
readme-numbers: $(STAMP)
	$(PY) tests/test_readme.py --update

# compare the README's demo numbers and library snippet with a fresh run (also part of `make test`)
check-readme: $(STAMP)
	$(PY) -m pytest -q tests/test_readme.py

bench-memory: $(STAMP)   # peak RSS of one mission (default the 72 h transit); e.g. ARGS="--hours 720 --limit-gb 2"
	$(VENV)/bin/rapins-grav bench --memory $(ARGS)

clean:
	rm -rf out .pytest_cache
