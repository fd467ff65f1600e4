"""The ATmega2560 in libsimavr, the chip and the simulated devices on one clock, the virtual
board on ptys, the value-change dump of its pins."""
