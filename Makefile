# OmBURo firmware-in-the-loop: the front door.
#   make demo    the main job (see README)
#   make test    everything CI runs
#   make setup   .venv with the omburo command, Debian toolchains when root
# Further targets: firmware, flash, fuzz, bench, lint, clean (see `make help`).

SHELL := /bin/bash
.DEFAULT_GOAL := help
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
OMBURO := $(VENV)/bin/omburo
STAMP := $(VENV)/.installed
# What the editable install compiles (cffi extensions): a change here rebuilds them.
COMPILED := $(shell find firmware sim_hw host -name '*.c' -o -name '*.h' -o -name '*_build.py' -o -name build.py -o -name extensions.py 2>/dev/null)
# Debian packages: the AVR toolchain and simavr (firmware, simavr runs, the harness that
# pip builds), the Mega's bootloader (flashing tested end to end), clang (libFuzzer).
DEBIAN_PACKAGES := gcc-avr avr-libc binutils-avr avrdude simavr libsimavr-dev libelf-dev gdb-avr \
                   arduino-core-avr clang libclang-rt-14-dev llvm
OUT := out

.PHONY: help setup debian test test-modes test-sanitized demo bench lint clean generate check-generated
help:
	@echo "make demo    run the main job and write its plots to $(OUT)/"
	@echo "make test    lint, unit/property/integration tests, the other actuation mode, sanitized C, short fuzz"
	@echo "make setup   create .venv (omburo command in .venv/bin) and install toolchains"
	@echo "make bench   measure speed and memory figures into docs/benchmarks.md"
	@echo "make firmware  build the ATmega2560 image (build/avr/omburo.elf, .hex); prints flash and RAM"
	@echo "make flash PORT=/dev/ttyACM0 [FLASH_HEX=file.hex]  upload to an Arduino Mega 2560 (avrdude)"
	@echo "make fuzz    coverage-guided fuzzers on the protocol parsers [FUZZ_SECONDS=60]"
	@echo "make lint    ruff"
	@echo "make generate  every generated file from its one source (check-generated: compare only)"
	@echo "make test-long  the suite with 20x the property tests' examples (not in make test)"
	@echo "make mutation   mutants of the result-deciding code and C; prints survivors"
	@echo "make clean   remove build output (keeps .venv)"

setup: $(STAMP) debian

$(VPY):
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip

$(STAMP): $(VPY) pyproject.toml setup.py $(COMPILED) | debian
	$(VPY) -m pip install -q -e '.[test]'
	@touch $@

debian:
	@mk/debian-packages.sh $(DEBIAN_PACKAGES)

lint: $(STAMP)
	$(VENV)/bin/ruff check host protocol sim_hw tests
	$(VENV)/bin/ruff format --check host protocol sim_hw tests

# Every generated file from its one source (host/generate.py lists them); make test fails on a
# stale one (tests/test_generated.py). After generated C, `make setup` rebuilds the extensions.
generate: $(STAMP)
	$(VPY) -m omburo.host.generate

check-generated: $(STAMP)
	$(VPY) -m omburo.host.generate --check

# Tests paced to the wall clock and judged by it (marker realtime: the virtual board, a real-time
# run) run alone after the others: beside a second pytest worker on a 2-core machine the
# board's simulation fell behind the clock and the servos timed out.
test: setup lint
	$(VPY) -m pytest -n 2 -q -m "not realtime"
	$(VPY) -m pytest -q -m realtime -p no:cacheprovider
	$(MAKE) --no-print-directory test-modes
	$(MAKE) --no-print-directory test-sanitized
	$(MAKE) --no-print-directory fuzz-short

# The law of the actuation mode host/gains.toml does not choose (motor.mode) has tests of its
# own (marked torque_law or wheel_law; skipped on the other build): they run here on a build of
# that mode, its gains header generated from the same file into build/modes/ and the firmware's
# C compiled with it (OMBURO_ACTUATION, host/design/variant.py).
test-modes: $(STAMP)
	@other=$$($(VPY) -m omburo.host.design.variant) && \
	echo "test-modes: the $$other law's tests on the $$other build" && \
	OMBURO_ACTUATION=$$other $(VPY) -m pytest -n 2 -q -m "$${other}_law and not realtime" -p no:cacheprovider; \
	rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 5 ] # 5: that mode's law has no tests of its own

# The C again, built with ASan and UBSan (sim_hw/ffi/extensions.py SANITIZE: the first report
# ends the run) into $(ASAN_DIR), from the same source lists as the package build: the
# firmware's (host/firmware/build.py), the simulator's _plant (plant, drive train, IMU errors,
# omniwheel and slip, the MX-64 bus; sim_hw/ffi/plant_build.py) and the simavr harness
# (sim_hw/ffi/simavr_build.py; Debian's libsimavr itself is not instrumented). With
# OMBURO_FFI_DIR naming that folder every import of those extensions takes these builds or
# fails, and the tests marked ffi (the firmware's C) or sim_c (the simulator's C, by file in
# tests/conftest.py) run again on them, subprocesses included (tests/README.md), except those
# judged by the wall clock, which the sanitizers' slowdown would fail.
ASAN_DIR := build/asan
SANITIZED_TESTS := (ffi or sim_c) and not realtime
test-sanitized: $(STAMP)
	$(VPY) host/firmware/build.py --sanitize --outdir $(ASAN_DIR)
	$(VPY) sim_hw/ffi/plant_build.py --sanitize --outdir $(ASAN_DIR) >/dev/null
	$(VPY) sim_hw/ffi/simavr_build.py --sanitize --outdir $(ASAN_DIR) >/dev/null
	OMBURO_FFI_DIR=$(CURDIR)/$(ASAN_DIR) \
	LD_PRELOAD="$$(gcc -print-file-name=libasan.so) $$(gcc -print-file-name=libubsan.so)" \
	ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
	$(VPY) -m pytest -n 2 -q -m "$(SANITIZED_TESTS)" -p no:cacheprovider

# The demo reports the paper's criteria; one that does not hold is news (exit 1, said in its
# output), not a failure of the demo: only an error (exit 2 and up) fails `make demo`.
demo: setup
	@$(OMBURO) demo --out $(OUT); rc=$$?; [ $$rc -le 1 ] || exit $$rc

# Speed and memory figures, written to docs/benchmarks.md with the machine and the command.
bench: setup
	$(VPY) tests/bench/run_all.py

clean:
	rm -rf build $(OUT) .pytest_cache .hypothesis
	find . -path ./.venv -prune -o \( -name '*.so' -o -name '__pycache__' \) -print0 | xargs -0 rm -rf

-include mk/*.mk

# The fuzzers need clang (Debian), the fuzz corpus the venv.
fuzz-build: debian
