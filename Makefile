# isac-sim: `make demo` runs the default scenario end to end, `make test` the test suite.
# Both call `make setup`, which is idempotent: a .venv with the package and its dependencies,
# and a libLLVM >= 16 for Dr.Jit's CPU backend (installs Debian's libllvm19 when root).

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.isac-sim-installed
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: setup demo test test-all bench clean

setup: $(STAMP)
	@$(PY) -m isac_sim.llvm --ensure

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade "pip>=23.2"
	# torch first, pinned: the CPU wheel this machine serves (an unpinned torch pulls a CUDA build)
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/isac-sim run scenes/default.yaml

test: setup
	$(PY) -m pytest -q

# the slow tests too (minutes)
test-all: setup
	$(PY) -m pytest -q -m "slow or not slow"

# every benchmark (tens of minutes on 2 cores); each prints its figures and writes benchmarks/results/*.json
bench: setup
	$(PY) benchmarks/radio_trace.py
	$(PY) benchmarks/estimator_vs_crlb.py
	$(PY) benchmarks/render.py
	$(PY) benchmarks/vo.py
	$(PY) benchmarks/fusion.py
	$(PY) benchmarks/sweep.py

clean:
	rm -rf runs .cache
