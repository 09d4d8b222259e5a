PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: demo test lint experiments bench figures results results-experiments results-bench \
	results-faults results-campaign results-campaign-default results-campaign-heldout \
	results-campaign-still results-sweep results-levers results-availability clean

# The venv is (re)built whenever the dependency pins change.
$(VENV)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[test,telemetry,ur,vive]'
	touch $@

# A live cell for ~30 s: one UR10 doing pick-and-place in MuJoCo, a synthetic human reaching
# into its path, recorded to out/demo.rrd.
demo: $(VENV)/.installed
	$(BIN)/cobotgear up --task pickplace --duration 30 --rerun save out/demo.rrd --out out

# The paper's four experiments, lock-step, under each law, the forearm case under both and the
# grip under each: figures and metrics.json in out/experiments/{whole_arm,paper,grip/*} and
# out/experiments.
experiments: $(VENV)/.installed
	$(BIN)/cobotgear experiment all --method whole_arm --out out/experiments/whole_arm
	$(BIN)/cobotgear experiment all --method paper --out out/experiments/paper
	$(BIN)/cobotgear experiment forearm --out out/experiments
	$(BIN)/cobotgear experiment grip --method whole_arm --out out/experiments/grip/whole_arm
	$(BIN)/cobotgear experiment grip --method paper --out out/experiments/grip/paper

test: $(VENV)/.installed
	$(BIN)/python -m pytest

# Format, lint and type checks (configured in pyproject.toml); CI runs this before the tests.
lint: $(VENV)/.installed
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(VENV)/.installed
	$(BIN)/cobotgear bench core
	$(BIN)/cobotgear bench pipeline

# Every table and plot in the docs, rendered from results/ (nothing is measured).
figures: $(VENV)/.installed
	$(BIN)/python -m cobotgear.figures

# The figures from scratch: rerun every command that measures, keep its JSON in results/ (each
# carries its commit, machine, date and command), then render the docs from them. The faults
# take ~6 min and the pipeline ~3 min of a live cell each (run on an otherwise idle machine),
# the four campaigns ~45 min and the sweep ~15 min.
results: results-experiments results-bench results-levers results-availability results-faults \
	results-campaign results-campaign-default results-campaign-heldout results-campaign-still \
	results-sweep
	$(MAKE) figures

results-experiments: experiments
	mkdir -p results/experiments
	cp out/experiments/whole_arm/metrics.json results/experiments/whole_arm.json
	cp out/experiments/paper/metrics.json results/experiments/paper.json
	cp out/experiments/metrics.json results/forearm.json
	cp out/experiments/grip/whole_arm/metrics.json results/experiments/grip-whole_arm.json
	cp out/experiments/grip/paper/metrics.json results/experiments/grip-paper.json

results-bench: $(VENV)/.installed
	mkdir -p out results
	$(BIN)/cobotgear bench core --json > out/bench-core.json
	$(BIN)/cobotgear bench geometry --json > out/bench-geometry.json
	$(BIN)/cobotgear bench stopping --json > out/bench-stopping.json
	$(BIN)/cobotgear bench pipeline --json > out/bench-pipeline.json
	$(BIN)/cobotgear bench reach --json > out/bench-reach.json
	cp out/bench-core.json out/bench-geometry.json out/bench-stopping.json \
	  out/bench-pipeline.json out/bench-reach.json results/

# A case that fails is a result (exit 1), not an error.
results-faults: $(VENV)/.installed
	$(BIN)/cobotgear faults --out out/faults || [ $$? -eq 1 ]
	mkdir -p results
	cp out/faults/faults.json results/faults.json

# 100 randomised scenarios of every method (docs/campaign.md), ~10 min on two cores; lock-step,
# so the figures do not depend on the machine (only the wall time does).
results-campaign: $(VENV)/.installed
	$(BIN)/cobotgear campaign --n 100 --method all --seed 2026 --out out/campaign --no-progress
	mkdir -p results/campaign
	cp out/campaign/summary.json out/campaign/summary.md results/campaign/

# The default method alone, 1000 scenarios on a seed of its own (~12 min on two cores)
results-campaign-default: $(VENV)/.installed
	$(BIN)/cobotgear campaign --n 1000 --seed 2027 --out out/campaign-default --no-progress
	mkdir -p results/campaign-default
	cp out/campaign-default/summary.json out/campaign-default/summary.md results/campaign-default/

# The default method on a seed no change was made on (the free-drive entry's change was made on
# seed 2027's contacts), ~12 min
results-campaign-heldout: $(VENV)/.installed
	$(BIN)/cobotgear campaign --n 1000 --seed 2028 --out out/campaign-heldout --no-progress
	mkdir -p results/campaign-heldout
	cp out/campaign-heldout/summary.json out/campaign-heldout/summary.md results/campaign-heldout/

# The whole-arm law that takes the hands as still (the default until whole_arm_v) over the
# default's 1000 scenarios (~13 min)
results-campaign-still: $(VENV)/.installed
	$(BIN)/cobotgear campaign --n 1000 --seed 2027 --method whole_arm --out out/campaign-still \
		--no-progress
	mkdir -p results/campaign-still
	cp out/campaign-still/summary.json out/campaign-still/summary.md results/campaign-still/

# Each performance lever in the pipeline's 1x1 case, with it and without (~10 min)
results-levers: $(VENV)/.installed
	mkdir -p out results
	$(BIN)/cobotgear bench levers --json > out/bench-levers.json
	cp out/bench-levers.json results/

# The demo 10 times beside one busy process: its protective stops by cause, with ordinary
# scheduling and with the cell's services real-time (SCHED_FIFO 20) (~15 min)
results-availability: $(VENV)/.installed
	mkdir -p out results
	$(BIN)/cobotgear bench availability --runs 10 --load 1 --json > out/bench-availability.json
	$(BIN)/cobotgear bench availability --runs 10 --load 1 --realtime 20 --json \
		> out/bench-availability-realtime.json
	cp out/bench-availability.json out/bench-availability-realtime.json results/

# The paper's claims over its parameters (the paper's law, its experiments at each setting).
results-sweep: $(VENV)/.installed
	$(BIN)/cobotgear campaign --sweep --out out/sweep --no-progress
	mkdir -p results/campaign
	cp out/sweep/sweep.json results/campaign/sweep.json

clean:
	rm -rf $(VENV) out
