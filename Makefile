# `make demo` and `make test` do all set-up on a fresh machine.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
INTEROP := .venv-interop

.PHONY: setup lint format test test-long bench-smoke interop-env test-interop test-fast demo bench docs reports policy-quality policy-quality-icu ope-icu baselines ope table8 figure2 paper paper-small clean

setup: $(STAMP)

# torch first, pinned: the CPU build lies on disk here; a plain `torch` pulls a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[dev]"
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

test: lint
	$(BIN)/python -m pytest -q -m "not benchmark and not long"

# the longest end-to-end runs (every stage killed and rerun, the tiny grid, the online learning runs,
# the policy-quality and OPE studies on both worlds: about 8 minutes), apart so that `make test` stays
# under 10; CI runs it after `make test`
test-long: setup
	$(BIN)/python -m pytest -q -m long

# every benchmarks/ script at a tiny size, into a temporary folder (CI runs it after `make test`)
bench-smoke: setup
	$(BIN)/python -m pytest -q -m benchmark

# d3rlpy pins an older gymnasium than the maze extra: its tests (marked interop) and the policy
# benchmark's d3rlpy worker run in a venv of their own
interop-env: $(INTEROP)/.installed

$(INTEROP)/.installed: pyproject.toml
	test -x $(INTEROP)/bin/python || $(PY) -m venv $(INTEROP)
	$(INTEROP)/bin/pip install -q --upgrade pip
	$(INTEROP)/bin/pip install -q torch==2.13.0
	$(INTEROP)/bin/pip install -q -e ".[interop]" pytest
	touch $@

test-interop: $(INTEROP)/.installed
	$(INTEROP)/bin/python -m pytest -q -m interop tests/pipelines/stages/test_export.py tests/benchmarks/test_policy_benchmark.py

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

demo: setup
	$(BIN)/sepsis-rl demo

bench: setup $(INTEROP)/.installed
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

# docs/cli.md from the commands and config models (a test fails when it is stale)
docs: setup
	$(BIN)/python -m cli.reference

reports: setup
	$(BIN)/sepsis-rl study simulator --patients 17898 --rollout-patients 5000 --seed 0

# reports/policy_quality.md: every learner x reward on the simulator, in truth (the longest report)
policy-quality: setup
	$(BIN)/sepsis-rl study policy-quality --config pipelines/configs/policy_quality.toml --run runs/policy-quality --out reports

# reports/icu_sepsis/policy_quality.md: every learner on ICU-Sepsis's MDP in exact truth (the icu-sepsis extra)
policy-quality-icu: setup
	$(BIN)/sepsis-rl study policy-quality --config pipelines/configs/policy_quality_icu_sepsis.toml --run runs/icu-quality --out reports/icu_sepsis

# reports/icu_sepsis/ope.md: the OPE study on ICU-Sepsis, its zoo the policy-quality-icu run's policies
ope-icu: policy-quality-icu
	$(BIN)/sepsis-rl study ope --config pipelines/configs/ope_study_icu_sepsis.toml --run runs/icu-quality --out reports/icu_sepsis

# reports/minigrid/table8.md: Table 8's three tasks, five seeds, every method (about two hours of 2
# cores; each seed is kept as it finishes, so an interrupted make resumes), then its report
TABLE8_STEPS ?= 500000
table8: setup
	for env in redbluedoors doorkey crossing; do \
	  $(BIN)/sepsis-rl minigrid --method ppo,preference,rrd-unbiased,ircr --env $$env --steps $(TABLE8_STEPS) \
	    --eval-every 50000 --seeds 0,1,2,3,4 --workers 2 --run runs/table8 --quiet || exit 1; \
	done
	$(BIN)/sepsis-rl study minigrid --run runs/table8 --out reports

# reports/maze/figure2.md: Figure 2's medium maze, five seeds, the episodic methods and the
# gamma-return SAC (about 4 hours of 2 cores; resumes like table8; FIGURE2_SEEDS=0,1,2 runs the first
# three of every method, and a later plain `make figure2` adds the others), then its report
FIGURE2_SEEDS ?= 0,1,2,3,4
figure2: setup
	$(BIN)/sepsis-rl maze --method preference,sac,sac-gamma-return,ircr,rrd-biased,rrd-unbiased --maze medium \
	  --steps 100000 --eval-every 5000 --seeds $(FIGURE2_SEEDS) --workers 2 --run runs/figure2 --quiet
	$(BIN)/sepsis-rl study maze --run runs/figure2 --out reports

# reports/baselines/policy_quality.md: the paper's Figure 3 learners on the simulator (about 45 minutes)
baselines: setup
	$(BIN)/sepsis-rl study policy-quality --config pipelines/configs/baselines.toml --run runs/baselines --out reports/baselines

# reports/ope.md: the OPE study on the simulator, its zoo the baselines run's policies
ope: baselines
	$(BIN)/sepsis-rl study ope --config pipelines/configs/ope_study_baselines.toml --run runs/baselines --out reports

# reports/paper/: the paper's grid under our defaults and under the paper preset (each resuming
# where it stopped), then their report side by side, its results copied to reports/paper/data/;
# PAPER_GRID=pipelines/configs/paper_small.toml for minutes (reports/paper_small/)
PAPER_GRID ?= pipelines/configs/paper.toml
PAPER_RUN := runs/$(basename $(notdir $(PAPER_GRID)))
PAPER_OUT := reports/$(basename $(notdir $(PAPER_GRID)))
# PAPER_ONLY='GROUP-s*,...': one sitting's cells (the report's "Still to run"); the report merges
# them into the results committed in $(PAPER_OUT)/data/, which the run folders need not hold
PAPER_ONLY ?=
PAPER_COMMITTED := $(if $(wildcard $(PAPER_OUT)/data/results.parquet),$(PAPER_OUT)/data)
paper: setup
	$(BIN)/sepsis-rl experiment $(PAPER_GRID) --run $(PAPER_RUN) --workers 2 $(if $(PAPER_ONLY),--only '$(PAPER_ONLY)')
	$(BIN)/sepsis-rl experiment $(PAPER_GRID) --preset paper --run $(PAPER_RUN)-paper --workers 2 $(if $(PAPER_ONLY),--only '$(PAPER_ONLY)')
	$(BIN)/sepsis-rl experiment report $(PAPER_COMMITTED) $(PAPER_RUN) $(PAPER_RUN)-paper --out $(PAPER_OUT)

# the paper's grid in small (minutes), then its report in runs/paper_small/report/
paper-small: setup
	$(BIN)/sepsis-rl experiment pipelines/configs/paper_small.toml --run runs/paper_small --workers 2
	$(BIN)/sepsis-rl experiment report runs/paper_small --out runs/paper_small/report

clean:
	rm -rf $(VENV) $(INTEROP) runs .pytest_cache
