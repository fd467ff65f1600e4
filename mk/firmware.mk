# The ATmega2560 firmware (docs/avr.md).
#   make firmware [FLOAT_LAW=1]         build/avr/omburo.elf and .hex, flash and RAM use
#   make firmware ROBOT=FILE.toml       the same for another wiring: build/avr-FILE/omburo.elf
#   make firmware DXL_TIMEOUT_US=N      servos behind USB adapters: build/avr-dxlN/omburo.elf
#   make flash PORT=/dev/ttyACM0        upload like the Arduino IDE (avrdude, wiring, 115200)
#   make firmware-selftest              the board layer's self-test programs (no application)
#   make firmware-markers               build/avr/omburo-markers.elf: GPIOR0 markers around app_poll
# Sources: firmware/core, protocol, app and board/avr (never board/host). FLOAT_LAW=1 passes
# -DOMB_FLOAT_LAW through to every file (the float build of the law is firmware/core's).

AVR_BUILD := build/avr
AVR_MCU := atmega2560
AVR_FLASH_BYTES := 262144
AVR_RAM_BYTES := 8192
AVR_CC := avr-gcc
AVR_TOOLS := avr-gcc avr-objcopy avr-size
AVR_DEBIAN := gcc-avr avr-libc binutils-avr
# The stricter warnings every build of the firmware's C takes (issue 12, as nanopb builds its
# core): here, the cffi builds (host/firmware/build.py WARNINGS) and the fuzzers (mk/fuzz.mk).
STRICT_CFLAGS := -Wconversion -Wcast-qual -Wundef -Wshadow -pedantic
AVR_CFLAGS := -mmcu=$(AVR_MCU) -DF_CPU=16000000UL -std=c99 -Wall -Wextra -Werror $(STRICT_CFLAGS) -Os -g \
              -ffunction-sections -fdata-sections -Ifirmware
ifeq ($(FLOAT_LAW),1)
AVR_CFLAGS += -DOMB_FLOAT_LAW
endif
# Another wiring: ROBOT=FILE.toml (a robot file, docs/robot-file.md) builds into its own
# folder with the wiring header generated from FILE (sim_hw/robot_file.py checks it first).
ifdef ROBOT
AVR_BUILD := build/avr-$(basename $(notdir $(ROBOT)))
AVR_CFLAGS += -DOMB_ROBOT_WIRING -I$(AVR_BUILD)/robot
AVR_ROBOT_HEADER := $(AVR_BUILD)/robot/robot_wiring.h
endif
# A bench with the servos behind a USB adapter: DXL_TIMEOUT_US=N (microseconds, below the
# 8000 us period) gives the servos N us to answer (firmware/options.h APP_DXL_TIMEOUT_US; the
# budget per adapter is in docs/hil.md); it builds into a folder of its own.
ifdef DXL_TIMEOUT_US
ifeq ($(shell echo '$(DXL_TIMEOUT_US)' | grep -Ex '[1-9][0-9]{0,4}'),)
$(error DXL_TIMEOUT_US=$(DXL_TIMEOUT_US): a whole number of microseconds, e.g. 6000)
endif
AVR_BUILD := $(AVR_BUILD)-dxl$(DXL_TIMEOUT_US)
AVR_CFLAGS += -DAPP_DXL_TIMEOUT_US=$(DXL_TIMEOUT_US)UL
endif
# controller.c's own flags on top (the control step's register allocation: with -mstrict-X
# the X pair is not used for address arithmetic; docs/avr.md "Where the control step's cycles
# go", measured with tests/bench/bench_avr_step.py, which builds controller.c with them too;
# the two --param, gcse's cost distance and jump threading's copies, are worth -36 / -15 / -34
# cycles on the bounded step with its attributes retuned, controller.c OMB_OPT_BOUNDED).
AVR_CORE_CFLAGS := -mstrict-X --param=gcse-cost-distance-ratio=40 --param=max-jump-thread-duplication-stmts=1
AVR_CORE_SOURCE := firmware/core/controller.c
# The other sources' switches stay code: avr-gcc's switch conversion makes lookup tables
# (CSWTCH.*) that live in .data, i.e. in RAM (52 B of the app's and the command parser's),
# and static RAM plus the stack's high-water must stay under 2 KB (tests/bench/
# bench_avr_experiment.py: 2,065 B with them, over). controller.c has no such switch.
AVR_APP_CFLAGS := -fno-tree-switch-conversion
avr_file_cflags = $(AVR_CFLAGS) $(if $(filter $(AVR_CORE_SOURCE),$(1)),$(AVR_CORE_CFLAGS),$(AVR_APP_CFLAGS))
AVR_LDFLAGS := -mmcu=$(AVR_MCU) -Wl,--gc-sections
# avrdude as the Arduino IDE runs it for the Mega 2560 (boards.txt: upload.protocol=wiring,
# upload.speed=115200; platform.txt: -D, -Uflash:w:FILE:i); 7.1 spins forever on a port
# that does not exist, so it always runs under timeout.
AVRDUDE := avrdude
AVRDUDE_FLAGS := -c wiring -p m2560 -b 115200 -D
FLASH_TIMEOUT ?= 90
FLASH_HEX ?= $(AVR_BUILD)/omburo.hex

AVR_LIB_SOURCES := $(wildcard firmware/core/*.c firmware/protocol/*.c) firmware/board/avr/hal_avr.c
AVR_APP_SOURCES := $(wildcard firmware/app/*.c)
AVR_SELFTESTS := echo baud tick hang idle
AVR_BOARD_HEADERS := firmware/board/hal.h $(wildcard firmware/board/avr/*.h)

.PHONY: firmware firmware-selftest firmware-markers firmware-flags firmware-core-flags flash avr-toolchain FORCE
FORCE:

# The compiler flags of the firmware build (for tests and for IDE setups).
firmware-flags:
	@echo '$(AVR_CFLAGS)'
# controller.c's flags on top of those (tests/bench/bench_avr_step.py, tests/firmware/avr_vectors.py).
firmware-core-flags:
	@echo '$(AVR_CORE_CFLAGS)'

avr-toolchain:
	@for t in $(AVR_TOOLS); do command -v $$t >/dev/null || { \
	  mk/debian-packages.sh $(AVR_DEBIAN) || exit 1; break; }; done

# The flags go into a file that changes only when they do, so FLOAT_LAW=1 rebuilds everything.
$(AVR_BUILD)/cflags: FORCE
	@mkdir -p $(@D)
	@echo '$(AVR_CFLAGS) $(AVR_CORE_CFLAGS) $(AVR_APP_CFLAGS)' | cmp -s - $@ || echo '$(AVR_CFLAGS) $(AVR_CORE_CFLAGS) $(AVR_APP_CFLAGS)' > $@

ifdef ROBOT
$(AVR_ROBOT_HEADER): $(ROBOT) sim_hw/robot_file.py | $(STAMP)
	@mkdir -p $(@D)
	$(VPY) -m omburo.sim_hw.robot_file $(ROBOT) --header $@
endif

# One object per source, with its header dependencies (-MMD).
$(AVR_BUILD)/obj/%.o: %.c $(AVR_BUILD)/cflags $(AVR_ROBOT_HEADER) | avr-toolchain
	@mkdir -p $(@D)
	$(AVR_CC) $(call avr_file_cflags,$<) -MMD -MP -c $< -o $@
$(AVR_BUILD)/obj-markers/%.o: %.c $(AVR_BUILD)/cflags $(AVR_ROBOT_HEADER) | avr-toolchain
	@mkdir -p $(@D)
	$(AVR_CC) $(call avr_file_cflags,$<) -DOMB_AVR_MARKERS -MMD -MP -c $< -o $@
-include $(shell find $(AVR_BUILD) -name '*.d' 2>/dev/null)

avr_objs = $(patsubst %.c,$(AVR_BUILD)/$(2)/%.o,$(1))
AVR_FW_OBJS := $(call avr_objs,$(AVR_LIB_SOURCES) $(AVR_APP_SOURCES) firmware/board/avr/main.c,obj)
AVR_MK_OBJS := $(call avr_objs,$(AVR_LIB_SOURCES) $(AVR_APP_SOURCES) firmware/board/avr/main.c,obj-markers)

$(AVR_BUILD)/omburo.elf: $(AVR_FW_OBJS)
	$(AVR_CC) $(AVR_LDFLAGS) $^ -o $@
$(AVR_BUILD)/omburo-markers.elf: $(AVR_MK_OBJS)
	$(AVR_CC) $(AVR_LDFLAGS) $^ -o $@
$(AVR_BUILD)/selftest_%.elf: $(AVR_BUILD)/obj/firmware/board/avr/selftest_%.o \
                             $(call avr_objs,firmware/board/avr/hal_avr.c,obj)
	$(AVR_CC) $(AVR_LDFLAGS) $^ -o $@
# the self-test objects are intermediate files to make; keep them
.SECONDARY: $(foreach t,$(AVR_SELFTESTS),$(AVR_BUILD)/obj/firmware/board/avr/selftest_$(t).o)
$(AVR_BUILD)/%.hex: $(AVR_BUILD)/%.elf
	avr-objcopy -O ihex -R .eeprom -R .fuse -R .lock -R .signature $< $@

# Flash = .text + .data (the initialisers); RAM = .data + .bss + .noinit (the stack gets
# the rest). avr-size -A lists the sections in bytes. Fails if the ELF does not fit.
AVR_SIZE_AWK := $$1==".text"||$$1==".data" {flash+=$$2} \
  $$1==".data"||$$1==".bss"||$$1==".noinit" {ram+=$$2} \
  END {printf "%s: flash %d of %d bytes (%.1f %%), RAM %d of %d bytes (%.1f %%; the stack has the rest)\n", \
       elf, flash, f, 100*flash/f, ram, r, 100*ram/r; if (flash > f || ram >= r) {print "does not fit"; exit 1}}
avr_report = for e in $(1); do avr-size -A $$e | \
  awk -v f=$(AVR_FLASH_BYTES) -v r=$(AVR_RAM_BYTES) -v elf=$$e '$(AVR_SIZE_AWK)' || exit 1; done

firmware: avr-toolchain
	@if [ -z "$(AVR_APP_SOURCES)" ]; then \
	  echo "make firmware: firmware/app/ has no .c files yet (the application); the board" >&2; \
	  echo "layer alone builds with 'make firmware-selftest'" >&2; exit 1; fi
	@$(MAKE) --no-print-directory $(AVR_BUILD)/omburo.elf $(AVR_BUILD)/omburo.hex
	@$(call avr_report,$(AVR_BUILD)/omburo.elf)

firmware-markers: avr-toolchain
	@$(MAKE) --no-print-directory $(AVR_BUILD)/omburo-markers.elf
	@$(call avr_report,$(AVR_BUILD)/omburo-markers.elf)

firmware-selftest: avr-toolchain
	@$(MAKE) --no-print-directory $(foreach t,$(AVR_SELFTESTS),$(AVR_BUILD)/selftest_$(t).elf $(AVR_BUILD)/selftest_$(t).hex)
	@$(call avr_report,$(foreach t,$(AVR_SELFTESTS),$(AVR_BUILD)/selftest_$(t).elf))

# make flash PORT=/dev/ttyACM0 [FLASH_HEX=file.hex]: FLASH_HEX defaults to the firmware
# (built first); another HEX is uploaded as it is.
flash:
	@if [ -z "$(PORT)" ]; then \
	  echo "make flash: say which serial port the Mega is on, e.g. make flash PORT=/dev/ttyACM0" >&2; \
	  echo "(Linux: ls /dev/ttyACM* /dev/ttyUSB*)" >&2; exit 2; fi
	@if [ ! -e "$(PORT)" ]; then \
	  echo "make flash: PORT=$(PORT) does not exist (is the Mega plugged in? ls /dev/ttyACM* /dev/ttyUSB*)" >&2; \
	  exit 2; fi
	@if [ ! -c "$(PORT)" ]; then \
	  echo "make flash: PORT=$(PORT) is not a serial port (not a character device; the Mega is e.g. /dev/ttyACM0)" >&2; \
	  exit 2; fi
	@# a character device of another class (/dev/null: mem) is no port either; the kernel
	@# lists each device's class under /sys/dev/char/MAJOR:MINOR (a pseudo-terminal has no
	@# entry there and passes, as a tty)
	@dev=$$(stat -L -c '%t:%T' "$(PORT)"); \
	sub=/sys/dev/char/$$((0x$${dev%:*})):$$((0x$${dev#*:}))/subsystem; \
	if [ -e "$$sub" ] && [ "$$(basename "$$(readlink -f "$$sub")")" != tty ]; then \
	  echo "make flash: PORT=$(PORT) is not a serial port (a $$(basename "$$(readlink -f "$$sub")") device; the Mega is e.g. /dev/ttyACM0)" >&2; \
	  exit 2; fi
	@command -v $(AVRDUDE) >/dev/null || mk/debian-packages.sh avrdude
	@if [ "$(FLASH_HEX)" = "$(AVR_BUILD)/omburo.hex" ]; then $(MAKE) --no-print-directory firmware; fi
	@test -f "$(FLASH_HEX)" || { echo "make flash: $(FLASH_HEX) does not exist" >&2; exit 2; }
	timeout $(FLASH_TIMEOUT) $(AVRDUDE) $(AVRDUDE_FLAGS) -P $(PORT) -U flash:w:$(FLASH_HEX):i \
	  || { rc=$$?; [ $$rc -eq 124 ] && echo "make flash: avrdude gave no answer within $(FLASH_TIMEOUT) s" >&2; exit $$rc; }
