# Two entry points (README): `make demo` and `make test`. Both set everything up first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

.PHONY: setup demo test test-narrow-simd lint browser
setup: $(STAMP)

# Debian's chromium for the dashboard's browser tests (installed here, never assumed).
browser:
	sh tests/browser/setup.sh

demo: $(STAMP)
	$(VENV)/bin/groundstation demo

lint: $(STAMP)
	$(VENV)/bin/ruff check groundstation tests
	$(VENV)/bin/ruff format --check groundstation tests
	$(VENV)/bin/mypy groundstation

# numpy's x86 dispatch groups above the X86_V2 baseline: switched off, numpy computes as on an
# older CPU (its last bits may differ; the tests must not depend on them).
WIDE_SIMD := X86_V3 X86_V4 AVX512_ICL AVX512_SPR

# Socket-free tests (unit, property, CLI, fast-sim runs) on every core, a test file to a worker
# (module-scoped runs are flown once).
PARALLEL := -n auto --dist loadfile
# The end-to-end flights (real time, real sockets, SCHED_FIFO) two at a time: they wait on the
# wall clock (start-up, arming, trials, landings) far more than they compute (the serial pass
# used a third of two cores). The tests flying several labs at once share one worker, one after
# another (tests/e2e/conftest.py, SEVERAL_LABS), so beside one of them runs at most a one-lab
# test, never a second several-lab one; each worker takes its ports from its own range. A test
# that asserts a latency figure (marked `alone`) runs after them, by itself: beside another
# worker's SCHED_FIFO flights its process can wait tens of ms for a CPU (a p99 of 47 ms through
# the router against 1.3 ms alone, seen once in a parallel run).
E2E_PARALLEL := -n 2 --dist loadgroup
DURATIONS := --durations=15

# The browser tests run in their own pytest process: Playwright's sync API keeps an event loop
# running in the main thread, which asyncio.run() in the other tests must not meet.
# The third pass runs the socket-free tests again with numpy's wide SIMD kernels off.
test: lint browser
	$(VENV)/bin/python -m pytest -q $(PARALLEL) $(DURATIONS) --ignore=tests/browser --ignore=tests/e2e
	$(VENV)/bin/python -m pytest -q $(E2E_PARALLEL) $(DURATIONS) -m "not alone" tests/e2e
	$(VENV)/bin/python -m pytest -q $(DURATIONS) -m alone tests/e2e
	NPY_DISABLE_CPU_FEATURES="$(WIDE_SIMD)" $(VENV)/bin/python -m pytest -q -p no:cacheprovider \
		$(PARALLEL) --ignore=tests/browser --ignore=tests/e2e
	$(VENV)/bin/python -m pytest -q $(DURATIONS) tests/browser

# Only the narrow-SIMD pass (socket-free tests with wide SIMD off).
test-narrow-simd: $(STAMP)
	NPY_DISABLE_CPU_FEATURES="$(WIDE_SIMD)" $(VENV)/bin/python -m pytest -q -p no:cacheprovider \
		$(PARALLEL) --ignore=tests/browser --ignore=tests/e2e
