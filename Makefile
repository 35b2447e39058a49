# fpirhc: two commands do everything on a fresh machine: `make sweep` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MPLBACKEND ?= Agg

.PHONY: venv sweep summary paper readings study test test-fast test-slurm clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# compat: the checkout itself on sys.path (a .pth), so that Hydra's plugin scan of the hydra_plugins
	# namespace finds hydra_plugins/fpirhc_launcher (setuptools' default editable finder hides it from the scan)
	$(BIN)/python -m pip install -q -e '.[dev]' --config-settings editable_mode=compat
	touch $(STAMP)

venv: $(STAMP)

# the main job: fig9 at horizons 6, 10, 20 with the paper's iteration and the converged optimum (six jobs)
# into ./results (cached runs are reused), then the summary table
sweep: $(STAMP)
	$(BIN)/python -m fpirhc.sweep +horizon=6,10,20 optimizer=transpose,shooting
	$(BIN)/python -m fpirhc.analysis summary --by scenario,horizon,optimizer.rule --where scenario=fig9

summary: $(STAMP)
	$(BIN)/python -m fpirhc.analysis summary --by scenario,horizon

# the paper's figures and tables into analysis/paper_snapshot/ (committed), and the generated part of
# REPRODUCTION.md, from the store ./results that the horizon study reads; `python -m fpirhc.paper` alone writes to
# paper_out/ and keeps its runs in paper_out/store/
paper: $(STAMP)
	$(BIN)/python analysis/horizon_study.py --out analysis/paper_snapshot/horizon_study
	$(BIN)/python -m fpirhc.paper --store results --out analysis/paper_snapshot --reproduction REPRODUCTION.md

# the whole space of readings (sweeps/readings_full*.yaml, 11,664 jobs of 2 s: 1 h 46 min with the extras on 2 shared cores) and the
# extra runs of the top readings, in a store of its own; readings.md and its figures into analysis/paper_snapshot/
readings: $(STAMP)
	$(BIN)/python -m fpirhc.paper --readings --readings-only --store results-readings --out analysis/paper_snapshot --reproduction REPRODUCTION.md

study: $(STAMP)
	$(BIN)/python analysis/horizon_study.py

# the package byte-compiled first: where PYTHONDONTWRITEBYTECODE is set (our machines set it), Python writes no .pyc
# itself, and each of the suite's ~200 Python processes compiled the package's sources again (~0.07-0.2 s each)
COMPILE := $(BIN)/python -m compileall -q fpirhc hydra_plugins > /dev/null

test: $(STAMP)
	$(COMPILE)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=30

test-fast: $(STAMP)
	$(COMPILE)
	$(BIN)/python -m pytest -q -m "not slow"

# the Slurm path against a real single-node Slurm on 127.0.0.1: scripts/slurm-local.sh starts it (installing
# slurm-wlm, slurmdbd, munge and mariadb-server with apt the first time: root), tests/test_slurm.py runs (failing,
# not skipping, without a Slurm), and Slurm is stopped again by its PIDs, also when a test fails
test-slurm: $(STAMP)
	nice -n 5 scripts/slurm-local.sh start || { scripts/slurm-local.sh stop; exit 1; }
	eval "$$(scripts/slurm-local.sh env)" && FPIRHC_REQUIRE_SLURM=1 nice -n 5 $(BIN)/python -m pytest -q -n 0 -rP \
	  tests/test_slurm.py; rc=$$?; scripts/slurm-local.sh stop; exit $$rc

clean:
	rm -rf $(VENV) results multirun outputs paper_out .pytest_cache
