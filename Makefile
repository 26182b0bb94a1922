# Two commands get you going on a fresh machine with nothing but Python 3.11:
#   make demo   - distil the Pendulum oracle into a depth-5 oblique tree (the torchrl-trees command)
#   make test   - run the test suite
# make wheel builds dist/torchrl_trees-*.whl: configs, shipped oracles and C sources included.
# Both create .venv from constraints.txt (exact tested pins, CPU torch) when it is absent.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow lint bench wheel clean-venv

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch is named here with its exact pin so that pip takes the CPU build, never a CUDA one.
	$(PY) -m pip install --quiet -c constraints.txt torch==2.13.0 -e ".[dev,sweeps,envpool,mujoco]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/torchrl-trees distill env=pendulum depth=5

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(PY) benchmarks/tree_inference.py
	$(PY) benchmarks/opct_fit.py
	$(PY) benchmarks/evaluation.py
	$(PY) benchmarks/oracles.py

wheel: $(STAMP)
	$(PY) -m pip wheel --no-deps --no-build-isolation -w dist .

lint: $(STAMP)
	$(PY) -m ruff check .

clean-venv:
	rm -rf $(VENV)
