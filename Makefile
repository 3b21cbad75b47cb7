# Quick start: `make run` and `make test`.  Both create .venv if it is missing: `make run` installs what
# running cmgsim needs, `make test` the test extras besides (pyproject.toml's [test]).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
RUN_STAMP  := $(VENV)/.installed-run
STAMP      := $(VENV)/.installed
# pip -q twice: only errors; setuptools' notes on editable installs are not for a user of make run
PIP_INSTALL := $(PY) -m pip install --quiet --quiet

.PHONY: run test bench soak clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL) --upgrade pip

$(RUN_STAMP): pyproject.toml | $(PY)
	@echo "make: installing cmgsim into $(VENV) (once; a minute or two)"
	$(PIP_INSTALL) -e .
	@touch $@

$(STAMP): pyproject.toml | $(PY)
	@echo "make: installing cmgsim and its test extras into $(VENV) (once; a few minutes)"
	$(PIP_INSTALL) -e '.[test]'
	@touch $@

run: $(RUN_STAMP)
	$(VENV)/bin/cmgsim run scenarios/rest_to_rest.toml
	@echo "make run: the FMUs are in build/fmus/ (CmgArray.fmu, SteeringLaw.fmu, Spacecraft.fmu), for fmpy or any FMI 2.0 host"

test: $(STAMP)
	$(PY) -m pytest -q

soak: $(STAMP)
	$(PY) -m pytest -q -s -m soak tests/orchestrator/test_soak.py

bench: $(STAMP)
	@for f in bench/*.py; do echo "== $$f"; $(PY) $$f || exit 1; done

clean:
	rm -rf out build .pytest_cache
