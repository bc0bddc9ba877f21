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

.PHONY: demo test test-all bench clean kernels sanitize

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

# Serial by default (29 min in a fresh clone of dc89ddb here, 2026-12-25, load 1.7-3.4; 35 min
# on d14b1ef that morning, load 1.4-3.7; 24 min
# on a913d1d earlier that day, load 1.5-3.9). XDIST='-n 2 --dist loadfile' runs the files on two workers
# (9-10 min on an earlier tree: most tests wait on ROS processes, so one worker leaves a core
# idle; 21.5 min at load up to 7 on e1306b6), but each of five such rehearsals hit one or two
# load-sensitive tests: kept opt-in until those are fixed.
XDIST ?=

test: $(STAMP) $(KERNELS)
	$(PY) -m pytest -q $(XDIST)

# Also the long soaks (marked slow).
test-all: $(STAMP) $(KERNELS)
	$(PY) -m pytest -q $(XDIST) -m 'slow or not slow'

# The sanitize tier (docs/kernels.md, "Memory safety"): the kernels built with AddressSanitizer
# and UBSan into build/sanitize/ (the in-place build is left alone), then test/core and a
# fuzz of every entry point (test/sanitize, one process per case) against that build:
# BACKHOE_DOB_KERNELS points the loader at it, libasan is preloaded into the interpreter
# (libstdc++ with it, so ASan can wrap C++ exceptions), leaks are not reported (CPython
# keeps its objects at exit), and any finding aborts (-fno-sanitize-recover).
SAN_FLAGS := -fsanitize=address,undefined,float-cast-overflow -fno-sanitize-recover=all \
	-fno-omit-frame-pointer -g
SAN_LIB := build/sanitize/lib
SAN_STAMP := build/sanitize/.built

$(SAN_STAMP): backhoe_dob/core/model/_kernels.c setup.py Makefile $(STAMP)
	@test -f "$$(gcc -print-file-name=libasan.so)" || { echo "make sanitize: gcc has no \
	libasan (Debian: apt-get install libgcc-$$(gcc -dumpversion | cut -d. -f1)-dev)"; exit 1; }
	CFLAGS="$(SAN_FLAGS)" LDFLAGS="$(SAN_FLAGS)" $(PY) setup.py -q build_ext --force \
		--build-lib $(SAN_LIB) --build-temp build/sanitize/tmp
	touch $@

sanitize: $(SAN_STAMP)
	LD_PRELOAD="$$(gcc -print-file-name=libasan.so) $$(gcc -print-file-name=libstdc++.so)" \
	ASAN_OPTIONS=detect_leaks=0 UBSAN_OPTIONS=print_stacktrace=1 \
	BACKHOE_DOB_KERNELS="$(CURDIR)/$(SAN_LIB)/backhoe_dob/core/model/_kernels$$($(PY) -c \
		'import sysconfig; print(sysconfig.get_config_var("EXT_SUFFIX"))')" \
	$(PY) -m pytest -q -m 'not slow' --durations=3 test/core test/sanitize

bench: $(STAMP) $(KERNELS)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf out build install log .pytest_cache backhoe_dob/core/model/_kernels*.so
