# The two commands of the README: `make leaderboard` (the main job) and `make test`.
# Both create the environment on first use: .venv with torch==2.13.0 installed first (an unpinned
# torch would pull a multi-GB CUDA build), then the core and every plugin in editable mode.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PLUGINS := $(sort $(dir $(wildcard plugins/*/pyproject.toml)))
JOBS ?= 2

.PHONY: env leaderboard test bench clean

env: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml $(wildcard plugins/*/pyproject.toml)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,ray]' $(addprefix -e ,$(PLUGINS))
	touch $@

# the table is written even when jobs failed (it lists them); make still reports the failure
leaderboard: env
	status=0; $(BIN)/dsbench run -d lasa/six --results results/lasa -j $(JOBS) || status=$$?; \
	$(BIN)/dsbench leaderboard --results results/lasa -d lasa/six -o leaderboards/lasa.md && exit $$status

test: env
	$(BIN)/python -m pytest -q tests $(addsuffix tests,$(PLUGINS))

bench: env
	$(BIN)/dsbench bench -d lasa/GShape

clean:
	rm -rf $(VENV) results
