/* Self-test program for hal_idle (no application): the echo of selftest_echo.c, but the loop
 * sleeps in hal_idle whenever a pass found nothing, and wakes for the IMU port only once
 * SELFTEST_IMU_BYTES bytes wait there (every other port: any byte; the tick: always).
 *
 * Markers (GPIOR0, read by the simavr harness): 0xB0 at start; 0x01 per echoed byte;
 * 0x02 on each return from hal_idle.
 */
#include <avr/interrupt.h>

#include "board/avr/hal_avr.h"
#include "board/hal.h"
#include "options.h" /* SELFTEST_IMU_BYTES */

int main(void) {
    hal_init();
    avr_marker(0xB0);
    sei();
    for (;;) {
        uint8_t any = 0;
        for (uint8_t port = 0; port < HAL_PORT_COUNT; ++port) {
            int16_t c = hal_serial_read(port);
            if (c >= 0) {
                uint8_t byte = (uint8_t)c;
                (void)hal_serial_write(port, &byte, 1);
                avr_marker(0x01);
                any = 1;
            }
        }
        (void)hal_take_ticks(); /* a tick is work for hal_idle until it is taken */
        hal_watchdog_kick();
        if (!any) {
            hal_idle(HAL_PORT_IMU, SELFTEST_IMU_BYTES);
            avr_marker(0x02);
        }
    }
}
