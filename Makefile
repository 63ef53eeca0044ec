# Two entry points (README): `make demo` runs the main job, `make test` runs the whole test suite.
# Both create the virtual environment at .venv/ first; torch is pinned by constraints.txt (CPU build).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= demo_out

.PHONY: setup demo test bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,sfm]"
	# PySceneDetect (a comparison baseline) requires the non-headless OpenCV, which would break the headless
	# one: install it without its dependencies (click, platformdirs and tqdm come with the dev extra).
	$(BIN)/python -m pip install --quiet --no-deps "scenedetect==0.7.3"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/keyshot demo --out $(OUT)

test: $(STAMP)
	HOME=$(CURDIR)/.venv/home MPLBACKEND=Agg $(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
