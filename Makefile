# advguide: the two README commands (`make figures`, `make test`) set up .venv themselves.
SHELL := /bin/bash
VENV := .venv
STAMP := $(VENV)/.installed
export HF_HUB_OFFLINE := 1
export MPLBACKEND := Agg

.PHONY: tour test venv readme bench example docs outputs core-install

$(STAMP): settings.ini setup.py
	bash .ci/venv.sh

venv: $(STAMP)

## print the bundled example dataset's chunk table summary (the README's tour)
tour: $(STAMP)
	$(VENV)/bin/python -c "from advguide.data import tour; tour()"

## the tests: export/clean checks, nbdev_test (slow cells skipped), pytest
test: $(STAMP)
	bash .ci/check.sh

## the lint gate alone (make test runs it too): ruff over the library, notebooks, tests, benchmarks and CI scripts
.PHONY: lint
lint: $(STAMP)
	$(VENV)/bin/ruff check advguide tests benchmarks pilots .ci nbs

## the documentation site, offline (Sphinx + myst-nb): every notebook with its outputs and API entries -> _build/html/
docs: $(STAMP)
	$(VENV)/bin/python .ci/docs.py

## re-execute every notebook in place so it is committed with its outputs (make test checks they are current)
outputs: $(STAMP)
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(VENV)/bin/python .ci/outputs.py

## the light install alone (make test runs it too): the wheel, core-only, in a fresh Python 3.10 venv, numeric core tests
core-install:
	bash .ci/core_install.sh

## regenerate README.md from nbs/index.ipynb
readme: $(STAMP)
	$(VENV)/bin/python .ci/readme.py

## regenerate the committed example dataset under advguide/example (shipped in the package)
example: $(STAMP)
	$(VENV)/bin/python -c "from advguide.synth import write_example; write_example()"

## benchmarks (not part of the tests)
bench: $(STAMP)
	$(VENV)/bin/python benchmarks/bench_chunks.py
	$(VENV)/bin/python benchmarks/bench_numerics.py
	$(VENV)/bin/python benchmarks/bench_critic.py
	$(VENV)/bin/python benchmarks/bench_actor.py
	OMP_NUM_THREADS=1 $(VENV)/bin/python benchmarks/bench_stack.py
	MUJOCO_GL=egl $(VENV)/bin/python benchmarks/bench_sim.py
	MUJOCO_GL=egl OMP_NUM_THREADS=1 $(VENV)/bin/python benchmarks/bench_trials.py
	MUJOCO_GL=egl OMP_NUM_THREADS=1 $(VENV)/bin/python benchmarks/bench_write.py

## the main job: regenerate the paper's figures and tables into figures/ (every nbs/figures/*.ipynb under papermill)
.PHONY: figures
figures: $(STAMP)
	$(VENV)/bin/python .ci/figures.py

## the simulated study from nothing (data, critics, calibration, actors, trials, its figures): writes data/sim/ and figures/sim_*, resumable;
## SEED=k runs pipeline seed k alone (data/sim/seed-k/, one working session), then pools the seeds done so far;
## TASKS=transfer reruns that task alone, keeping the seed's other tasks' results (refused if their settings changed);
## OUT=dir WORK=data/sim/_work stages a rerun outside data/sim (one design there until every seed is rerun), sharing the cache
## (a staged run leaves figures/ alone: they render data/sim, which it does not change)
.PHONY: study
SEED ?=
TASKS ?=
OUT ?=
WORK ?=
study: $(STAMP)
	MUJOCO_GL=egl PYTHONWARNINGS="ignore:IProgress not found" $(VENV)/bin/python .ci/study.py $(if $(SEED),--seed $(SEED)) $(if $(TASKS),--tasks $(TASKS)) $(if $(OUT),--out-dir $(OUT)) $(if $(WORK),--work-dir $(WORK))
	$(if $(OUT),,$(VENV)/bin/python .ci/figures.py --sim-only)
