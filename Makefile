# Two commands on a fresh machine:
#   make        set up (.venv) and run the main job: the shielded-vs-unshielded benchmark
#   make test   set up (.venv) and run the tests
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test check lint perf bench reproduce clean

run: $(STAMP)
	$(BIN)/dopcbf benchmark

test: check
	$(BIN)/python -m pytest -q

# what CI runs before the tests (.ci/run -> make test): lint, format and type check
check: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy dopcbf_gym

lint: check

perf: $(STAMP)
	$(BIN)/dopcbf perf

bench: perf  # deprecated name of perf (one release)
	@echo "make bench: deprecated, use make perf" >&2

reproduce: $(STAMP)
	$(BIN)/dopcbf reproduce

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip setuptools wheel
	# a CPU build of torch first: a bare 'torch' requirement may pull a multi-GB CUDA build
	$(BIN)/python -m pip install --quiet "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -e ".[dev,ray]"
	touch $(STAMP)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info
