/*
 * Output of the vector programs (core_vectors.c, protocol_vectors.c), the same text on both
 * builds: stdout on the host; USART0 at 1 Mbps on the ATmega2560, which the simavr command
 * line prints on stderr (coloured, one line per '\n', a line longer than about 250
 * characters split in two: keep lines short). vp_end() stops the AVR (cli + sleep: simavr
 * exits).
 */
#ifndef OMBURO_TESTS_VEC_PRINT_H
#define OMBURO_TESTS_VEC_PRINT_H

#include <stdint.h>

void vp_init(void);
void vp_char(char ch);
void vp_str(const char *s);
/* The low `digits` hex digits of v (lowercase), then a space. */
void vp_hex(uint32_t v, uint8_t digits);
void vp_hex16(uint16_t v);
void vp_end(void);

#endif
