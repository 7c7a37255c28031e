# Every target sets up .venv first. Where .venv has no torch, torch==2.13.0 is installed before the package: on this
# project's machines pip's wheel folder holds its CPU build, so no CUDA build is pulled. Elsewhere on a CPU machine
# name the CPU index: make TORCH_INDEX="--index-url https://download.pytorch.org/whl/cpu" test. On a GPU machine
# install your CUDA torch into .venv first and it is kept.
TORCH_INDEX ?=
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
DEMO := results/demo/dsact_pendulum

.PHONY: setup demo test test-slow bench bench-ray clean

setup: $(VENV)/.installed

$(VENV)/.installed: setup.py
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -c "import torch" 2>/dev/null || $(PIP) install -q torch==2.13.0 $(TORCH_INDEX)
	$(PIP) install -q -e ".[test,ray]"
	touch $@

# The headline run on a short budget (a few minutes on a CPU): train, then run the policy and plot it.
demo: setup
	rm -rf $(DEMO)  # a run refuses a folder that holds an earlier run; the demo's output is made afresh
	$(PY) example_train/dsact/dsact_mlp_pendulum_offserial.py --save_folder $(DEMO)
	$(PY) example_run/run_policy.py $(DEMO) --episodes 3

# Two workers (pytest-xdist): every test runs on one torch thread (tests/conftest.py), so the two cores halve the time
TEST_WORKERS ?= 2

test: setup
	$(PY) -m pytest -q -m "not slow" -n $(TEST_WORKERS) --durations=15 tests

test-slow: setup
	$(PY) -m pytest -q -m slow tests

bench: setup
	$(PY) benchmarks/bench_update.py

# off_async (one and two learners) against off_serial, DSAC-D on Hopper (several minutes on 2 cores; add sync2:1 to --configs for off_sync)
bench-ray: setup
	$(PY) benchmarks/bench_ray_trainers.py --max-load 1.5

clean:
	rm -rf results/demo .pytest_cache
