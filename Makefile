# Two commands for a fresh machine:  `make demo`  and  `make test`.
# Each creates .venv when it is missing and installs the project with the CPU torch wheel.
# Override the torch requirement with e.g. `make test TORCH_SPEC="torch==2.13.0+cu126"`.
# From plain PyPI on Linux, torch==2.13.0 is the CUDA build (several GB): for the CPU wheel there, give
# PyTorch's CPU index, `make test TORCH_INDEX=https://download.pytorch.org/whl/cpu`.
PYTHON ?= python3
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
TORCH_INDEX ?=
PY := $(VENV)/bin/python
STAMP := $(VENV)/.kosnet-installed
DEMO_OUT ?= demo_out

.PHONY: demo test venv lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)" $(if $(TORCH_INDEX),--index-url "$(TORCH_INDEX)")
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/kosnet demo --out $(DEMO_OUT)

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --durations=15

lint: $(STAMP)
	$(VENV)/bin/ruff check kosnet fusion tests examples benchmarks

bench: $(STAMP)
	$(PY) -m benchmarks --quick

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info
