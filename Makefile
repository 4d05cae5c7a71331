# Two commands: `make serve` runs the app, `make test` runs the whole test suite.
# Each creates or updates the project's own virtual environment (.venv) first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
APP_STAMP := $(VENV)/.installed-app

.PHONY: serve test lint bench soak studies policy basin-policy flow-policy venv clean

# `make serve` installs what serving needs (the package and its [app] extra); `make test` everything.
$(APP_STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[app]'
	touch $(APP_STAMP)

$(STAMP): $(APP_STAMP)
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[app,test,ray,export,lerobot,tensorboard]'
	# robomimic only for its get_dataset_info.py script (the compatibility test runs it as it is);
	# its own dependencies (torchvision, egl_probe, ...) are not needed for that.
	$(BIN)/python -m pip install -q --no-deps -c constraints.txt robomimic
	touch $(STAMP)

venv: $(STAMP)

# The web app on http://127.0.0.1:8000/ with the shipped 30-demo dataset (PORT=... to change).
PORT ?= 8000
serve: $(APP_STAMP)
	$(BIN)/spiroflow serve --port $(PORT)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# compileall: the command lines and servers the tests start load the project compiled, even where
# PYTHONDONTWRITEBYTECODE is set (each would otherwise compile it again, about a second each).
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/python -m compileall -q -j 0 app data policy experiments sim benchmarks
	$(BIN)/python -m pytest -q --durations=60

bench: $(STAMP)
	$(BIN)/python -m benchmarks.sim
	$(BIN)/python -m benchmarks.data
	$(BIN)/python -m benchmarks.app
	$(BIN)/python -m benchmarks.eval

# A lab's day of use compressed into MINUTES (default 30): memory, real time, latencies, errors.
MINUTES ?= 30
soak: $(STAMP)
	$(BIN)/python -m benchmarks.soak --minutes $(MINUTES)

# Every robustness study at its default n (200 training-region targets) + the report:
#   make studies POLICY=runs/light/best.pt [STUDIES_OUT=runs/studies]
STUDIES_OUT ?= runs/studies
studies: $(STAMP)
	test -n "$(POLICY)" || { echo "make studies needs POLICY=CKPT" >&2; exit 2; }
	for s in size shape timescale friction obstacles distribution; do \
	  $(BIN)/spiroflow study $$s --policy $(POLICY) -o $(STUDIES_OUT)/$$s || exit 2; done
	$(BIN)/spiroflow report $(STUDIES_OUT) -o $(STUDIES_OUT)/report

# The default policy (policy/assets/basin.pt + basin.json): replay with measured basins of the shipped
# improved_demos.h5, then seven rounds of learning its own tries (400 fresh targets x its 16 best,
# then 800 x its 8 nearest), then five rounds that also adopt the grasps its search finds where its
# open-loop choice misses (600 R_val targets, then 400 band targets), evaluated. About 2 h 20 min on 2 cores.
policy: $(STAMP)
	$(BIN)/python -m experiments.ship_basin

basin-policy: policy

# The shipped flow (policy/assets/default.pt + default.json, and data/assets/improved_demos.h5 that
# the default replays) from the shipped grown dataset: train 20 000 steps, export the last weights,
# the rounds of learning from its own verified grasps that policy/recipe.py SHIPPED_IMPROVE names
# (about 10 min each), evaluate (1000 R_val, 200 band, best of 32 over 200 R_val), copy. About 25 min.
flow-policy: $(STAMP)
	$(BIN)/python -m experiments.ship

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
