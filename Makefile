# The README's two commands: `make demo` and `make test`. Both create the environment if it is missing.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.ifmatch-installed
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkEGLRenderWindow
export PIP_DISABLE_PIP_VERSION_CHECK = 1

.PHONY: env demo test test-lib test-notebooks full-notebook bench clean

env: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e . 2>/dev/null || $(PY) -m pip install -q --no-deps -e .
	@touch $(STAMP)

demo: env
	$(PY) -m ifmatch demo --out out/demo

test: test-lib test-notebooks

test-lib: env
	IFMATCH_MODE=quick $(PY) -m pytest tests/ -q -p no:cacheprovider

test-notebooks: env
	@if ls notebooks/*.ipynb >/dev/null 2>&1; then \
	  IFMATCH_MODE=quick $(PY) -m pytest --nbval-lax --nbval-current-env --nbval-cell-timeout=1800 -q -p no:cacheprovider notebooks/; \
	else echo "no notebooks yet"; fi

# Execute one notebook in full mode into docs/notebooks/NB_full.ipynb, e.g. `make full-notebook NB=06_robustness`
# (minutes to hours: see the notebook's Runtime section; it reuses the project's folders when they exist).
full-notebook: env
	@test -n "$(NB)" -a -f notebooks/$(NB).ipynb || { echo "usage: make full-notebook NB=06_robustness"; exit 2; }
	cd notebooks && IFMATCH_MODE=full ../$(PY) -m jupyter nbconvert --to notebook --execute $(NB).ipynb \
	  --ExecutePreprocessor.timeout=-1 --output-dir ../docs/notebooks --output $(NB)_full.ipynb

bench: env
	$(PY) -m ifmatch.bench preprocess
	$(PY) -m ifmatch.bench train --preset cpu
	$(PY) -m ifmatch.bench infer --preset cpu

clean:
	rm -rf out .pytest_cache
