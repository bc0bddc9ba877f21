# Two commands do all set-up from a fresh clone: `make demo` and `make test`.
# Both create .venv and install the pinned requirements on first use (idempotent).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export PYTHONPATH := $(CURDIR)
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND := Agg
DEMO_BAG := bags/demo-$(shell date +%Y%m%d-%H%M%S)
# The compiled kernels, built in place (a second or two) whenever their source changes.
KERNELS := build/.kernels-built

.PHONY: demo test test-all bench clean kernels

$(STAMP): requirements.txt requirements-dev.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	touch $(STAMP)

$(KERNELS): backhoe_dob/core/model/_kernels.c setup.py $(STAMP)
	$(PY) setup.py -q build_ext --inplace
	mkdir -p build && touch $(KERNELS)

kernels: $(KERNELS)

# The dig cycle on the four nodes over DDS (lockstep), recorded under bags/, then Table 3
# and Figs. 6-9 from that bag.
demo: $(STAMP) $(KERNELS)
	$(PY) -m backhoe_dob.cli run --preset tuned --bag $(DEMO_BAG)
	$(PY) -m backhoe_dob.cli analyze $(DEMO_BAG) --plots out/demo --csv out/demo

test: $(STAMP) $(KERNELS)
	$(PY) -m pytest -q

# Also the long soaks (marked slow).
test-all: $(STAMP) $(KERNELS)
	$(PY) -m pytest -q -m 'slow or not slow'

bench: $(STAMP) $(KERNELS)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf out build install log .pytest_cache backhoe_dob/core/model/_kernels*.so
