/* See vec_print.h. */
#include "vec_print.h"

#ifdef __AVR__
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

void vp_init(void)
{
    UCSR0A = (uint8_t)(1u << U2X0); /* U2X and frame format before UBRR (simavr 1.6) */
    UCSR0C = (uint8_t)((1u << UCSZ01) | (1u << UCSZ00));
    UCSR0B = (uint8_t)(1u << TXEN0);
    UBRR0 = 1; /* 1 Mbps at 16 MHz with U2X: f / (8 (UBRR + 1)) */
}

void vp_char(char ch)
{
    while (!(UCSR0A & (1u << UDRE0))) {
    }
    UDR0 = (uint8_t)ch;
}

void vp_end(void)
{
    cli(); /* simavr has printed the last byte already: it does so at the UDR0 write */
    sleep_cpu();
}
#else
#include <stdio.h>

void vp_init(void) {}

void vp_char(char ch)
{
    putchar(ch);
}

void vp_end(void)
{
    fflush(stdout);
}
#endif

void vp_str(const char *s)
{
    while (*s != '\0') {
        vp_char(*s++);
    }
}

void vp_hex(uint32_t v, uint8_t digits)
{
    static const char hex[] = "0123456789abcdef";
    while (digits > 0u) {
        digits--;
        vp_char(hex[(v >> (uint8_t)(4u * digits)) & 0xFu]);
    }
    vp_char(' ');
}

void vp_hex16(uint16_t v)
{
    vp_hex(v, 4);
}
