# monopp: every target creates .venv on first use and installs the package into it,
# so a fresh clone needs nothing but Python 3.10+.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.monopp-installed

.PHONY: help install test test-slow lint demo clean

help:
	@echo "make demo       train metric depth on the synthetic world (creates .venv)"
	@echo "make test       run the test suite on CPU (creates .venv)"
	@echo "make test-slow  also run the tests marked slow"
	@echo "make lint       ruff check"

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -e ".[dev]"
	$(PY) -c "import torch, torchvision; torchvision.models.resnet18(weights=None); print('torch', torch.__version__, 'torchvision', torchvision.__version__)"
	@touch $@

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest

test-slow: $(STAMP)
	$(PY) -m pytest -m ""

lint: $(STAMP)
	$(PY) -m ruff check monopp tests

demo: $(STAMP)
	@echo "make demo: the synthetic-world training demo is not built yet (see the roadmap in README.md)." >&2
	@exit 1

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
