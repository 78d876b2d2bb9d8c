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
	$(PY) -m ruff check monopp tests scripts

# make demo: train MonoPP on the synthetic world (generated into data/synthetic at first use,
# reused afterwards), evaluate it, train and evaluate the control without the teacher and
# L_homo, and write runs/demo/report.md (with real KITTI frames when ../shared/data has them).
# The demo model is the full MonoPP (configs/synthetic_demo.yaml alone), with L_consist at
# weight 0.1: at weight 1 it moved the student's scale in this budget (README "The demo").
# The control keeps the earlier 1 / 4 / 1 epochs (336 steps) to fit the 20 minutes: it is
# the control of the metric claim (no anchor, no scale), not of the structure, so the two
# runs' AbsRel are not compared at equal steps.
# The demo config stops a run whose depth collapses to the minimum or the maximum
# (train.stop_on_collapse); the control's depth collapsed in this budget (to the minimum before
# the forward start, model.initial_speed; to the maximum with the coarse L_mono), so a collapse
# there warns instead and the control goes on to be scored.
# Each line below is a command to copy; DEMO_START times the whole demo, install included.
DEMO_START := $(shell date +%s)
DEMO_EVAL  := --split synthetic --data-path data/synthetic --scaling both

demo: $(STAMP)
	$(PY) -m monopp.train --config configs/synthetic_demo.yaml --run-dir runs/demo --overwrite
	$(PY) -m monopp.evaluate --checkpoint runs/demo/checkpoints/last.pt $(DEMO_EVAL) --output runs/demo
	$(PY) -m monopp.train --config configs/synthetic_demo.yaml --config configs/ablations/no_teacher.yaml --run-dir runs/demo_control --overwrite schedule.homography.epochs=4 'optim.lr_milestones=[5]' train.stop_on_collapse=false
	$(PY) -m monopp.evaluate --checkpoint runs/demo_control/checkpoints/last.pt $(DEMO_EVAL) --output runs/demo_control
	$(PY) scripts/demo_report.py --run runs/demo --control runs/demo_control --frames 3 --kitti ../shared/data --started-at $(DEMO_START)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
