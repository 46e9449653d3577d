# graspalign: `make demo` and `make test` work on a fresh clone with only python3 present.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out
# Test parallelism: pytest-xdist workers (2 cores here).
WORKERS ?= 2

.PHONY: demo test lint bench clean venv

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.demo-installed: pyproject.toml setup.py $(wildcard src/graspalign/_c/*.[ch]) | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[sim]"
	@touch $@

$(VENV)/.test-installed: pyproject.toml setup.py $(wildcard src/graspalign/_c/*.[ch]) | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[sim,test]"
	@touch $@ $(VENV)/.demo-installed

venv: $(VENV)/.demo-installed

demo: $(VENV)/.demo-installed
	$(BIN)/graspalign demo --out $(OUT)

# The numpy reference paths (GRASPALIGN_NO_C=1) on their own: the golden runs and the tests of the modules
# with compiled kernels (the whole suite runs with the kernels; tests/test_kernel_registry.py compares both).
NUMPY_TESTS := tests/test_golden.py tests/test_detect.py tests/test_target.py tests/test_contour.py \
	tests/test_planes.py tests/test_realign.py tests/test_pipeline_realign.py tests/test_fast_paths.py \
	tests/test_kernel_registry.py tests/test_ccollision.py

test: $(VENV)/.test-installed
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest -n $(WORKERS) -q
	GRASPALIGN_NO_C=1 $(BIN)/python -m pytest -n $(WORKERS) -q -p no:cacheprovider $(NUMPY_TESTS)

lint: $(VENV)/.test-installed
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/mypy src

bench: $(VENV)/.test-installed
	$(BIN)/python benchmarks/bench_detect.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache
