# Two commands: `make serve` runs the app, `make test` runs the whole test suite.
# Each creates or updates the project's own virtual environment (.venv) first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: serve test lint bench venv clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	# robomimic only for its get_dataset_info.py script (the compatibility test runs it as it is);
	# its own dependencies (torchvision, egl_probe, ...) are not needed for that.
	$(BIN)/python -m pip install -q --no-deps -c constraints.txt robomimic
	touch $(STAMP)

venv: $(STAMP)

# Until the web app lands (issue 5), `serve` runs the scripted grasp and saves its picture.
serve: $(STAMP)
	$(BIN)/spiroflow grasp
	$(BIN)/spiroflow render --target -0.144 0.317 -o runs/grasp.png
	@echo "picture: runs/grasp.png"

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m benchmarks.sim
	$(BIN)/python -m benchmarks.data

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
