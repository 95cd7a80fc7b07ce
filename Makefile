# The two commands of the README: `make leaderboard` (the main job) and `make test`.
# Both create the environment on first use: .venv with torch==2.13.0 installed first (an unpinned
# torch would pull a multi-GB CUDA build), then the core and every plugin in editable mode.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PLUGINS := $(sort $(dir $(wildcard plugins/*/pyproject.toml)))
JOBS ?= 2
# the jobs' numerics (dsbench/numerics.py): auto = portable where the CPU can (those of the committed tables),
# else native; NUMERICS=native takes this CPU's own, about twice as fast for IL2S and not the committed digits
NUMERICS ?= auto

.PHONY: env leaderboard test bench reproducibility browser clean

env: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml $(wildcard plugins/*/pyproject.toml)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,ray]' $(addprefix -e ,$(PLUGINS))
	touch $@

# the headline comparison (issue 21, docs/protocol.md): every learner x the 24 lasa/heldout shapes, which no
# default was tuned on, x 3 seeds (the default), with 95% bootstrap intervals and tie marks. The tuning split's
# table (leaderboards/lasa.md) is made by the command in its header. The table is written even when jobs
# failed (it lists them); make still reports the failure. Numerics: see NUMERICS above (portable needs an x86-64
# CPU with AVX2 and FMA; with it the accuracy columns come out as committed on any such CPU); the tables show the
# rows of that numerics only, so a store that also holds the other kind (a `NUMERICS=native` run) mixes nothing
leaderboard: env
	mode=$(NUMERICS); [ "$$mode" != auto ] || \
	mode=$$($(BIN)/python -c 'from dsbench import numerics; print("native" if numerics.supported() else "portable")'); \
	status=0; $(BIN)/dsbench run -d lasa/heldout --results results/lasa -j $(JOBS) --numerics $$mode || status=$$?; \
	$(BIN)/dsbench leaderboard --results results/lasa -d lasa/heldout --numerics $$mode -o leaderboards/lasa-heldout.md && \
	$(BIN)/dsbench leaderboard --results results/lasa -d lasa/heldout --numerics $$mode --format csv \
		-o leaderboards/lasa-heldout.csv && exit $$status

# every core for the tests (one BLAS thread per worker: conftest.py; worksteal: a worker that runs dry takes
# queued tests from the other, so no long fit is left to run alone at the end), then the real-time ones (the
# ur_rtde emulator's) alone on a quiet machine; these race
# an emulator process at 500 Hz on a shared machine, so a failure is run again up to four times (a defect fails all
# five): on the 2-core VM on 2026-12-22 the grasp emulator test needed three tries at 907bb25 and failed three in a
# row at 41a8b0c (neither touched the emulator or its LinearDS model), and passed at once when run alone; not
# reproduced since, under up to six busy processes (its failure now reports what the arm touched), while the
# streamed docking test needed a second try in a fresh clone at 43ba4c7, with nothing printed of why; each failed
# try prints its traceback (--rerun-show-tracebacks), so a failure that passes on a later try is not lost
test: env
	status=0; $(BIN)/python -m pytest -q -n $(JOBS) --dist worksteal -m "not realtime" tests $(addsuffix tests,$(PLUGINS)) || status=$$?; \
	$(BIN)/python -m pytest -q -rR -m realtime --reruns 4 --rerun-show-tracebacks tests $(addsuffix tests,$(PLUGINS)) || status=$$?; exit $$status

# the report's browser test (tests/test_report_browser.py) drives the system's headless Chromium through
# Playwright's Python package (the test extra); `playwright install` would download a browser and fails offline
browser:
	@if [ -n "$$DSBENCH_CHROMIUM" ] && [ -x "$$DSBENCH_CHROMIUM" ]; then \
	    echo "Chromium: $$DSBENCH_CHROMIUM"; \
	elif command -v chromium >/dev/null || command -v chromium-browser >/dev/null || command -v google-chrome >/dev/null; then \
	    echo "Chromium: $$(command -v chromium || command -v chromium-browser || command -v google-chrome)"; \
	elif command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null && command -v chromium; \
	else \
	    echo "make browser: no Chromium, and no apt-get as root to install it: install chromium (Debian/Ubuntu:" \
	         "sudo apt-get install -y chromium) or set DSBENCH_CHROMIUM=/path/to/chromium" >&2; exit 1; \
	fi

# issue 19's speed figures: two `dsbench bench` runs of linear, IL2S, CLF-GMR and NEUM-GPR on lasa/GShape, each
# appended to benchmarks/speed.jsonl (machine, revision, date), then a table with medians and the targets
bench: env
	$(BIN)/python benchmarks/speed.py

# do this machine's fits agree with other machines' to the bit? one job per learner under native and portable
# numerics (dsbench/numerics.py), appended to benchmarks/reproducibility.jsonl and compared with its other machines
reproducibility: env
	$(BIN)/python benchmarks/reproducibility.py

clean:
	rm -rf $(VENV) results
