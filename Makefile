# Two commands do everything: `make run` (the daemon on the simulated rig) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_WORKERS ?= 3
SERIAL_FILES = $(shell grep -rlE --include='*.py' 'mark\.serial\b' tests)

.PHONY: run test lint bench clean comedilib daq-emulator run-daq-emulated udevadm

# The plot, bench and udp extras too: their tests (the PNGs, pyfuzzylite against the compiled
# FIS, the canopen peer on udp_multicast) run rather than skip.
# uv installs the same packages from the same registry as pip, downloading them in parallel
# (a fresh clone at load 21: 10 s, pip 97 s); pip when uv cannot be had. No bytecode at install
# (pip's compiling every module of scipy, playwright and matplotlib was most of its CPU): the
# test runs write it for what they import (PYTHONDONTWRITEBYTECODE emptied, below).
$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet uv && $(BIN)/uv pip install --quiet --python $(BIN)/python \
		-e '.[test,plot,bench,udp]' \
	|| { $(BIN)/pip install --quiet --upgrade pip && $(BIN)/pip install --quiet -e '.[test,plot,bench,udp]'; }
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/stewartd run --config config/sim.yaml

test: $(STAMP) comedilib daq-emulator udevadm
	tools/install-test-deps.sh
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	@# Bytecode for our modules once: every daemon, loop process and CLI the tests start would
	@# compile them again where PYTHONDONTWRITEBYTECODE is set (this machine's environment).
	$(BIN)/python -m compileall -q controller hal
	@# Three workers on CI's two cores: some tests wait on real time (the CAN peer, the emulated
	@# cards, the stream bench), and a third worker fills the cores meanwhile (idle, the same
	@# sitting: 147.7 s on two, 123.7 s on three). Then the tests judged on timing (marked
	@# serial) alone, so that the other workers' load is not in their counts.
	@# Whole modules to each worker, long directories first (tests/conftest.py: LONG_FIRST), not
	@# --dist load's chunks of up to a sixth of the tests left, which no other worker can take
	@# over: a chunk of daemon tests handed out late ran 55.6 s after the others had finished.
	@# The idle tail (first worker done to last), same sitting, load 9-16: load 7.4 and 55.6 s,
	@# worksteal 15.9 s, load with LONG_FIRST 21.3 s, loadscope with LONG_FIRST 3.5 s.
	@# The serial part runs and reports even when the parallel part fails; make fails if either did.
	@# PYTHONDONTWRITEBYTECODE emptied: pytest then caches its assertion rewriting of the test
	@# modules (without, every worker and the serial run rewrite all of them again: ~15 s of CPU
	@# each), and the serial run collects only the files that mark tests serial (~19 s less).
	@# The browser tests' screenshots are kept in build/test-artifacts/ (git ignores build/).
	rc=0; export PYTHONDONTWRITEBYTECODE=; \
	export STEWARTD_TEST_ARTIFACTS=$${STEWARTD_TEST_ARTIFACTS:-$(CURDIR)/build/test-artifacts}; \
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadscope --no-loadscope-reorder \
		-m 'not serial' || rc=$$?; \
	$(BIN)/python -m pytest -m serial $(SERIAL_FILES) || rc=$$?; \
	exit $$rc

# comedilib for the DAQ backend's tests (apt-get as root, when missing; quiet otherwise).
comedilib:
	@sh tools/ensure-comedilib.sh

# A udevadm with `verify` for the udev rule's test (Debian 12's has none): bookworm-backports'
# udev unpacked into build/udevadm, nothing installed.
udevadm:
	@sh tools/ensure-udevadm-verify.sh

# The emulated Advantech card: comedilib's API over a shared-memory file (hal/daq/emulator).
EMU_LIB := build/libcomedi_emu.so
daq-emulator: $(EMU_LIB)
$(EMU_LIB): hal/daq/emulator/comedi_emu.c
	@mkdir -p build
	gcc -O2 -Wall -shared -fPIC -o $@ $< -lm

# The daemon on the real DAQ code path against the emulated cards (Ctrl-C stops both).
run-daq-emulated: $(STAMP) $(EMU_LIB)
	rm -f /dev/shm/stewartd-daq-pci1710 /dev/shm/stewartd-daq-pci1723
	$(BIN)/stewartd emulate daq --config config/daq-emulated.yaml & emu=$$!; \
	trap 'kill $$emu 2>/dev/null' EXIT INT TERM; \
	while [ ! -e /dev/shm/stewartd-daq-pci1723 ]; do sleep 0.1; done; \
	$(BIN)/stewartd run --config config/daq-emulated.yaml

bench: $(STAMP)
	$(BIN)/stewartd bench kinematics

clean:
	rm -rf $(VENV) build *.egg-info
