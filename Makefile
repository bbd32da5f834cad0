# `make run`: set up (first time only) and run the main job on the embedded default config.
# `make test`: set up (first time only) and run the test suite.
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.sms-installed
export MUJOCO_GL ?= egl
# One OpenMP/BLAS thread per process unless set: on a shared machine extra threads spin against the other
# load (`python -m bench.threads`); the learner's torch threads are the config's `threads` key (default 1).
export OMP_NUM_THREADS ?= 1

.PHONY: run test setup bench

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(PY) -m sms.train

# The suite runs in TEST_WORKERS processes (pytest-xdist), each test file in one of them (its module fixtures
# built once): 2 on this project's 2-core machines; 0 runs it serially in one process (`make test TEST_WORKERS=0`).
TEST_WORKERS ?= 2

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile tests

bench: $(STAMP)
	$(PY) -m bench
