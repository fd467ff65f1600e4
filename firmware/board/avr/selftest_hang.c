/* Self-test program for the watchdog: writes marker 0xA0 | (MCUSR at reset & 0x0F) and then
 * hangs without kicking the watchdog; the watchdog must reset the chip after its timeout
 * (pins.h: WDTO_120MS, 16K cycles of the 128 kHz oscillator), so the next marker carries
 * WDRF (bit 3).
 */
#include <avr/interrupt.h>

#include "board/avr/hal_avr.h"
#include "board/hal.h"

int main(void) {
    hal_init();
    sei();
    avr_marker((uint8_t)(0xA0u | (hal_avr_reset_flags() & 0x0Fu)));
    for (;;) {
    }
}
