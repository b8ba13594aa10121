# Proctor: `make demo` runs the main job, `make test` the fast tests (a few minutes), `make test-all`
# every test (the slow ones too: process kills, chaos, containers, long runs). All create .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all bench venv clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/proctor up --actors 2 --steps 3000

# the fast suite in two worker processes (pytest-xdist): its tests wait on events more than they
# compute, so two workers on two cores halve its wall time (10.5 min serial, 4.4 min so, measured)
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" -n 2

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/proctor bench env --task active_track --json
	$(BIN)/proctor bench env --task gauze_retrieve --json

clean:
	rm -rf $(VENV) build *.egg-info
